"""The fit phase of :func:`~.battery_fit.fit_battery` with ``method="knots"``: non-linear least
squares (``scipy.optimize.least_squares``, trust-region reflective, bounded) on

    theta = [log R0, (log R_i, log tau_i) i = 1..n_rc, delta_1..delta_k[, log Q]],

the OCV being the prior table plus a piecewise-linear correction through (knots, delta), kept
strictly increasing; residuals (V_model - V_measured) / n_s per cell [V]. Two passes: a coarse
one on a strongly binned log finds the basin cheaply, the full one refines from there.

95 % intervals from the Jacobian at the solution (Gauss-Newton covariance scaled by the residual
variance; the residuals of a log are correlated, so these are optimistic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .battery_input import COARSE_POINTS, bin_log, columns
from .battery_map import rc_starting_point
from .battery_prefit import R_BOUNDS_OHM, TAU_BOUNDS_S

LSQ_OPTIONS = {"ftol": 1e-4, "xtol": 1e-4}  # cost to 0.01 %: far below the noise
OCV_DELTA_V = 0.4  # bound on the per-knot OCV correction [V per cell]
CAPACITY_RANGE = (0.3, 2.0)  # bounds of a fitted capacity, relative to the given one


def ocv_correction(soc_tab, v_prior, knots, delta):
    """Prior OCV table plus a piecewise-linear correction through (knots, delta), held constant
    outside the knots; then made strictly increasing (a fitted table must stay invertible)."""
    if len(knots) == 1:
        v = v_prior + delta[0]
    else:
        v = v_prior + np.interp(soc_tab, knots, delta)
    # monotone repair: a correction may flatten a segment; keep >= 0.1 mV per table step
    for k in range(1, v.size):
        v[k] = max(v[k], v[k - 1] + 1e-4)
    return v


@dataclass
class KnotsModel:
    """The pack of theta (module docstring) around a prior, from an initial state: SOC0 and,
    when ``steady_rc``, the RC pairs in steady state at the first current (else at rest)."""

    prior: object  # BatteryParams
    n_series: int
    n_parallel: int
    n_rc: int
    capacity_ah: float  # per cell string, given
    fit_capacity: bool
    knots: np.ndarray
    soc0_pct: float
    steady_rc: bool

    def start(self, r0_init: float):
        """(x0, lb, ub) of theta."""
        tau_b = TAU_BOUNDS_S[self.n_rc]
        x0 = [math.log(r0_init)]
        lb = [math.log(R_BOUNDS_OHM[0])]
        ub = [math.log(R_BOUNDS_OHM[1])]
        starts = rc_starting_point(self.prior, self.n_rc, r0_init, tau_b)
        for (lo_t, hi_t), (r_start, tau_start) in zip(tau_b, starts, strict=True):
            x0 += [math.log(r_start), math.log(tau_start)]
            lb += [math.log(R_BOUNDS_OHM[0]), math.log(lo_t)]
            ub += [math.log(R_BOUNDS_OHM[1]), math.log(hi_t)]
        n_knots = self.knots.size
        x0 += [0.0] * n_knots
        lb += [-OCV_DELTA_V] * n_knots
        ub += [OCV_DELTA_V] * n_knots
        if self.fit_capacity:
            x0 += [math.log(self.capacity_ah)]
            lb += [math.log(self.capacity_ah * CAPACITY_RANGE[0])]
            ub += [math.log(self.capacity_ah * CAPACITY_RANGE[1])]
        x0 = np.clip(np.array(x0), np.array(lb) + 1e-9, np.array(ub) - 1e-9)
        return x0, lb, ub

    def params(self, x):
        """BatteryParams of theta ``x``."""
        n_rc = self.n_rc
        r0 = math.exp(x[0])
        rc = tuple((math.exp(x[1 + 2 * j]), math.exp(x[2 + 2 * j])) for j in range(n_rc))
        ocv = ocv_correction(
            np.asarray(self.prior.ocv_soc_pct, float),
            np.asarray(self.prior.ocv_cell_v, float),
            self.knots,
            np.asarray(x[1 + 2 * n_rc : 1 + 2 * n_rc + self.knots.size]),
        )
        q = math.exp(x[-1]) if self.fit_capacity else float(self.capacity_ah)
        return self.prior.replace(
            n_series=int(self.n_series),
            n_parallel=int(self.n_parallel),
            capacity_ah=q * self.n_parallel,  # BatteryParams holds the pack capacity
            r0_ohm=r0,
            rc=rc,
            ocv_cell_v=ocv,
        )

    def v_rc0(self, bp, i0):
        """Initial RC voltages [V per cell]: steady state at I(0), or None (at rest)."""
        if not self.steady_rc:
            return None
        return np.array([r * i0 / self.n_parallel for r, _ in bp.rc])

    def residuals_on(self, t, i, v):
        """theta -> (V_model - V) / n_s on the samples (t, i, v)."""
        from ..battery import simulate_current_profile

        scale = 1.0 / self.n_series  # residuals per cell [V]

        def residuals(x):
            bp = self.params(x)
            sim = simulate_current_profile(
                bp, t, i, soc0_pct=self.soc0_pct, v_rc0=self.v_rc0(bp, i[0])
            )
            return (sim["voltage_v"].to_numpy() - v) * scale

        return residuals


def fit_knots(model: KnotsModel, work, r0_init: float, warnings: list[str]):
    """(fitted BatteryParams, 95 % intervals) of ``model`` on the (binned) fitting part
    ``work``; appends to ``warnings``."""
    from scipy.optimize import least_squares

    x0, lb, ub = model.start(r0_init)
    # two stages: a coarse pass on a strongly binned log finds the basin cheaply, the full
    # pass refines from there in a few iterations (each iteration costs p + 1 simulations)
    coarse = bin_log(work, COARSE_POINTS)
    if len(coarse) < len(work):
        pre = least_squares(
            model.residuals_on(*columns(coarse)), x0, bounds=(lb, ub), method="trf", **LSQ_OPTIONS
        )
        x0 = np.clip(pre.x, np.array(lb) + 1e-9, np.array(ub) - 1e-9)
    sol = least_squares(
        model.residuals_on(*columns(work)), x0, bounds=(lb, ub), method="trf", **LSQ_OPTIONS
    )
    if not sol.success:
        warnings.append(f"least squares did not converge: {sol.message}")
    return model.params(sol.x), _intervals(model, sol, warnings)


def _intervals(model: KnotsModel, sol, warnings: list[str]) -> dict:
    """95 % intervals from the Jacobian (module docstring); flags parameters at a bound."""
    n_rc, knots = model.n_rc, model.knots
    intervals = {}
    m, p = sol.fun.size, sol.x.size
    try:
        s2 = float(sol.fun @ sol.fun) / max(1, m - p)
        cov = np.linalg.pinv(sol.jac.T @ sol.jac) * s2
        sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        names = ["r0_ohm"] + [f"rc{j + 1}_{k}" for j in range(n_rc) for k in ("r_ohm", "tau_s")]
        if model.fit_capacity:
            names.append("capacity_ah")
        idx = list(range(1 + 2 * n_rc)) + ([p - 1] if model.fit_capacity else [])
        for k, name in zip(idx, names, strict=True):
            w = min(1.96 * sd[k], 50.0)  # an unidentified parameter: avoid exp overflow
            intervals[name] = [math.exp(sol.x[k] - w), math.exp(sol.x[k] + w)]
        for k in range(knots.size):
            j = 1 + 2 * n_rc + k
            intervals[f"ocv_delta_v_at_{knots[k]:.0f}pct"] = [
                float(sol.x[j] - 1.96 * sd[j]),
                float(sol.x[j] + 1.96 * sd[j]),
            ]
    except np.linalg.LinAlgError:
        warnings.append("95 % intervals not available (singular Jacobian)")
    for k in range(p):
        if sol.active_mask[k] != 0 and k < 1 + 2 * n_rc:
            nm = ["R0"] + [f"{a}{j + 1}" for j in range(n_rc) for a in ("R", "tau")]
            warnings.append(f"{nm[k]} is at its bound: the log does not identify it")
    return intervals
