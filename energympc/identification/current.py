"""Current-vs-throttle fit (report 6.1): the curve that drives the SOC state of the model.

Models (``model=``):

- ``poly``: I = a0 + a1 dF + ... + aN dF^N (N = 1..3, by leave-one-level-out cross-validation
  unless given), optionally + a_diff dFdiff^2 (differential thrust speeds one rotor up and one
  down; power is convex in rotor speed, so the pair draws more).
- ``physics``: I = I_0 + k T(dF)^{3/2} / V (momentum theory, :mod:`energympc.battery`), with
  T(dF) the thrust curve of the parameter file and V the measured pack voltage (nominal if not
  logged). The model's SOC dynamics take a polynomial in dF, so the physics fit is converted:
  a constrained cubic is fitted to it at the median measured voltage over the measured range,
  and the conversion error is reported.

Both are solved as constrained least squares with cvxpy: the fitted current is non-negative and
non-decreasing in dF on a 101-point grid of the measured throttle range (``a_diff >= 0``). The
fit reports whether a constraint is active (the unconstrained fit would break it), and which
solver of ``SOLVERS`` ran (the next one is tried only when one fails; a failure is noted).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError, one_line
from ..vehicle.parameters import Params, load_constraints, load_params
from ..vehicle.prior import thrust_magnitude_n
from .current_samples import load_samples
from .fits import r2_rmse

GRID = 101
SAG_WARN = 0.05  # relative pack-voltage sag across the test that changes current at a throttle
R2_WARN = 0.95
MIN_LEVELS_WARN = 6
# cvxpy solvers of the constrained least squares, in this order: Clarabel (interior point, ships
# with cvxpy) first, OSQP and SCS (installed with cvxpy too) only if the one before fails. No
# other solver is used, so a fit can say which one gave its numbers.
SOLVERS = ("CLARABEL", "OSQP", "SCS")


@dataclass
class CurrentFit:
    """Result of :func:`fit_current`: the polynomial ``a`` (ascending a0..a3, I [A] against
    throttle dF), ``a_diff`` (the dFdiff^2 term), the fit statistics (``r2``, ``rmse_a`` [A],
    ``cv_rmse_a``), the throttle range it holds over, warnings and the samples used (``data``).

    Example::

        fit = fit_current(bench_csv)
        fit.battery_section()     # the `battery.current_a` entry for a parameter file
        fit.as_dict()             # JSON-ready summary
    """

    model: str
    order: int | None
    coefficients: dict
    a: list[float]  # ascending a0..a3 of the polynomial the parameter file takes
    a_diff: float
    throttle_range: tuple[float, float]
    r2: float
    rmse_a: float
    n_points: int
    n_levels: int
    constraint_active: bool
    constraint_note: str
    warnings: list[str]
    source: str
    cv_rmse_a: dict = field(default_factory=dict)
    conversion: dict | None = None
    voltage_range_v: tuple[float, float] | None = None
    notes: list[str] = field(default_factory=list)
    data: pd.DataFrame | None = None
    solver: str | None = None  # the cvxpy solver of the fit (of SOLVERS)

    def predict(self, dF, dFdiff=0.0) -> np.ndarray:
        """Current [A] of the parameter-file polynomial (what the model will use)."""
        dF = np.asarray(dF, float)
        return np.polynomial.polynomial.polyval(dF, self.a) + self.a_diff * np.asarray(dFdiff) ** 2

    def battery_section(self) -> dict:
        """``battery.current_a`` and ``battery.source`` entries for the parameter file."""
        return {
            "current_a": {
                "a": [float(v) for v in self.a],
                "a_diff": float(self.a_diff),
                "throttle_range": [float(self.throttle_range[0]), float(self.throttle_range[1])],
            },
            "source": f"energympc fit-current {Path(self.source).name} ({self.model}"
            + (f", order {self.order}" if self.order else "")
            + f", R2 {self.r2:.4f}, RMSE {self.rmse_a:.3f} A)",
        }

    def as_dict(self) -> dict:
        out = {
            "model": self.model,
            "order": self.order,
            "coefficients": self.coefficients,
            "polynomial_a": self.a,
            "a_diff": self.a_diff,
            "throttle_range": list(self.throttle_range),
            "r2": self.r2,
            "rmse_a": self.rmse_a,
            "n_points": self.n_points,
            "n_levels": self.n_levels,
            "constraint_active": self.constraint_active,
            "constraint": self.constraint_note,
            "solver": self.solver,
            "warnings": self.warnings,
            "source": self.source,
        }
        if self.cv_rmse_a:
            out["cv_rmse_a"] = self.cv_rmse_a
        if self.conversion:
            out["conversion_to_polynomial"] = self.conversion
        if self.voltage_range_v:
            out["voltage_range_v"] = list(self.voltage_range_v)
        if self.notes:
            out["notes"] = self.notes
        return out


# --------------------------------------------------------------------------------------------
def _cvx_fit(A, y, G0, G1, extra_nonneg=(), *, src, notes: list[str]):
    """min ||A c - y||^2  s.t.  G0 c >= 0 (value), G1 c >= 0 (slope), c[j] >= 0 for j in extra;
    (c, the solver of ``SOLVERS`` that gave it). Solvers that failed before it are noted in
    ``notes``."""
    import cvxpy as cp

    scale = max(float(np.max(np.abs(y))), 1e-9)
    c = cp.Variable(A.shape[1])
    cons = [G0 @ c >= 0, G1 @ c >= 0] + [c[j] >= 0 for j in extra_nonneg]
    prob = cp.Problem(cp.Minimize(cp.sum_squares(A @ c - y / scale)), cons)
    installed = set(cp.installed_solvers())
    failed = []
    for name in SOLVERS:
        if name not in installed:
            failed.append(f"{name} is not installed")
            continue
        try:
            prob.solve(solver=name)
        except cp.error.SolverError as e:
            failed.append(f"{name} failed ({one_line(e)})")
            continue
        if c.value is not None:
            if failed:
                notes.append(f"cvxpy: {'; '.join(failed)}; solved with {name}")
            return np.asarray(c.value) * scale, name
        failed.append(f"{name} ended {prob.status}")
    raise InputError(
        f"{src}: column 'current_a': the constrained fit found no solution ({'; '.join(failed)})"
    )


def _active(A, y, G0, G1, extra, grid):
    """Is a constraint active? Compare with the unconstrained least squares."""
    c_u, *_ = np.linalg.lstsq(A, y, rcond=None)
    tol = 1e-6 * max(float(np.max(np.abs(y))), 1.0)
    notes = []
    v0, v1 = G0 @ c_u, G1 @ c_u
    if np.min(v0) < -tol:
        notes.append(f"non-negativity (unconstrained fit reaches {np.min(v0):.3f} A at dF="
                     f"{grid[np.argmin(v0)]:.2f})")  # fmt: skip
    if np.min(v1) < -tol:
        notes.append(f"monotonicity (unconstrained slope {np.min(v1):.3f} A per unit at dF="
                     f"{grid[np.argmin(v1)]:.2f})")  # fmt: skip
    for j in extra:
        if c_u[j] < -tol:
            notes.append(f"a_diff >= 0 (unconstrained {c_u[j]:.4f})")
    return bool(notes), "; ".join(notes) or "inactive (the unconstrained fit already satisfies it)"


def _poly_design(dF, order, dFdiff=None):
    cols = [dF**k for k in range(order + 1)]
    if dFdiff is not None:
        cols.append(dFdiff**2)
    return np.column_stack(cols)


def _poly_constraints(grid, order, with_diff):
    G0 = np.column_stack([grid**k for k in range(order + 1)])
    G1 = np.column_stack([k * grid ** max(k - 1, 0) if k else 0 * grid for k in range(order + 1)])
    if with_diff:
        G0 = np.column_stack([G0, 0 * grid])
        G1 = np.column_stack([G1, 0 * grid])
    return G0, G1


def _cv_rmse(x, y, order, groups, dFdiff=None):
    """Leave-one-throttle-level-out RMSE (unconstrained OLS for speed)."""
    err = []
    for g in np.unique(groups):
        tr = groups != g
        A = _poly_design(x[tr], order, None if dFdiff is None else dFdiff[tr])
        c, *_ = np.linalg.lstsq(A, y[tr], rcond=None)
        At = _poly_design(x[~tr], order, None if dFdiff is None else dFdiff[~tr])
        err.append(y[~tr] - At @ c)
    e = np.concatenate(err)
    return float(np.sqrt(np.mean(e**2)))


def _level_means(x, y):
    lv = np.unique(np.round(x, 6))
    return lv, np.array([np.mean(y[np.abs(x - v) < 5e-7]) for v in lv])


def _saturation(x, y, name, unit):
    """Slope over the top 15% of the throttle range vs the 15% below it."""
    lv, m = _level_means(x, np.abs(y))
    if len(lv) < 5:
        return None
    lo, hi = lv[0], lv[-1]
    w = 0.15 * (hi - lo)
    top = lv >= hi - w - 1e-9
    below = (lv >= hi - 2 * w - 1e-9) & (lv <= hi - w + 1e-9)
    if top.sum() < 2 or below.sum() < 2:
        return None
    s_top = np.polyfit(lv[top], m[top], 1)[0]
    s_below = np.polyfit(lv[below], m[below], 1)[0]
    if s_below > 0 and s_top < 0.3 * s_below:
        return (
            f"saturation: {name} plateaus at the top of the throttle range (slope "
            f"{s_top:.3g} {unit} per unit dF above dF={hi - w:.2f} vs {s_below:.3g} below); "
            "the ESC, battery or current limit caps it, so the curve above that throttle is not "
            "the propulsion's: fit below it or remove the limit"
        )
    return None


@dataclass
class _Solved:
    """One model's constrained fit (before the warnings)."""

    order: int | None
    coefficients: dict
    a: list[float]
    a_diff: float
    yhat: np.ndarray
    constraint_active: bool
    constraint_note: str
    cv_rmse_a: dict
    conversion: dict | None
    solver: str


def fit_current(
    samples: pd.DataFrame | str | Path,
    *,
    params: Params | None = None,
    model: str = "poly",
    order: int | None = None,
    with_diff: bool = False,
    source: str | None = None,
    constraints_path: str | Path | None = None,
    columns: dict | None = None,
    esc_range_us=None,
    settle_s: float = 0.0,
    esc_protocol: str = "auto",
    no_header: bool = False,
    sweep: int | None = None,
) -> CurrentFit:
    """Fit the current-vs-throttle curve I(dF) [A] (see module docstring); ``samples`` is a
    DataFrame of canonical channels (``dF`` throttle in [0, 1], ``current_a`` [A], optional
    ``voltage_v`` [V], ``dFdiff``) or a file for :func:`load_samples` (Tyto/RCbenchmark CSV,
    mapped CSV, PX4 ULog). ``model``: "poly" (constrained polynomial of ``order`` 1-3, chosen by
    cross-validation when None) or "physics"; ``settle_s`` [s] drops the samples right after
    each throttle step.

    Example::

        fit = fit_current("energympc/data/current_tyto.csv")
        fit.a, fit.r2, fit.rmse_a            # I = a0 + a1 dF + a2 dF^2 + a3 dF^3 [A]
        fit.predict(0.5)                      # current at half throttle [A]
    """
    notes: list[str] = []
    if not isinstance(samples, pd.DataFrame):
        samples, notes = load_samples(
            samples,
            columns=columns,
            esc_range_us=esc_range_us,
            settle_s=settle_s,
            esc_protocol=esc_protocol,
            no_header=no_header,
            sweep=sweep,
        )
    params = params or load_params()
    src = source or samples.attrs.get("source", "<samples>")
    x, y, dd, levels = _checked_samples(samples, src, model, order, with_diff)
    lo, hi = float(levels[0]), float(levels[-1])
    grid = np.linspace(lo, hi, GRID)
    V = samples["voltage_v"].to_numpy(float) if "voltage_v" in samples else None
    if model == "poly":
        s = _fit_poly(x, y, dd, order, grid, src=src, notes=notes)
    else:
        s = _fit_physics(x, y, dd, V, params, grid, (lo, hi), src=src, notes=notes)
    r2, rmse = r2_rmse(y, s.yhat)
    # what the reader skipped or assumed comes first: it qualifies everything below
    warnings: list[str] = list(samples.attrs.get("warnings", []))
    warnings += _fit_warnings(samples, x, len(levels), (lo, hi), r2, rmse, constraints_path)
    vr = None
    if V is not None:
        vr = (float(np.min(V)), float(np.max(V)))
        warnings += _voltage_sag(x, V)
    a4 = (list(s.a) + [0.0] * 4)[:4]
    return CurrentFit(
        model=model,
        order=s.order,
        coefficients=s.coefficients,
        a=a4,
        a_diff=s.a_diff,
        throttle_range=(lo, hi),
        r2=float(r2),
        rmse_a=float(rmse),
        n_points=len(x),
        n_levels=len(levels),
        constraint_active=s.constraint_active,
        constraint_note=s.constraint_note,
        warnings=warnings,
        source=str(src),
        cv_rmse_a={str(k): v for k, v in s.cv_rmse_a.items()},
        conversion=s.conversion,
        voltage_range_v=vr,
        notes=notes,
        data=samples,
        solver=s.solver,
    )


def _checked_samples(samples: pd.DataFrame, src, model, order, with_diff):
    """(dF, current [A], dFdiff or None, distinct throttle levels), or InputError on options
    or samples that cannot give the fit asked for."""
    if model not in ("poly", "physics"):
        raise InputError(f"{src}: model: expected 'poly' or 'physics', got {model!r}")
    if order is not None and order not in (1, 2, 3):
        raise InputError(f"{src}: order: expected 1, 2 or 3, got {order!r}")
    x = samples["dF"].to_numpy(float)
    y = samples["current_a"].to_numpy(float)
    if len(x) == 0:
        raise InputError(f"{src}: no samples left to fit")
    dd = None
    if with_diff:
        if "dFdiff" not in samples:
            raise InputError(f"{src}: --with-diff needs a 'dFdiff' column")
        dd = samples["dFdiff"].to_numpy(float)
        if len(np.unique(np.round(dd**2, 6))) < 2:
            raise InputError(f"{src}: column 'dFdiff' has one level; cannot fit the a_diff term")
    levels = np.unique(np.round(x, 6))
    n_lv = len(levels)
    need = (order or 1) + 2 if model == "poly" else 3
    if n_lv < need:
        raise InputError(
            f"{src}: column 'dF': {n_lv} distinct throttle level(s); "
            + (f"order {order} needs at least {need}" if order else f"need at least {need}")
            + " (order + 2, for a fit with residual degrees of freedom)"
        )
    return x, y, dd, levels


def _fit_poly(x, y, dd, order, grid, *, src, notes: list[str]) -> _Solved:
    """``poly``: the order by cross-validation when None (the lowest within 5 % of the best),
    then the constrained least squares."""
    cv = {}
    if order is None:
        groups = np.round(x, 6)
        n_lv = len(np.unique(groups))
        for k in (1, 2, 3):
            if n_lv >= k + 2:
                cv[k] = _cv_rmse(x, y, k, groups, dd)
        best = min(cv.values())
        # parsimony: the lowest order within 5% of the best cross-validated error
        order = min(k for k, v in cv.items() if v <= 1.05 * best)
    with_diff = dd is not None
    A = _poly_design(x, order, dd)
    G0, G1 = _poly_constraints(grid, order, with_diff)
    extra = (A.shape[1] - 1,) if with_diff else ()
    c, solver = _cvx_fit(A, y, G0, G1, extra, src=src, notes=notes)
    active, note = _active(A, y, G0, G1, extra, grid)
    coefs = {f"a{k}": float(c[k]) for k in range(order + 1)}
    a_diff = float(c[-1]) if with_diff else 0.0
    if with_diff:
        coefs["a_diff"] = a_diff
    a = [float(v) for v in c[: order + 1]]
    return _Solved(order, coefs, a, a_diff, A @ c, active, note, cv, None, solver)


def _fit_physics(x, y, dd, V, params: Params, grid, dF_range, *, src, notes) -> _Solved:
    """``physics``: I = I_0 + k T(dF)^{3/2} / V + a_diff dFdiff^2, then a constrained cubic in
    dF fitted to it at the median voltage (the model takes a polynomial)."""
    with_diff = dd is not None
    tc = params.data["thrust_n"]
    v_nom = params.pack_voltage_nominal_v
    Vs = V if V is not None else np.full_like(x, v_nom)
    v_ref = float(np.median(Vs))

    def phys_cols(dF, volt):
        return np.maximum(thrust_magnitude_n(dF, **tc), 0.0) ** 1.5 / volt

    A = np.column_stack([np.ones_like(x), phys_cols(x, Vs)] + ([dd**2] if with_diff else []))
    g = phys_cols(grid, v_ref)
    G0 = np.column_stack([np.ones_like(grid), g] + ([0 * grid] if with_diff else []))
    dg = np.gradient(g, grid)
    G1 = np.column_stack([0 * grid, dg] + ([0 * grid] if with_diff else []))
    extra = (0, 1) + ((2,) if with_diff else ())
    c, solver = _cvx_fit(A, y, G0, G1, extra, src=src, notes=notes)
    active, note = _active(A, y, G0, G1, extra, grid)
    a_diff = float(c[2]) if with_diff else 0.0
    coefs = {"I0_a": float(c[0]), "k_a_v_per_n1.5": float(c[1]), "v_ref_v": v_ref}
    if with_diff:
        coefs["a_diff"] = a_diff
    # the model takes a polynomial in dF: fit a constrained cubic to the physics curve
    gd = np.linspace(*dF_range, 201)
    target = c[0] + c[1] * phys_cols(gd, v_ref)
    P = _poly_design(gd, 3)
    H0, H1 = _poly_constraints(grid, 3, False)
    cubic, conversion_solver = _cvx_fit(P, target, H0, H1, src=src, notes=notes)
    a = [float(v) for v in cubic]
    err = P @ np.array(a) - target
    conversion = {
        "polynomial_order": 3,
        "at_voltage_v": v_ref,
        "rmse_a": float(np.sqrt(np.mean(err**2))),
        "max_abs_error_a": float(np.max(np.abs(err))),
        "solver": conversion_solver,
    }
    return _Solved(None, coefs, a, a_diff, A @ c, active, note, {}, conversion, solver)


def _fit_warnings(samples, x, n_lv, dF_range, r2, rmse, constraints_path) -> list[str]:
    """Saturation, too few levels, extrapolation beyond the measured range, a poor fit."""
    warnings = []
    for chan, name, unit in (("current_a", "current", "A"), ("thrust_n", "thrust", "N")):
        if chan in samples:
            w = _saturation(x, samples[chan].to_numpy(float), name, unit)
            if w:
                warnings.append(w)
    if n_lv < MIN_LEVELS_WARN:
        warnings.append(
            f"too few distinct throttle levels ({n_lv}); use at least {MIN_LEVELS_WARN} "
            "(e.g. steps of 0.1) for a curve that holds between them"
        )
    lo, hi = dF_range
    b = load_constraints(constraints_path).data["bounds"]
    u_lo, u_hi = b["dF"]
    if b.get("throttle_safe"):
        u_lo, u_hi = max(u_lo, b["throttle_safe"][0]), min(u_hi, b["throttle_safe"][1])
    if lo > u_lo + 0.01 or hi < u_hi - 0.01:
        warnings.append(
            f"extrapolation: measured dF in [{lo:.2f}, {hi:.2f}] but the NMPC may command "
            f"[{u_lo:.2f}, {u_hi:.2f}] (constraints.yaml); the curve is extrapolated outside "
            "the measured range"
        )
    if r2 < R2_WARN:
        warnings.append(f"poor fit: R2 = {r2:.3f} < {R2_WARN} (RMSE {rmse:.2f} A)")
    return warnings


def _voltage_sag(x, V) -> list[str]:
    """A pack voltage that falls across the test by more than ``SAG_WARN`` (level means)."""
    _, vm = _level_means(x, V)
    sag = (np.max(vm) - np.min(vm)) / np.max(vm)
    if sag > SAG_WARN:
        return [
            f"voltage sag: pack voltage falls {100 * sag:.1f}% across the test "
            f"({np.max(vm):.2f} V -> {np.min(vm):.2f} V); at a given throttle the current "
            "depends on it, which a dF-only polynomial cannot represent: test at the "
            "voltage you fly (--model physics divides by the measured voltage)"
        ]
    return []
