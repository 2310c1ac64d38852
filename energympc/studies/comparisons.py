"""A Pareto study's runs against the limits of the manoeuvre (:mod:`energympc.studies.pareto`):
the convex lower bound (:mod:`.bound`) and the achievable open-loop optimum (:mod:`.optimum`),
both cached per problem and code (:mod:`.cache`), and the study's NMPC flown along the optimum's
path (:func:`optimal_path_point`).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..vehicle.model import IP, IQ, IV
from . import front
from .measures import MEASURES, run_use
from .point import base_task, manoeuvre_for, params_for, simulate_point
from .spec import StudySpec

#: source files (relative to energympc/) of the code that computes the cached results (the
#: solve, the model's curves and hover use of :mod:`.measures`, the parameters): a change to any
#: of them is a new cache key (:func:`energympc.studies.cache.cached`)
_SHARED_CODE = ["studies/measures.py", "vehicle/model.py", "vehicle/parameters.py", "battery/*.py"]
OPTIMUM_CODE = ["studies/optimum.py", *_SHARED_CODE]
BOUND_CODE = ["studies/bound.py", *_SHARED_CODE]


def bound_comparison(spec, df, params) -> dict:
    """The convex lower bound of the manoeuvre and the tracking-only / knee runs' ratios to it."""
    from .bound import problem_for_manoeuvre, solve_bound
    from .cache import cached

    man = manoeuvre_for(spec.manoeuvre, spec.manoeuvres_file)
    b = cached("bound", _problem_key(man, params), BOUND_CODE,
               lambda: solve_bound(problem_for_manoeuvre(man, params), params))  # fmt: skip
    ok = df["reached"].astype(bool) & ~df["ground_contact"].astype(bool)
    keys = ("charge_mah", "energy_wh", "soc_used_pct", "charge_mah_above_hover",
            "energy_wh_above_hover")  # fmt: skip
    out = {"bound": {k: b[k] for k in keys}}
    if ok.any():
        use = df.loc[ok, "charge_mah"]
        out["ratio_to_bound"] = float(use.iloc[0] / b["charge_mah"])
        out["min_ratio_to_bound"] = float(use.min() / b["charge_mah"])
        out["bound_below_all_reached_runs"] = bool(
            (use > b["charge_mah"]).all() and (df.loc[ok, "energy_wh"] > b["energy_wh"]).all()
        )
        out["energy_ratio_to_bound"] = float(df.loc[ok, "energy_wh"].iloc[0] / b["energy_wh"])
        above = df.loc[ok, "charge_mah_above_hover"]
        hb = b["charge_mah_above_hover"]
        # Above hover the bound is ~0 or below (Jensen): the ratio is then not finite and the
        # absolute gap is the informative number.
        out["ratio_to_bound_above_hover"] = float(above.iloc[0] / hb) if hb > 0 else None
        out["gap_above_hover_mah"] = float(above.min() - max(hb, 0.0))
    return out


def optimum_comparison(spec: StudySpec, df: pd.DataFrame, params, *, nodes: int = 25,
                       optimum: dict | None = None, cache_dir=None,
                       path_point: bool = True) -> dict:  # fmt: skip
    """The achievable optimum (:mod:`energympc.studies.optimum`, terminal energy) of the
    manoeuvre at the study's initial SOC and how close the runs get to it above hover:

    ``best_above_hover_ratio = (E_best - E_hover) / (E_opt - E_hover)`` for the lowest-energy
    run that reaches the target, ``knee_above_hover_ratio`` the same for the knee (None when the
    optimum is not above hover: then the ratio has no meaning, ``ratio_note`` says why)."""
    from .measures import hover_use
    from .optimum import summary

    man = manoeuvre_for(spec.manoeuvre, spec.manoeuvres_file)
    soc = float(params.battery["initial_soc_pct"])
    if optimum is None:
        optimum = cached_optimum(man, params, soc, nodes, cache_dir)
    opt = optimum
    e_hov = hover_use(params, man.duration_s, soc)["energy_wh"]
    out = {
        "v_min_cell": float(params.battery["v_min_cell_v"]),
        "initial_soc_pct": soc,
        "hover_energy_wh": e_hov,
        "open_loop_min_energy_wh": opt["energy_wh"],
        "open_loop_min_energy_wh_above_hover": None
        if opt["energy_wh"] is None
        else opt["energy_wh"] - e_hov,
        "open_loop": summary(opt),
        "best_above_hover_ratio": None,
        "knee_above_hover_ratio": None,
    }
    ok = df["reached"].to_numpy(bool)
    if opt["energy_wh"] is None:
        out["ratio_note"] = "no open-loop optimum: " + str(opt.get("reason"))
        return out
    denom = opt["energy_wh"] - e_hov
    if not denom > 0:
        out["ratio_note"] = (
            f"the open-loop optimum is {denom:+.2e} Wh from hovering: moving costs nothing "
            "measurable above hover (the tolerances allow it), so a ratio above hover is undefined"
        )
        return out
    e = df["energy_wh"].to_numpy(float)
    if ok.any():
        best = int(np.flatnonzero(ok)[np.argmin(e[ok])])
        out["best_index"] = best
        out["best_source"] = "sweep"
        out["sweep_best_above_hover_ratio"] = float((e[best] - e_hov) / denom)
        out["best_above_hover_ratio"] = out["sweep_best_above_hover_ratio"]
    if path_point and spec.controller == "nmpc" and opt.get("X") is not None:
        # the same NMPC, tracking-only, flown along the optimum's path instead of the
        # manoeuvre's reference: the energy-aware controller as planner + tracker
        path = optimal_path_point(spec, opt, man)
        path["above_hover_ratio"] = float((path["energy_wh"] - e_hov) / denom)
        out["optimal_path"] = path
        best_e = e[out["best_index"]] if "best_index" in out else math.inf
        if path["reached"] and path["energy_wh"] < best_e:
            out["best_source"] = "optimal_path"
            out["best_above_hover_ratio"] = path["above_hover_ratio"]
    k = front.knee(df["tracking_rms_m"].to_numpy(float), df[MEASURES[spec.measure]].to_numpy(float),
                   df["pareto"].to_numpy(bool) if "pareto" in df else ok)  # fmt: skip
    if k is not None:
        out["knee_above_hover_ratio"] = float((e[k] - e_hov) / denom)
    return out


def optimal_path_point(spec: StudySpec, opt: dict, man, *, plant_params=None,
                       plant_rate_hz: float | None = None) -> dict:  # fmt: skip
    """One closed-loop run: the study's NMPC with tracking-only weights, its reference the
    open-loop optimum's path (:func:`optimal_path_reference`), same plant, wind and initial state
    as the sweep; or a ``plant_params`` / ``plant_rate_hz`` plant instead (model mismatch: the
    path's robustness). Energy, its part above the flown plant's hover and the reached flag are
    the run's; the tracking error is against the manoeuvre's own reference (what the sweep's
    points are measured by)."""
    task = {**base_task(spec), "task_id": "optimal_path", "kind": "optimal_path",
            "weight": 0.0}  # fmt: skip
    g = params_for(spec.params_file, spec.initial_soc_pct).gravity_mps2
    ref, offset = optimal_path_reference(opt, man, g)
    plant = {"plant_params": plant_params} if plant_params is not None else {}
    if plant_rate_hz is not None:
        plant["plant_rate_hz"] = float(plant_rate_hz)
    res, man, params, _ = simulate_point(task, reference=ref, **plant)
    m = res.metrics
    t = res.df["t_s"].to_numpy()
    pos = res.df[["pn_m", "pe_m", "pd_m"]].to_numpy()
    err = np.linalg.norm(pos - man.reference().states(t)[:, IP], axis=1)
    use = run_use(m, plant_params or params, man.duration_s)
    return {
        "reference": "open-loop optimum's path, moved onto the target, its own tilt",
        "end_offset_m": float(np.linalg.norm(offset)),
        "weight": 0.0,
        "energy_wh": use["energy_wh"],
        "energy_wh_above_hover": use["energy_wh_above_hover"],
        "final_position_error_m": float(err[-1]),
        "tracking_rms_m": float(np.sqrt(np.mean(err**2))),
        "reached": bool(m["finite"] and err[-1] <= man.tolerance_m),
        "min_cell_voltage_v": m["min_cell_voltage_v"],
        "peak_current_a": m["peak_current_a"],
    }


def optimal_path_reference(opt: dict, man, gravity_mps2: float = 9.81):
    """(:class:`energympc.control.reference.Trajectory`, end offset [m]) of the optimum's path:
    its positions and velocities, and the attitude that flies them at the manoeuvre's yaw.

    The optimum's energy fixes its path but not its attitude: yaw costs next to nothing (the
    valley is flat to ~1e-6 Wh), so IPOPT's yaw is wherever its iterates went, and which start
    wins is decided by rounding. On relocate_2m (10 intervals) the straight-line start ends
    4e-6 Wh above the hover start, on a plan that spins 180 deg in 0.5 s; tracked, that plan
    flew at 69 A on 0.550 Wh against 0.355 (the failure seen on another CPU). So the attitude is
    the path's own (the thrust along body -z): at the manoeuvre's yaw psi, the tilt that
    points the thrust along a - g, with a = dv/dt of the path (central differences; level at
    both ends, at rest there), i.e. in the yawed frame theta = atan2(-a_f, g - a_d),
    phi = asin(a_r / |g - a|); body rates from the ZYX kinematics of (phi, theta, psi).
    The optimum also stops on the edge of the target's tolerance (it may: that is its cheapest);
    tracked as is, the closed loop ends just outside it, so the path is moved onto the target,
    the end offset blended in with a smoothstep s = 3 tau^2 - 2 tau^3 (at rest at both ends; a
    few cm: its cost is far below a mWh)."""
    from ..control.reference import Trajectory
    from ..vehicle.quaternion import from_euler, multiply, to_euler

    t_s, X = np.asarray(opt["t_s"], float), np.array(opt["X"], float)
    T = float(t_s[-1])
    mref = man.reference().states(t_s)
    offset = mref[-1, IP] - X[-1, IP]
    tau = t_s / T
    X[:, IP] += np.outer(3 * tau**2 - 2 * tau**3, offset)
    X[:, IV] += np.outer((6 * tau - 6 * tau**2) / T, offset)
    acc = np.gradient(X[:, IV], t_s, axis=0)
    acc[[0, -1]] = 0.0
    psi = to_euler(mref[:, IQ])[:, 2]
    a_f = np.cos(psi) * acc[:, 0] + np.sin(psi) * acc[:, 1]  # forward / right at the yaw
    a_r = -np.sin(psi) * acc[:, 0] + np.cos(psi) * acc[:, 1]
    f_d = gravity_mps2 - acc[:, 2]
    theta = np.arctan2(-a_f, f_d)
    phi = np.arcsin(a_r / np.sqrt(a_f**2 + a_r**2 + f_d**2))
    # q = q_z(psi) o q_y(theta) o q_x(phi), on the manoeuvre's own yaw quaternion (its sign
    # kept from node to node, so the interpolation never crosses -q)
    X[:, IQ] = multiply(mref[:, IQ].T, from_euler(phi, theta, 0.0 * psi)).T
    d_phi, d_theta = np.gradient(phi, t_s), np.gradient(theta, t_s)
    d_psi = mref[:, 5]  # the manoeuvre's yaw rate (upright)
    X[:, 3] = d_phi - d_psi * np.sin(theta)
    X[:, 4] = d_theta * np.cos(phi) + d_psi * np.cos(theta) * np.sin(phi)
    X[:, 5] = -d_theta * np.sin(phi) + d_psi * np.cos(theta) * np.cos(phi)
    return Trajectory(t_s, X, source="open-loop optimum"), offset


def _problem_key(man, params, *extra) -> list:
    from ..vehicle.parameters import load_constraints

    c = load_constraints()
    return [man.to_dict(), params.to_dict(), list(c.u_lower), list(c.u_upper), c.z_max_m, *extra]


def cached_optimum(man, params, soc_pct: float, nodes: int, cache_dir=None) -> dict:
    """:func:`energympc.studies.optimum.optimum_for_manoeuvre` through :mod:`.cache` (``cache_dir``:
    its folder; default the user cache, False: none): the IPOPT solve runs once per problem and
    code, as the C build does."""
    from .cache import cached
    from .optimum import optimum_for_manoeuvre

    return cached("optimum", _problem_key(man, params, soc_pct, nodes), OPTIMUM_CODE,
                  lambda: optimum_for_manoeuvre(man, params, soc_pct, nodes=nodes), cache_dir,
                  arrays=("t_s", "X", "U"))  # fmt: skip


def manoeuvre_optimum(man, params, *, nodes: int = 25, bound: bool = True) -> dict:
    """``energympc optimum``: the open-loop optimum of ``man`` at the initial SOC of ``params``
    (:func:`energympc.studies.optimum.summary`, ``nodes`` intervals) and (``bound``) the convex
    lower bound's energy [Wh] and hover floor beside it."""
    from .bound import problem_for_manoeuvre, solve_bound
    from .optimum import optimum_for_manoeuvre, summary

    soc = float(params.battery["initial_soc_pct"])
    out = {"manoeuvre": man.id, "duration_s": man.duration_s, "initial_soc_pct": soc}
    out.update(summary(optimum_for_manoeuvre(man, params, soc, nodes=nodes)))
    if bound:
        b = solve_bound(problem_for_manoeuvre(man, params), params)
        out["bound_energy_wh"] = b["energy_wh"]
        out["bound_energy_wh_above_hover"] = b["energy_wh_above_hover"]
        out["bound_hover_floor"] = b["hover_floor"]
    return out
