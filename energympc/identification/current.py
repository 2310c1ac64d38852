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
fit reports whether a constraint is active (the unconstrained fit would break it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..vehicle.parameters import Params, load_constraints, load_params
from ..vehicle.prior import thrust_magnitude_n
from .fits import r2_rmse

GRID = 101
SAG_WARN = 0.05  # relative pack-voltage sag across the test that changes current at a throttle
R2_WARN = 0.95
MIN_LEVELS_WARN = 6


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
def _check_finite(df: pd.DataFrame, cols, src):
    for c in cols:
        v = df[c].to_numpy(dtype=float)
        bad = ~np.isfinite(v)
        if bad.any():
            name = df.attrs.get("columns", {}).get(c, c)
            i = int(np.flatnonzero(bad)[0])
            raise InputError(
                f"{src}: column '{name}' row {i + 1}: empty or NaN cell; expected a number"
            )


def settled(df: pd.DataFrame, settle_s: float) -> tuple[pd.DataFrame, list[str]]:
    """Drop samples within ``settle_s`` after each throttle change (current lags the command),
    for steps that hold long enough; ramps (every sample a new level) are kept as they are."""
    notes = []
    if "t_s" not in df or settle_s <= 0:
        return df, notes
    t = df["t_s"].to_numpy()
    if np.any(np.diff(t) <= 0):
        notes.append("timestamps are not strictly increasing: no settling filter (static fit)")
        return df, notes
    u = df["dF"].to_numpy()
    change = np.concatenate([[0], np.flatnonzero(np.abs(np.diff(u)) > 1e-9) + 1, [len(u)]])
    keep = np.ones(len(u), bool)
    for a, b in zip(change[:-1], change[1:], strict=True):
        t_end = t[b - 1]
        if t_end - t[a] > 2 * settle_s:
            keep[a:b] &= t[a:b] >= t[a] + settle_s
    if keep.all():
        return df, notes
    return df.loc[keep].reset_index(drop=True), notes


def load_samples(
    path: str | Path,
    *,
    columns: dict | None = None,
    esc_range_us=None,
    settle_s: float = 0.0,
    esc_protocol: str = "auto",
    no_header: bool = False,
    sweep: int | None = None,
) -> tuple[pd.DataFrame, list[str]]:
    """Samples (dF, current_a, [voltage_v, thrust_n, dFdiff, t_s]) from a Tyto/RCbenchmark CSV
    (detected, no options), a generic CSV (``columns`` mapping; ``no_header`` with 1-based
    indices), a flight log (PX4 ULog, ArduPilot DataFlash .bin/.log: battery current against
    the mean motor output, :func:`energympc.io.battery_log.read_battery_log`), or an experiment
    YAML of kind 'current' (any recording format, e.g. bags).

    Bench exports go through :func:`energympc.io.bench.read_bench` (blank commands, DShot,
    sweeps, tare, supply current limit); what it skipped or assumed is in
    ``df.attrs['warnings']``. ``settle_s`` > 0 drops the samples that follow each throttle
    change (continuous logs); the default 0 suits Tyto steps-test exports, which record after
    the script's settling delay. ``esc_range_us`` None means 1000-2000 us (DataFlash: the log's
    MOT_PWM_MIN/MAX first).
    """
    from ..io.battery_log import _kind, read_battery_log
    from ..io.bench import read_bench

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: file not found")
    if p.suffix in (".yaml", ".yml"):
        from .experiments import load_experiment

        exp = load_experiment(p)
        if exp.kind != "current":
            raise InputError(f"{p}: key 'kind': expected 'current' for fit-current, got {exp.kind}")
        return samples_from_experiment(exp), []
    rng = tuple(esc_range_us) if esc_range_us is not None else (1000.0, 2000.0)
    if not columns and _kind(p) in ("ulog", "dataflash"):
        log = read_battery_log(p, esc_range_us=esc_range_us)
        warnings = list(log.attrs["warnings"])
        if "throttle" not in log:
            raise InputError(
                f"{p}: no motor outputs in the log (actuator_motors/actuator_outputs, RCOU or "
                "CTUN); fit-current needs the throttle"
            )
        nan = ~np.isfinite(log["throttle"].to_numpy())
        if nan.any():
            warnings.append(
                f"{int(nan.sum())} battery samples before the first motor output skipped"
            )
        log = log.loc[~nan].reset_index(drop=True)
        df = pd.DataFrame(
            {
                "t_s": log["t_s"],
                "dF": log["throttle"],
                "current_a": log["current_a"],
                "voltage_v": log["voltage_v"],
            }
        )
        df.attrs["warnings"] = warnings
    else:
        df = read_bench(p, columns=columns, esc_range_us=rng, esc_protocol=esc_protocol,
                        no_header=no_header, sweep=sweep)  # fmt: skip
    for c in ("dF", "current_a"):
        if c not in df:
            raise InputError(
                f"{p}: missing column for '{c}'"
                + (" ('Current (A)')" if c == "current_a" else " ('ESC signal (µs)')")
            )
    _check_finite(df, ["dF", "current_a"], p)
    warnings = list(df.attrs.get("warnings", []))
    for c in ("voltage_v", "thrust_n", "dFdiff"):
        if c in df and not np.isfinite(df[c].to_numpy(dtype=float)).all():
            df = df.drop(columns=c)  # optional channel with gaps: not used rather than guessed
    df, notes = settled(df, settle_s)
    df.attrs["source"] = str(p)
    df.attrs["warnings"] = warnings
    return df, notes


def samples_from_experiment(exp) -> pd.DataFrame:
    """Probe samples with the command held at their timestamps (zero-order hold)."""
    from ..io.readers import read_recording

    frames = []
    for rec in exp.recordings:
        frames += read_recording(rec, exp.base_dir, str(exp.path))
    probe = next((f for f in frames if "current_a" in f), None)
    cmd = next((f for f in frames if "dF" in f), None)
    if probe is None or cmd is None:
        raise InputError(f"{exp.path}: kind 'current' needs recordings with 'current_a' and 'dF'")
    if probe is cmd:
        df = probe.copy()
    else:
        tc = cmd["t_s"].to_numpy()
        idx = np.searchsorted(tc, probe["t_s"].to_numpy(), side="right") - 1
        ok = idx >= 0
        df = probe.loc[ok].reset_index(drop=True)
        for c in ("dF", "dFdiff"):
            if c in cmd:
                df[c] = cmd[c].to_numpy()[idx[ok]]
    df, _ = settled(df, float(exp.get("settle_s", 0.5)))
    df.attrs["source"] = str(exp.path)
    return df


# --------------------------------------------------------------------------------------------
def _cvx_fit(A, y, G0, G1, extra_nonneg=()):
    """min ||A c - y||^2  s.t.  G0 c >= 0 (value), G1 c >= 0 (slope), c[j] >= 0 for j in extra."""
    import cvxpy as cp

    scale = max(float(np.max(np.abs(y))), 1e-9)
    c = cp.Variable(A.shape[1])
    cons = [G0 @ c >= 0, G1 @ c >= 0] + [c[j] >= 0 for j in extra_nonneg]
    prob = cp.Problem(cp.Minimize(cp.sum_squares(A @ c - y / scale)), cons)
    try:
        prob.solve(solver="CLARABEL")
    except Exception:  # any installed solver will do; Clarabel ships with cvxpy
        prob.solve()
    if c.value is None:
        raise InputError(f"constrained current fit failed ({prob.status})")
    return np.asarray(c.value) * scale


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
    lo, hi = float(levels[0]), float(levels[-1])
    grid = np.linspace(lo, hi, GRID)
    # what the reader skipped or assumed comes first: it qualifies everything below
    warnings: list[str] = list(samples.attrs.get("warnings", []))
    groups = np.round(x, 6)
    cv = {}
    extra = ()
    V = samples["voltage_v"].to_numpy(float) if "voltage_v" in samples else None
    if model == "poly":
        if order is None:
            for k in (1, 2, 3):
                if n_lv >= k + 2:
                    cv[k] = _cv_rmse(x, y, k, groups, dd)
            best = min(cv.values())
            # parsimony: the lowest order within 5% of the best cross-validated error
            order = min(k for k, v in cv.items() if v <= 1.05 * best)
        A = _poly_design(x, order, dd)
        G0, G1 = _poly_constraints(grid, order, with_diff)
        extra = (A.shape[1] - 1,) if with_diff else ()
        c = _cvx_fit(A, y, G0, G1, extra)
        active, note = _active(A, y, G0, G1, extra, grid)
        yhat = A @ c
        coefs = {f"a{k}": float(c[k]) for k in range(order + 1)}
        a_diff = float(c[-1]) if with_diff else 0.0
        if with_diff:
            coefs["a_diff"] = a_diff
        a = [float(v) for v in c[: order + 1]]
        conversion = None
    else:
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
        c = _cvx_fit(A, y, G0, G1, extra)
        active, note = _active(A, y, G0, G1, extra, grid)
        yhat = A @ c
        a_diff = float(c[2]) if with_diff else 0.0
        coefs = {"I0_a": float(c[0]), "k_a_v_per_n1.5": float(c[1]), "v_ref_v": v_ref}
        if with_diff:
            coefs["a_diff"] = a_diff
        # the model takes a polynomial in dF: fit a constrained cubic to the physics curve
        gd = np.linspace(lo, hi, 201)
        target = c[0] + c[1] * phys_cols(gd, v_ref)
        P = _poly_design(gd, 3)
        H0, H1 = _poly_constraints(grid, 3, False)
        a = [float(v) for v in _cvx_fit(P, target, H0, H1)]
        err = P @ np.array(a) - target
        conversion = {
            "polynomial_order": 3,
            "at_voltage_v": v_ref,
            "rmse_a": float(np.sqrt(np.mean(err**2))),
            "max_abs_error_a": float(np.max(np.abs(err))),
        }
        order = None
    r2, rmse = r2_rmse(y, yhat)

    # ---- warnings ---------------------------------------------------------------------------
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
    vr = None
    if V is not None:
        _, vm = _level_means(x, V)
        vr = (float(np.min(V)), float(np.max(V)))
        sag = (np.max(vm) - np.min(vm)) / np.max(vm)
        if sag > SAG_WARN:
            warnings.append(
                f"voltage sag: pack voltage falls {100 * sag:.1f}% across the test "
                f"({np.max(vm):.2f} V -> {np.min(vm):.2f} V); at a given throttle the current "
                "depends on it, which a dF-only polynomial cannot represent: test at the "
                "voltage you fly (--model physics divides by the measured voltage)"
            )
    if not active:
        note = "inactive (the unconstrained fit already satisfies it)"
    a4 = (list(a) + [0.0] * 4)[:4]
    return CurrentFit(
        model=model,
        order=order,
        coefficients=coefs,
        a=a4,
        a_diff=a_diff,
        throttle_range=(lo, hi),
        r2=float(r2),
        rmse_a=float(rmse),
        n_points=len(x),
        n_levels=n_lv,
        constraint_active=active,
        constraint_note=note,
        warnings=warnings,
        source=str(src),
        cv_rmse_a={str(k): v for k, v in cv.items()},
        conversion=conversion,
        voltage_range_v=vr,
        notes=notes,
        data=samples,
    )


SHIPPED_BENCH_CSV = "current_tyto.csv"


def shipped_bench_csv() -> Path:
    """The shipped current bench recording (Tyto/RCbenchmark export: throttle steps, current
    [A]): package data if installed with it, else the source checkout's
    ``identification/bench/`` folder.

    Example::

        fit = fit_current(shipped_bench_csv())
    """
    from importlib import resources

    pkg = resources.files("energympc") / "data" / SHIPPED_BENCH_CSV
    if pkg.is_file():
        return Path(str(pkg))
    repo = Path(__file__).resolve().parents[2] / "identification" / "bench" / SHIPPED_BENCH_CSV
    if repo.is_file():
        return repo
    raise InputError(
        f"shipped bench recording '{SHIPPED_BENCH_CSV}' not found in the package data; "
        "pass a Tyto/RCbenchmark CSV instead"
    )
