"""One point of a Pareto study: a closed-loop run of the manoeuvre with the point's runtime tuning
(energy weight and scales, or a power cap), and its row of metrics (the study:
:mod:`energympc.studies.pareto`). Top-level functions, so that process pools and dask can pickle
them; parameters, manoeuvres and controllers are cached per worker process.
"""

from __future__ import annotations

import json
import math
from functools import lru_cache

import numpy as np

from ..errors import InputError
from ..vehicle.model import IDF
from .measures import run_use
from .spec import StudySpec

NMPC_MEASURE = {"charge": "charge_mah", "soc": "soc_pct", "energy": "energy_wh"}


@lru_cache(maxsize=8)
def params_for(path: str | None, soc_pct: float | None = None):
    """Parameters of ``path`` with the initial SOC ``soc_pct`` (None: the file's)."""
    from ..vehicle.parameters import load_params

    params = load_params(path)
    if soc_pct is None:
        return params
    return params.replace(**{"battery.initial_soc_pct": float(soc_pct)})


@lru_cache(maxsize=8)
def manoeuvre_for(mid: str, path: str | None):
    """Manoeuvre ``mid`` of the library ``path`` (None: the shipped one)."""
    from ..simulation.manoeuvres import get_manoeuvre

    return get_manoeuvre(mid, path)


_CONTROLLERS: dict[str, object] = {}


def controller_for(task: dict, params):
    """One controller per worker process and structure, reused across points: only the runtime
    tuning changes between runs (the compiled solver is loaded once, never rebuilt)."""
    key = json.dumps(
        [task["controller"], task.get("solver"), task.get("mode"), task.get("nmpc", {}),
         task.get("params_file")], sort_keys=True, default=str,
    )  # fmt: skip
    ctrl = _CONTROLLERS.get(key)
    if ctrl is None:
        ctrl = build_controller(task, params)
        _CONTROLLERS[key] = ctrl
    return ctrl


def build_controller(task: dict, params):
    if task["controller"] == "pid":
        from ..control.pid import CascadedPID

        return CascadedPID(params)
    from ..control import nmpc

    cfg = nmpc.NMPCConfig.from_constraints(**task.get("nmpc", {}))
    return nmpc.NMPCController(cfg, params=params, solver=task.get("solver", "embedded"),
                               mode=task.get("mode", "rti"))  # fmt: skip


def base_task(spec: StudySpec) -> dict:
    """The task fields every point of ``spec`` shares (a point adds its id, kind, weight...)."""
    return {
        "manoeuvre": spec.manoeuvre, "measure": spec.measure, "controller": spec.controller,
        "solver": spec.solver, "mode": spec.mode, "nmpc": dict(spec.nmpc), "seed": spec.seed,
        "manoeuvres_file": spec.manoeuvres_file, "params_file": spec.params_file,
        "initial_soc_pct": spec.initial_soc_pct, "battery_estimate": spec.battery_estimate,
    }  # fmt: skip


def solver_name(spec: StudySpec) -> str:
    """Name of the study's solver (the string ``energympc bench`` reports for it)."""
    ctrl = controller_for(base_task(spec), params_for(spec.params_file, spec.initial_soc_pct))
    return str(getattr(ctrl, "solver_name", getattr(ctrl, "name", spec.controller)))


@lru_cache(maxsize=4)
def _throttle_current_table(params_file: str | None, soc_pct: float | None = None):
    """(I [A], dF) on a fine throttle grid from :func:`energympc.vehicle.model.current`
    (dFdiff = 0), rested pack at the initial SOC."""
    from .measures import current_at

    dF = np.linspace(0.0, 1.0, 20001)
    i_a = np.maximum.accumulate(current_at(params_for(params_file, soc_pct), dF))
    return i_a, dF


def throttle_for_current(i_cap_a: float, params_file: str | None = None,
                         soc_pct: float | None = None) -> float:  # fmt: skip
    """Largest throttle dF in [0, 1] with I(dF, 0) <= ``i_cap_a`` [A] (to 5e-5 in dF)."""
    i_a, dF = _throttle_current_table(params_file, soc_pct)
    return float(np.interp(i_cap_a, i_a, dF, left=0.0, right=1.0))


@lru_cache(maxsize=16)
def _u_upper(nmpc_json: str) -> tuple:
    from ..ocp import NMPCConfig

    return tuple(NMPCConfig.from_constraints(**json.loads(nmpc_json)).u_upper)


def energy_tuning(task: dict) -> dict:
    """NMPCConfig changes of one point (runtime parameters of the compiled solver): energy
    weight and scales, and for an epsilon point the throttle cap of its power cap ``eps`` [A]."""
    w = float(task.get("weight", 0.0))
    eps = task.get("eps")
    hi = list(_u_upper(json.dumps(task.get("nmpc", {}), sort_keys=True, default=str)))
    if eps is not None:
        hi[IDF] = min(
            hi[IDF],
            throttle_for_current(float(eps), task.get("params_file"), task.get("initial_soc_pct")),
        )
    return {
        "w_track": 1.0 - w,
        "w_energy": w,
        "energy_measure": NMPC_MEASURE[task["measure"]],
        "track_scale": float(task.get("track_scale", 1.0)),
        "energy_scale": float(task.get("energy_scale", 1.0)),
        "energy_eps": math.inf,  # no horizon cap (see energympc.studies.pareto)
        "u_upper": tuple(hi),
    }


def _apply_tuning(ctrl, changes: dict):
    if hasattr(ctrl, "update_tuning"):
        ctrl.update_tuning(**changes)
    elif hasattr(ctrl, "set_config"):
        ctrl.set_config(ctrl.config.replace(**changes))
    else:
        raise InputError(f"controller {getattr(ctrl, 'name', ctrl)!r} has no runtime tuning")


def simulate_point(task: dict, reference=None, **plant):
    """(SimResult, manoeuvre, params, controller) of one study point; ``reference``: flown
    instead of the manoeuvre's (the open-loop optimum's path, :func:`optimal_path_point`);
    ``plant``: ``plant_params`` / ``plant_rate_hz`` of the simulator (a mismatched plant)."""
    from ..simulation import simulate
    from ..simulation.battery_estimate import DEFAULT_KIND, battery_observer

    params = params_for(task.get("params_file"), task.get("initial_soc_pct"))
    man = manoeuvre_for(task["manoeuvre"], task.get("manoeuvres_file"))
    ctrl = flown = controller_for(task, params)
    wind = man.wind_model()
    if task["controller"] == "nmpc":
        # the NMPC's model gets the manoeuvre's mean wind (what a wind estimate would give; the
        # gusts stay unknown): without it a steady wind leaves an offset the OCP cannot see
        mean = (0.0, 0.0, 0.0) if wind is None else tuple(float(v) for v in wind.mean_velocity_mps)
        _apply_tuning(ctrl, {**energy_tuning(task), "wind_mps": mean})
    run = simulate
    observer = battery_observer(task.get("battery_estimate", DEFAULT_KIND), params,
                                seed=int(task.get("seed", 0)))  # fmt: skip
    if observer is not None and task["controller"] == "nmpc":
        flown = _margined(ctrl, observer)
    if task.get("budget_wh") is not None:  # the governor steps in Python, between C steps
        from ..control.budget import EnergyBudget

        budget = EnergyBudget(float(task["budget_wh"]), man.duration_s, params)
        flown = budget.governed(budget.row(flown))
    elif compiled_loop() and task["controller"] == "nmpc" and observer is None:
        from ..simulation.compiled import simulate_compiled, supports

        run = simulate_compiled if supports(ctrl) else simulate
    res = run(
        flown, reference or man.reference(), man.duration_s, params, x0=man.x0(params),
        wind=wind, seed=int(task.get("seed", 0)),
        position_tolerance_m=man.tolerance_m, **plant,
        **({"battery": observer} if observer is not None else {}),
    )  # fmt: skip
    if task.get("budget_wh") is not None:
        res.metrics.update(flown.budget.summary(res.metrics))
    return res, man, params, ctrl


_MARGINS: dict[int, object] = {}


def _margined(ctrl, observer):
    """The cached NMPC with its voltage margin (one wrapper per controller: it restores the base
    limit at every run's reset); the estimator in the loop (C closed loop: none yet)."""
    from ..simulation.battery_estimate import VoltageMargin

    m = _MARGINS.get(id(ctrl))
    if m is None or m.inner is not ctrl:
        m = _MARGINS[id(ctrl)] = VoltageMargin(ctrl, observer)
    m.observer = observer
    return m


def compiled_loop() -> bool:
    """Closed loops of the plain embedded RTI run in C (plant + controller, one call per run:
    :mod:`energympc.simulation.compiled`); ``ENERGYMPC_PYTHON_LOOP=1`` runs them in the
    Python simulator instead (the same C controller, the plant stepped from Python)."""
    import os

    return os.environ.get("ENERGYMPC_PYTHON_LOOP", "") != "1"


def run_point(task: dict) -> dict:
    """Closed-loop run of one study point; a row of metrics (units in the names)."""
    res, man, params, ctrl = simulate_point(task)
    ref = man.reference()
    m = res.metrics
    use = run_use(m, params, man.duration_s)
    speed = np.linalg.norm(res.df[["vn_mps", "ve_mps", "vd_mps"]].to_numpy(), axis=1)
    reached = bool(m["finite"] and m["final_position_error_m"] <= man.tolerance_m)
    row = {
        "manoeuvre": task["manoeuvre"],
        "kind": task.get("kind", "sweep"),
        "weight": float(task.get("weight", 0.0)),
        "eps": task.get("eps"),
        "throttle_cap": energy_tuning(task)["u_upper"][2] if task["controller"] == "nmpc" else None,
        **use,
        "peak_current_a": m["peak_current_a"],
        "min_cell_voltage_v": m["min_cell_voltage_v"],
        "tracking_rms_m": m["tracking_rms_m"],
        "attitude_rms_deg": m["attitude_rms_deg"],
        "final_position_error_m": m["final_position_error_m"],
        "settling_time_s": m["settling_time_s"],
        "max_tilt_deg": m["max_tilt_deg"],
        "max_speed_mps": float(np.max(speed)),
        "solve_ms_median": m["solve_ms_median"],
        "solve_ms_p99": m["solve_ms_p99"],
        "failures": m["controller_failures"],
        "ground_contact": m["ground_contact"],
        "reached": reached,
    }
    if "budget_held" in m:  # a budget point (method "budget")
        row.update(budget_wh=task.get("budget_wh"), budget_held=m.get("budget_held"),
                   budget_slack_wh_max=m.get("budget_slack_wh_max"))  # fmt: skip
    if task["controller"] == "nmpc":
        from ..simulation.cost import closed_loop_cost

        row["tracking_cost"] = closed_loop_cost(res.df, ref, ctrl.cfg)
        row.update(horizon_costs(res.steps, ref, ctrl))
    return row


def horizon_costs(steps: list[dict], ref, ctrl) -> dict:
    """Mean over the run's control steps of the plan's horizon tracking cost J_track (eq. 16,
    unweighted) and battery use in the controller's measure (the OCP's own definitions, see
    :meth:`energympc.control.nmpc.NMPCController.plan_cost_terms`): the utopia/nadir values of the
    scales."""
    jt, je = [], []
    for s in steps:
        if s.get("predicted_x") is None or s.get("predicted_u") is None or not s.get("ok", True):
            continue
        # the compiled closed loop evaluated them in C (the same generated function)
        j_track, j_energy = s.get("plan_cost_terms") or ctrl.plan_cost_terms(s, ref)
        jt.append(j_track)
        je.append(j_energy)
    return {
        "ocp_track_mean": float(np.mean(jt)) if jt else None,
        "ocp_energy_mean": float(np.mean(je)) if je else None,
    }
