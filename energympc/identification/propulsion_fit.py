"""Thrust and electrical power against throttle and supply voltage, from thrust-stand exports
(issue 9, the lead's battery/propulsion contract).

The ESC hands the motor a fraction of the pack voltage, so what sets the rotor is an effective
throttle

    dF_eff = dF (V / V_ref)^gamma                                   (gamma = 1: ideal ESC)
    T      = -(c2 dF_eff^2 + c1 dF_eff + c0)                        (report eq. 7 at V = V_ref)
    P      = V_ref (a0 + a1 dF_eff + ... + aK dF_eff^K),  K = 2 or 3   (electrical power V I)

with the parameter file's conventions (eq. 7 gives the measured F_D, negative = lift; the current
curve ``battery.current_a`` is the bench current at V_ref). V_ref is the median supply voltage of
the bench. The equations are the battery package's and the model's (:func:`propulsion_functions`
composes them in CasADi), evaluated numerically through ``ca.Function``s.
For a fixed gamma the coefficients enter linearly: they are solved by linear least squares, and
gamma by ``scipy.optimize.least_squares`` over that profile (variable projection). gamma is only
fitted when the supply voltage varies independently of the throttle (several sessions, a
variable supply); a battery that only sags with the load leaves gamma and the polynomial shape
confounded, so gamma is then fixed at its physical prior 1 with a warning.

Errors are reported as a relative RMSE: RMSE / mean(|measured|) over the points used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError

MIN_THROTTLE = 0.05  # below: motor stopped or at idle, not on the thrust curve
MIN_POINTS = 6
INDEP_V_SPREAD = 0.02  # relative spread of V not explained by dF needed to fit gamma
GAMMA_BOUNDS = (0.2, 3.0)
TREND_MIN_SPREAD_V = 0.05  # voltage spread [V] across sessions below which no dT/dV is reported
COLLAPSE = 0.8  # a supply below 80 % of the median: current limit / collapse, excluded


@lru_cache(maxsize=4)
def propulsion_functions(power_order: int = 3):
    """CasADi functions of the map, composed from the battery package's propulsion equations
    (:func:`energympc.battery.propulsion.effective_throttle`, ``bench_power_w``) and the model's
    eq. 7 (:func:`energympc.vehicle.model.thrust_magnitude`):

    - ``dF_eff(dF, V, V_ref, gamma)``
    - ``thrust_n(dF, V, V_ref, gamma, c)``: thrust magnitude [N] for eq. 7 coefficients
      c = (c2, c1, c0) of the parameter file (F_D = c2 d^2 + c1 d + c0, negative = lift)
    - ``power_w(dF, V, V_ref, gamma, a)``: electrical power [W] = V_ref I_ref(dF_eff), with the
      bench current curve a = (a0..aK) [A] of ``battery.current_a`` (K = power_order)."""
    import casadi as ca

    from ..battery.propulsion import bench_power_w, effective_throttle
    from ..vehicle.model import NP, PI, thrust_magnitude

    dF, v, v_ref, gamma = (ca.SX.sym(n) for n in ("dF", "v", "v_ref", "gamma"))
    c = ca.SX.sym("c", 3)
    a = ca.SX.sym("a", power_order + 1)
    bs = {"v_ref_v": v_ref, "voltage_exponent": gamma, "cur_a_diff": 0.0}
    for k in range(4):
        bs[f"cur_a{k}"] = a[k] if k <= power_order else 0.0
    x = effective_throttle(dF, v, bs)
    p = ca.SX.zeros(NP)
    for k, name in enumerate(("thrust_c2", "thrust_c1", "thrust_c0")):
        p[PI[name]] = c[k]
    thrust = thrust_magnitude(x, p)
    power = bench_power_w(x, 0.0, bs)
    args, names = [dF, v, v_ref, gamma], ["dF", "v", "v_ref", "gamma"]
    return {
        "dF_eff": ca.Function("dF_eff", args, [x], names, ["dF_eff"]),
        "thrust_n": ca.Function("thrust_n", [*args, c], [thrust], [*names, "c"], ["thrust_n"]),
        "power_w": ca.Function("power_w", [*args, a], [power], [*names, "a"], ["power_w"]),
    }


def _eval(fn, dF, v, v_ref, gamma, coef=None):
    """Vectorised evaluation of a map function over samples (dF, v)."""
    n = len(dF)
    f = fn.map(n)
    args = [np.asarray(dF, float)[None, :], np.asarray(v, float)[None, :], v_ref, gamma]
    if coef is not None:
        args.append(np.repeat(np.asarray(coef, float)[:, None], n, axis=1))
    return np.asarray(f(*args)).ravel()


def _design(fn, k, dF, v, v_ref, gamma):
    """Columns of the map's linear dependence on its coefficients (unit coefficient vectors)."""
    return np.column_stack([_eval(fn, dF, v, v_ref, gamma, np.eye(k)[j]) for j in range(k)])


def rel_rmse(pred, meas) -> float:
    meas = np.asarray(meas, float)
    return float(np.sqrt(np.mean((np.asarray(pred) - meas) ** 2)) / np.mean(np.abs(meas)))


# --------------------------------------------------------------------------------------------
def read_bench(paths, esc_range_us=(1000.0, 2000.0)) -> tuple[pd.DataFrame, list[str]]:
    """Pooled points (dF, voltage_v, thrust_n, power_w, session) of one or more Tyto exports."""
    from ..io.tyto import read_tyto

    frames, warnings = [], []
    for k, path in enumerate([paths] if isinstance(paths, str | Path) else paths):
        p = Path(path)
        if not p.exists():
            raise InputError(f"{p}: file not found")
        df = read_tyto(p, esc_range_us=esc_range_us)
        for col in ("thrust_n", "voltage_v"):
            if col not in df.columns or not np.isfinite(df[col]).any():
                raise InputError(
                    f"{p}: column '{'Thrust (gf)' if col == 'thrust_n' else 'Voltage (V)'}' "
                    "missing or empty (fit-propulsion needs thrust and supply voltage)"
                )
        if "power_w" not in df.columns or not np.isfinite(df["power_w"]).any():
            if "current_a" not in df.columns:
                raise InputError(f"{p}: column 'Current (A)' or 'Electrical Power (W)' missing")
            df["power_w"] = df["voltage_v"] * df["current_a"]
        d = df[["dF", "voltage_v", "thrust_n", "power_w"]].copy()
        d["session"] = k
        d.attrs = {}
        ok = np.isfinite(d[["dF", "voltage_v", "thrust_n", "power_w"]].to_numpy()).all(axis=1)
        if (~ok).any():
            warnings.append(f"{p.name}: skipped {int((~ok).sum())} rows with empty cells")
        d = d[ok]
        idle = d.dF < MIN_THROTTLE
        if idle.any():
            warnings.append(
                f"{p.name}: skipped {int(idle.sum())} rows at throttle < {MIN_THROTTLE:g} "
                "(motor stopped or idle)"
            )
        d = d[~idle]
        if len(d):
            low = d.voltage_v < COLLAPSE * d.voltage_v.median()
            if low.any():
                warnings.append(
                    f"{p.name}: excluded {int(low.sum())} rows whose supply voltage collapsed "
                    f"below {COLLAPSE:.0%} of the median (current limit or a failing pack)"
                )
                d = d[~low]
        frames.append(d)
    out = pd.concat(frames, ignore_index=True)
    if len(out) < MIN_POINTS:
        raise InputError(
            f"{paths if isinstance(paths, str | Path) else paths[0]}: column 'Thrust (gf)': "
            f"{len(out)} usable rows with the motor running, expected at least {MIN_POINTS}"
        )
    return out, warnings


@dataclass
class PropulsionFit:
    gamma: float
    gamma_fitted: bool
    gamma_ci95: tuple[float, float] | None
    v_ref_v: float
    thrust_c: tuple[float, float, float]  # eq. 7 c2, c1, c0 [N] (F_D, negative = lift)
    power_p: tuple[float, ...]  # bench current curve a0..aK [A] at V_ref
    thrust_rel_rmse: float
    power_rel_rmse: float
    dF_range: tuple[float, float]
    dF_eff_range: tuple[float, float]
    voltage_range_v: tuple[float, float]
    n_points: int
    sources: list[str]
    warnings: list[str]
    data: pd.DataFrame
    predicted: dict | None = None
    notes: list[str] = field(default_factory=list)
    trend: list[dict] = field(default_factory=list)

    def thrust(self, dF, v):
        fn = propulsion_functions(len(self.power_p) - 1)["thrust_n"]
        return _eval(fn, np.atleast_1d(dF), np.atleast_1d(v), self.v_ref_v, self.gamma,
                     self.thrust_c)  # fmt: skip

    def power(self, dF, v):
        fn = propulsion_functions(len(self.power_p) - 1)["power_w"]
        return _eval(fn, np.atleast_1d(dF), np.atleast_1d(v), self.v_ref_v, self.gamma,
                     self.power_p)  # fmt: skip

    def dF_eff(self, dF, v):
        fn = propulsion_functions(len(self.power_p) - 1)["dF_eff"]
        return _eval(fn, np.atleast_1d(dF), np.atleast_1d(v), self.v_ref_v, self.gamma)

    def as_dict(self) -> dict:
        c2, c1, c0 = self.thrust_c
        d = {
            "thrust_rel_rmse": self.thrust_rel_rmse,
            "power_rel_rmse": self.power_rel_rmse,
            "gamma": self.gamma,
            "gamma_fitted": self.gamma_fitted,
            "gamma_ci95": list(self.gamma_ci95) if self.gamma_ci95 else None,
            "v_ref_v": self.v_ref_v,
            "thrust_n": {"c2": c2, "c1": c1, "c0": c0},  # eq. 7 (F_D, negative = lift)
            "current_a": {"a": list(self.power_p)},  # bench current at v_ref_v, P = V_ref I
            "power_w": {f"p{k}": self.v_ref_v * v for k, v in enumerate(self.power_p)},
            "dF_range": list(self.dF_range),
            "dF_eff_range": list(self.dF_eff_range),
            "voltage_range_v": list(self.voltage_range_v),
            "n_points": self.n_points,
            "sources": self.sources,
            "warnings": self.warnings,
        }
        if self.trend:
            d["thrust_voltage_trend"] = self.trend
            d["n_levels_thrust_falls_with_voltage"] = sum(
                r["dT_dV_n_per_v"] > 0 for r in self.trend
            )
            d["n_levels_compared"] = len(self.trend)
        if self.predicted is not None:
            d.update(self.predicted)
        return d


def fit_propulsion(
    paths,
    *,
    power_order: int | None = None,
    gamma: float | None = None,
    esc_range_us=(1000.0, 2000.0),  # fmt: skip
) -> PropulsionFit:
    """Fit the map of the module docstring to one or more exports of one motor and propeller."""
    paths = [paths] if isinstance(paths, str | Path) else list(paths)
    d, warnings = read_bench(paths, esc_range_us)
    dF, v, T, P = (d[c].to_numpy() for c in ("dF", "voltage_v", "thrust_n", "power_w"))
    v_ref = float(np.median(v))
    fit_gamma, g0 = _gamma_choice(d, v_ref, gamma, warnings)
    best = None
    for K in (power_order,) if power_order else (2, 3):
        cand = _fit_order(K, dF, v, T, P, v_ref, fit_gamma, g0)
        if best is None or cand[0] < best[0] - 0.002:  # cubic only if it buys > 0.2 % power RMSE
            best = cand
    _, K, g, ci, ct, cp = best
    fns = propulsion_functions(K)
    x = _eval(fns["dF_eff"], dF, v, v_ref, g)
    T_hat = _eval(fns["thrust_n"], dF, v, v_ref, g, ct)
    P_hat = _eval(fns["power_w"], dF, v, v_ref, g, cp)
    if ci is not None and (ci[1] - ci[0]) > 1.0:
        warnings.append(f"gamma = {g:.2f} is poorly identified (95 % [{ci[0]:.2f}, {ci[1]:.2f}])")
    data = d.assign(dF_eff=x, thrust_fit_n=T_hat, power_fit_w=P_hat)
    return PropulsionFit(
        gamma=g,
        gamma_fitted=bool(fit_gamma),
        gamma_ci95=ci,
        v_ref_v=v_ref,
        thrust_c=tuple(float(c) for c in ct),
        power_p=tuple(float(c) for c in cp),
        thrust_rel_rmse=rel_rmse(T_hat, T),
        power_rel_rmse=rel_rmse(P_hat, P),
        dF_range=(float(dF.min()), float(dF.max())),
        dF_eff_range=(float(x.min()), float(x.max())),
        voltage_range_v=(float(v.min()), float(v.max())),
        n_points=len(d),
        sources=[str(p) for p in paths],
        warnings=warnings,
        data=data,
        trend=_model_trend(data, fns, v_ref, g, ct) if len(paths) > 1 else [],
    )


def _gamma_choice(d: pd.DataFrame, v_ref: float, gamma, warnings: list[str]):
    """(fit gamma?, its start or fixed value): fitted only when the supply varies independently
    of the throttle and, with several sessions, when it predicts a left-out session better than
    gamma = 1."""
    dF, v = d["dF"].to_numpy(), d["voltage_v"].to_numpy()
    # does the supply vary independently of the throttle? (a sagging pack alone does not)
    A = np.column_stack([np.ones_like(dF), dF, dF**2])
    resid_v = v - A @ np.linalg.lstsq(A, v, rcond=None)[0]
    spread = float(np.ptp(np.percentile(resid_v, [5, 95]))) / v_ref
    fit_gamma = gamma is None and spread >= INDEP_V_SPREAD
    if gamma is None and not fit_gamma:
        warnings.append(
            f"the supply voltage ({v.min():.2f}-{v.max():.2f} V) varies with the throttle only "
            f"(independent spread {100 * spread:.1f} % < {100 * INDEP_V_SPREAD:.0f} %): gamma "
            "fixed at its physical prior 1 (add sessions at other voltages to fit it)"
        )
    g0 = 1.0 if gamma is None else float(gamma)
    if fit_gamma and d["session"].nunique() >= 2:
        # the sessions' voltage difference is what identifies gamma, so check it predicts a
        # left-out session better than the prior does (leave-one-session-out, thrust)
        cv = _gamma_cv(d, v_ref)
        if cv["fitted"] >= cv["fixed"]:
            fit_gamma = False
            warnings.append(
                f"gamma fitted from the sessions' voltages predicts a left-out session worse "
                f"(thrust rel. RMSE {100 * cv['fitted']:.1f} %) than gamma = 1 "
                f"({100 * cv['fixed']:.1f} %): gamma fixed at its physical prior 1"
            )
    return fit_gamma, g0


def _fit_order(K: int, dF, v, T, P, v_ref: float, fit_gamma: bool, g0: float):
    """(power rel. RMSE, K, gamma, its 95 % interval or None, thrust c, current a) with a power
    polynomial of order K: linear least squares for a given gamma, gamma by least squares on
    that profile (variable projection)."""
    from scipy.optimize import least_squares

    fns = propulsion_functions(K)

    def solve(g):
        At = _design(fns["thrust_n"], 3, dF, v, v_ref, g)
        Ap = _design(fns["power_w"], K + 1, dF, v, v_ref, g)
        ct = np.linalg.lstsq(At, T, rcond=None)[0]
        cp = np.linalg.lstsq(Ap, P, rcond=None)[0]
        return ct, cp, At @ ct - T, Ap @ cp - P

    def prof(x):
        _, _, rt, rp = solve(x[0])
        # both maps share gamma: relative residuals so thrust and power weigh alike
        return np.concatenate([rt / np.mean(np.abs(T)), rp / np.mean(np.abs(P))])

    g, ci = g0, None
    if fit_gamma:
        sol = least_squares(prof, [g0], bounds=GAMMA_BOUNDS, method="trf")
        g = float(sol.x[0])
        r = sol.fun
        dof = max(1, r.size - (3 + K + 1 + 1))
        jt = float(sol.jac[:, 0] @ sol.jac[:, 0])
        if jt > 0:
            sd = math.sqrt(float(r @ r) / dof / jt)
            ci = (g - 1.96 * sd, g + 1.96 * sd)
    ct, cp, rt, rp = solve(g)
    return rel_rmse(rp + P, P), K, g, ci, ct, cp


def _model_trend(data: pd.DataFrame, fns, v_ref: float, g: float, ct) -> list[dict]:
    """:func:`thrust_voltage_trend` of the sessions, each level with the model's slope."""
    trend = thrust_voltage_trend([s for _, s in data.groupby("session")])
    for row in trend:  # the model's slope at the same level, for comparison
        vv = np.array(row["voltage_v"])
        tt = _eval(fns["thrust_n"], np.full(vv.size, row["dF"]), vv, v_ref, g, ct)
        row["model_dT_dV_n_per_v"] = float(np.polyfit(vv, tt, 1)[0])
    return trend


def _thrust_only(dF, v, T, v_ref, gamma):
    """(gamma, c) of the thrust map alone; gamma=None fits it (profile least squares)."""
    from scipy.optimize import least_squares

    fn = propulsion_functions(2)["thrust_n"]

    def solve(g):
        A = _design(fn, 3, dF, v, v_ref, g)
        c = np.linalg.lstsq(A, T, rcond=None)[0]
        return c, A @ c - T

    g = 1.0 if gamma is None else gamma
    if gamma is None:
        g = float(least_squares(lambda x: solve(x[0])[1], [1.0], bounds=GAMMA_BOUNDS).x[0])
    return g, solve(g)[0]


def _gamma_cv(d: pd.DataFrame, v_ref: float) -> dict:
    """Leave-one-session-out thrust rel. RMSE with gamma fitted and with gamma = 1 (only the
    left-out points inside the training ranges of dF and dF_eff count)."""
    fn = propulsion_functions(2)
    err = {"fitted": [], "fixed": []}
    meas = []
    for s in d["session"].unique():
        tr, te = d[d.session != s], d[d.session == s]
        if len(tr) < MIN_POINTS or len(te) == 0:
            continue
        args = [tr[c].to_numpy() for c in ("dF", "voltage_v", "thrust_n")]
        for key, g_in in (("fitted", None), ("fixed", 1.0)):
            g, c = _thrust_only(*args, v_ref, g_in)
            x_tr = _eval(fn["dF_eff"], tr.dF.to_numpy(), tr.voltage_v.to_numpy(), v_ref, g)
            x_te = _eval(fn["dF_eff"], te.dF.to_numpy(), te.voltage_v.to_numpy(), v_ref, g)
            ok = (
                (te.dF.to_numpy() >= tr.dF.min()) & (te.dF.to_numpy() <= tr.dF.max())
                & (x_te >= x_tr.min()) & (x_te <= x_tr.max())
            )  # fmt: skip
            pred = _eval(fn["thrust_n"], te.dF.to_numpy(), te.voltage_v.to_numpy(), v_ref, g, c)
            err[key].append((pred - te.thrust_n.to_numpy())[ok])
            if key == "fixed":
                meas.append(te.thrust_n.to_numpy()[ok])
    scale = np.mean(np.abs(np.concatenate(meas))) if meas else 1.0
    return {
        k: float(np.sqrt(np.mean(np.concatenate(e) ** 2)) / scale) if e else float("inf")
        for k, e in err.items()
    }


def predict_other(fit: PropulsionFit, paths, esc_range_us=(1000.0, 2000.0)) -> dict:
    """Predict another export of the same motor and propeller; only the points inside the fitted
    throttle and effective-throttle ranges count (no extrapolation)."""
    paths = [paths] if isinstance(paths, str | Path) else list(paths)
    d, warnings = read_bench(paths, esc_range_us)
    dF, v, T, P = (d[c].to_numpy() for c in ("dF", "voltage_v", "thrust_n", "power_w"))
    x = fit.dF_eff(dF, v)
    tol = 1e-9
    inside = (
        (dF >= fit.dF_range[0] - tol)
        & (dF <= fit.dF_range[1] + tol)
        & (x >= fit.dF_eff_range[0] - tol)
        & (x <= fit.dF_eff_range[1] + tol)
    )
    n = int(inside.sum())
    out = {
        "n_predicted": n,
        "n_other": len(d),
        "predicted_sources": [str(p) for p in paths],
        "predicted_voltage_range_v": [float(v.min()), float(v.max())],
    }
    if n < len(d):
        warnings.append(
            f"prediction: {len(d) - n} of {len(d)} points of the other export lie outside the "
            "fitted throttle / effective-throttle range and are not scored"
        )
    if n == 0:
        raise InputError(
            f"{paths[0]}: column 'ESC signal (µs)': no point inside the fitted ranges "
            f"(dF {fit.dF_range[0]:.2f}-{fit.dF_range[1]:.2f}, dF_eff "
            f"{fit.dF_eff_range[0]:.2f}-{fit.dF_eff_range[1]:.2f})"
        )
    T_hat, P_hat = fit.thrust(dF[inside], v[inside]), fit.power(dF[inside], v[inside])
    out["predicted_thrust_rel_rmse"] = rel_rmse(T_hat, T[inside])
    out["predicted_power_rel_rmse"] = rel_rmse(P_hat, P[inside])
    # the same points predicted as if the voltage were the fit's V_ref (what eq. 7 alone gives)
    T_ref = fit.thrust(dF[inside], np.full(n, fit.v_ref_v))
    out["predicted_thrust_rel_rmse_without_voltage"] = rel_rmse(T_ref, T[inside])
    out["prediction_warnings"] = warnings
    fit.predicted = out
    fit.notes.append("prediction")
    fit.data.attrs["predicted"] = d.assign(
        inside=inside,
        thrust_pred_n=fit.thrust(dF, v),
        power_pred_w=fit.power(dF, v),
    )
    return out


def thrust_voltage_trend(sessions: list[pd.DataFrame], levels=None) -> list[dict]:
    """Measured thrust against supply voltage at each throttle level shared by several exports:
    the slope dT/dV [N/V] of a line through (V, T) (positive: thrust falls as the voltage falls)."""
    rows = []
    counts: dict[float, int] = {}
    for s in sessions:
        for lv in set(np.round(s.dF.to_numpy(), 3)):
            counts[lv] = counts.get(lv, 0) + 1
    common = {lv for lv, c in counts.items() if c >= 2}  # levels at least two sessions share
    for lvl in sorted(common or []) if levels is None else levels:
        pts = []
        for s in sessions:
            m = np.isclose(s.dF, lvl, atol=5e-4)
            if m.any():
                pts.append((float(s.voltage_v[m].mean()), float(s.thrust_n[m].mean())))
        vv, tt = np.array(pts).T if len(pts) >= 2 else (np.zeros(1), np.zeros(1))
        # a slope needs two supply voltages; sessions at one voltage (the same export twice,
        # or two at the same charge) say nothing about the trend and are left out
        if np.ptp(vv) > TREND_MIN_SPREAD_V:
            slope = float(np.polyfit(vv, tt, 1)[0])
            rows.append({"dF": float(lvl), "voltage_v": vv.tolist(), "thrust_n": tt.tolist(),
                         "dT_dV_n_per_v": slope})  # fmt: skip
    return rows


def params_updates(fit: PropulsionFit) -> dict:
    """Dotted parameter-file keys of the fit: eq. 7, the voltage reference and exponent, the
    bench current curve at V_ref (cubic, zero-padded) and the throttle range it covers."""
    c2, c1, c0 = fit.thrust_c
    a = list(fit.power_p) + [0.0] * (4 - len(fit.power_p))
    return {
        "thrust_n.c2": c2,
        "thrust_n.c1": c1,
        "thrust_n.c0": c0,
        "propulsion.v_ref_v": fit.v_ref_v,
        "propulsion.voltage_exponent": fit.gamma,
        "battery.current_a.a": a,
        "battery.current_a.throttle_range": [fit.dF_range[0], fit.dF_range[1]],
    }


def propulsion_lines(fit: PropulsionFit) -> list[str]:
    c2, c1, c0 = fit.thrust_c
    g = f"{fit.gamma:.3f}" + (
        f" (fitted, 95% [{fit.gamma_ci95[0]:.2f}, {fit.gamma_ci95[1]:.2f}])"
        if fit.gamma_ci95
        else (" (fitted)" if fit.gamma_fitted else " (fixed)")
    )
    lines = [
        f"fit-propulsion: {', '.join(fit.sources)} ({fit.n_points} points, "
        f"{fit.voltage_range_v[0]:.2f}-{fit.voltage_range_v[1]:.2f} V)",
        f"  dF_eff = dF (V / {fit.v_ref_v:.3f} V)^gamma,  gamma = {g}",
        f"  eq. 7: F_D = {c2:.5g} dF_eff^2 + {c1:.5g} dF_eff + {c0:.5g} [N] (thrust = -F_D)"
        f"   rel. RMSE {100 * fit.thrust_rel_rmse:.2f} %",
        f"  P = {fit.v_ref_v:.3f} V x ("
        + " + ".join(f"{p:.5g} dF_eff^{k}" for k, p in enumerate(fit.power_p))
        + f") A   rel. RMSE {100 * fit.power_rel_rmse:.2f} %",
    ]
    if fit.trend:
        up = sum(r["dT_dV_n_per_v"] > 0 for r in fit.trend)
        med = float(np.median([r["dT_dV_n_per_v"] for r in fit.trend]))
        medm = float(np.median([r["model_dT_dV_n_per_v"] for r in fit.trend]))
        lines.append(
            f"  measured: thrust falls with the voltage at {up} of {len(fit.trend)} shared "
            f"throttle levels (median dT/dV {med:.4g} N/V; model {medm:.4g} N/V)"
        )
    if fit.predicted:
        pr = fit.predicted
        lines.append(
            f"  predicted {pr['n_predicted']} of {pr['n_other']} points of "
            f"{', '.join(pr['predicted_sources'])} ({pr['predicted_voltage_range_v'][0]:.2f}-"
            f"{pr['predicted_voltage_range_v'][1]:.2f} V): thrust rel. RMSE "
            f"{100 * pr['predicted_thrust_rel_rmse']:.2f} % (at V_ref instead: "
            f"{100 * pr['predicted_thrust_rel_rmse_without_voltage']:.1f} %), power "
            f"{100 * pr['predicted_power_rel_rmse']:.2f} %"
        )
        lines += [f"  warning: {w}" for w in pr["prediction_warnings"]]
    lines += [f"  warning: {w}" for w in fit.warnings]
    return lines


def write_propulsion_report(fit: PropulsionFit, out_dir) -> list[Path]:
    """fit_propulsion.json and .png (thrust and power against dF_eff, fit and prediction)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io.atomic import save_figure, write_json

    out = Path(out_dir)
    d = fit.data
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    grid = np.linspace(*fit.dF_eff_range, 101)
    fns = propulsion_functions(len(fit.power_p) - 1)
    ones = np.full(grid.size, fit.v_ref_v)
    ax[0].plot(d.dF_eff, d.thrust_n, "o", ms=4, label="fitted data")
    ax[0].plot(grid, _eval(fns["thrust_n"], grid, ones, fit.v_ref_v, fit.gamma, fit.thrust_c),
               "k-", lw=1, label="T(dF_eff)")  # fmt: skip
    ax[1].plot(d.dF_eff, d.power_w, "o", ms=4, label="fitted data")
    ax[1].plot(grid, _eval(fns["power_w"], grid, ones, fit.v_ref_v, fit.gamma, fit.power_p),
               "k-", lw=1, label="P(dF_eff)")  # fmt: skip
    pr = d.attrs.get("predicted")
    if pr is not None:
        x = fit.dF_eff(pr.dF.to_numpy(), pr.voltage_v.to_numpy())
        ax[0].plot(x, pr.thrust_n, "s", ms=4, mfc="none", label="other export")
        ax[1].plot(x, pr.power_w, "s", ms=4, mfc="none", label="other export")
    ax[0].set_ylabel("thrust [N]")
    ax[1].set_ylabel("electrical power [W]")
    for a in ax:
        a.set_xlabel(f"dF_eff = dF (V/{fit.v_ref_v:.2f} V)^{fit.gamma:.2f}")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    paths = [save_figure(out / "fit_propulsion.png", fig, dpi=110)]
    plt.close(fig)
    paths.append(write_json(out / "fit_propulsion.json", fit.as_dict()))
    return paths
