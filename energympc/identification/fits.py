"""Least-squares fits of report 2.2 with 95% intervals, R^2 and RMSE.

Thrust (eq. 7) and differential-thrust torque (eq. 8) are order-2 polynomials of the plateau
means; vectoring forces/torques (eq. 9-10) and the gimbal angle (eq. 12) are order 1; the gimbal
angle back-calculated from forces is eq. 11; inertia from bifilar-pendulum periods is eq. 13.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from ..errors import InputError


@dataclass
class Fit:
    """y = sum_k coef[k] x^k, highest power first (names 'c2', 'c1', 'c0')."""

    names: list[str]
    coef: np.ndarray
    ci95: np.ndarray  # (p, 2) lower/upper bounds
    r2: float
    rmse: float
    n: int
    x: np.ndarray
    y: np.ndarray
    label: str = ""
    x_name: str = "x"
    y_name: str = "y"
    extra: dict = field(default_factory=dict)

    def predict(self, x) -> np.ndarray:
        return np.polyval(self.coef, np.asarray(x, float))

    @property
    def residuals(self) -> np.ndarray:
        return self.y - self.predict(self.x)

    def as_dict(self) -> dict:
        return {
            "label": self.label,
            "x": self.x_name,
            "y": self.y_name,
            "coefficients": {n: float(c) for n, c in zip(self.names, self.coef, strict=True)},
            "ci95": {
                n: [float(lo), float(hi)] for n, (lo, hi) in zip(self.names, self.ci95, strict=True)
            },
            "r2": float(self.r2),
            "rmse": float(self.rmse),
            "n_points": int(self.n),
            **self.extra,
        }


def r2_rmse(y: np.ndarray, yhat: np.ndarray) -> tuple[float, float]:
    res = y - yhat
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum(res**2)) / ss_tot if ss_tot > 0 else float("nan")
    return r2, float(np.sqrt(np.mean(res**2)))


def polyfit(x, y, order: int, *, label="", x_name="x", y_name="y", src="fit") -> Fit:
    """Ordinary least squares of a polynomial; 95% intervals from the t distribution."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    p = order + 1
    if len(np.unique(np.round(x, 9))) < p:
        raise InputError(
            f"{src}: {label or y_name}: {len(np.unique(x))} distinct {x_name} levels cannot fit "
            f"order {order} (need at least {p})"
        )
    X = np.vander(x, p)
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    yhat = X @ coef
    dof = len(x) - p
    if dof > 0:
        s2 = float(np.sum((y - yhat) ** 2)) / dof
        cov = s2 * np.linalg.pinv(X.T @ X)
        half = stats.t.ppf(0.975, dof) * np.sqrt(np.diag(cov))
    else:
        half = np.full(p, np.nan)
    r2, rmse = r2_rmse(y, yhat)
    return Fit(
        [f"c{k}" for k in range(order, -1, -1)],
        coef,
        np.column_stack([coef - half, coef + half]),
        r2,
        rmse,
        len(x),
        x,
        y,
        label,
        x_name,
        y_name,
    )


def gimbal_angles_from_forces(fn_n, fe_n, fd_n) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 11: theta_x = atan(F_E / -F_D), theta_y = atan(F_N / F_D), in degrees.

    Written with the NED signs of the measured propulsion force (F_D < 0 lifts), so that a
    positive theta_y tilts the thrust towards -N, as eq. 3-4 give.
    """
    fn, fe, fd = (np.asarray(a, float) for a in (fn_n, fe_n, fd_n))
    return np.degrees(np.arctan(fe / -fd)), np.degrees(np.arctan(fn / fd))


# --------------------------------------------------------------------------------------------
def bifilar_inertia(mass_kg, g_mps2, d_m, h_m, period_s):
    """Eq. 13: I = m g D^2 T^2 / (16 pi^2 h) [kg m^2] (bifilar pendulum, strings h apart D)."""
    return mass_kg * g_mps2 * d_m**2 * np.asarray(period_s, float) ** 2 / (16 * np.pi**2 * h_m)


def bifilar_period(mass_kg, g_mps2, d_m, h_m, inertia_kgm2):
    """Inverse of eq. 13: the period T [s] of a bifilar pendulum of inertia I."""
    return np.sqrt(16 * np.pi**2 * h_m * np.asarray(inertia_kgm2, float) / (mass_kg * g_mps2)) / d_m


@dataclass
class InertiaFit:
    axis: str
    inertia_kgm2: float
    ci95: tuple[float, float]
    period_s: float
    periods_s: np.ndarray
    d_m: float
    h_m: float

    def as_dict(self) -> dict:
        return {
            "axis": self.axis,
            "inertia_kgm2": self.inertia_kgm2,
            "ci95": list(self.ci95),
            "mean_period_s": self.period_s,
            "trials": len(self.periods_s),
            "period_std_s": float(np.std(self.periods_s, ddof=1)) if len(self.periods_s) > 1 else 0,
            "string_spacing_m": self.d_m,
            "string_length_m": self.h_m,
        }


def inertia_from_periods(axis, periods_s, mass_kg, g_mps2, d_m, h_m, src="inertia") -> InertiaFit:
    """Mean period of the trials -> eq. 13; the 95% interval propagates the t interval of the
    mean period (I is monotonic in T, so the bounds map directly)."""
    T = np.asarray(periods_s, float)
    if len(T) < 2:
        raise InputError(f"{src}: axis '{axis}': need at least 2 trials, got {len(T)}")
    m = float(T.mean())
    half = stats.t.ppf(0.975, len(T) - 1) * T.std(ddof=1) / np.sqrt(len(T))
    inertia = float(bifilar_inertia(mass_kg, g_mps2, d_m, h_m, m))
    lo, hi = (float(bifilar_inertia(mass_kg, g_mps2, d_m, h_m, v)) for v in (m - half, m + half))
    return InertiaFit(axis, inertia, (lo, hi), m, T, d_m, h_m)
