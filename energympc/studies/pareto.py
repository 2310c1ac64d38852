"""Pareto studies: tracking error vs battery use per manoeuvre, on the embedded NMPC (issue 5).

For one manoeuvre, a study

1. runs two *anchors* in closed loop: tracking-only (w = 0) and energy-heavy (the heaviest of
   :data:`HEAVY_CANDIDATES` that still reaches the target); their OCP costs over the horizon give
   the utopia/nadir scales of the normalised weighted sum
   ``J = (1 - w) J_track / track_scale + w J_energy / energy_scale`` (runtime parameters of the
   same compiled solver: nothing is rebuilt per point);
2. sweeps ``points`` weights from 0 to the energy-heavy anchor's (method ``weights``; or the
   ``weights`` given, under the same scales) or power caps ``eps`` (method ``epsilon``, below),
   each a closed-loop run of the manoeuvre on the simulator, through
   :func:`~energympc.studies.executors.run_tasks` (resumable, any executor);
3. keeps the runs that reach the target, filters the non-dominated ones (tracking RMS vs battery
   use), finds the knee, the hypervolume and the headline savings vs the tracking-only run.

Battery use is reported in total and *above hover* (total minus the hover trim's draw over the
same time): hovering costs ~17 A whatever the controller does, so the total hides the part a
controller can change (see :mod:`energympc.studies.measures`).

Epsilon-constraint (method ``epsilon``): minimise tracking subject to the battery *power* at
every node ``I(dF_k, 0) <= eps`` [A], i.e. ``eps`` is a cap on the pack current (the per-node
rate of the charge measure, ``eps / 3.6`` mAh/s), the same at every node of every horizon of the
run; it is not a budget per horizon or per manoeuvre. Since I(dF) is increasing, it is the
throttle cap ``u_upper[2] = I^-1(eps)``, a runtime bound of the same compiled solver. The sweep
goes from no cap (the tracking-only run, p000) down to the hover current + :data:`EPS_FLOOR_A` in
equal steps of current, starting at the tracking-only run's peak current. A cap on the energy of
the horizon (``NMPCConfig.energy_eps``) is *not* used: the plan meets it by dipping the thrust at
the end of the horizon, a dip the receding horizon never flies (measured on relocate_2m: 15 caps
raised the charge from 25.75 to 28.33 mAh). A power cap has no such loophole: the node the
vehicle flies next is capped like every other one. (The ``dFdiff`` term of the current, a_diff
dFdiff^2 for yaw torque, is not capped; it is < 1 % of the current on these manoeuvres.)
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..limits import check_run_size, check_task_count
from . import front
from .measures import MEASURES, run_use

NMPC_MEASURE = {"charge": "charge_mah", "soc": "soc_pct", "energy": "energy_wh"}
METHODS = ("weights", "epsilon")
CONTROLLERS = ("nmpc", "pid")


@dataclass
class StudySpec:
    """What a Pareto study runs (everything that changes its numbers; the store checks it):
    ``manoeuvre`` id, ``method`` ("weights": energy weight sweep; "epsilon": current cap [A]),
    ``points`` (>= 3), ``measure`` ("charge" [mAh], "soc" [%], "energy" [Wh]), optional explicit
    ``weights`` in [0, 1), the controller and solver, NMPC overrides, input files, seed.

    Example::

        spec = StudySpec(manoeuvre="relocate_2m", points=5).validate()
        df, summary = run_study(spec, out="fronts")     # or pareto_study("relocate_2m")
    """

    manoeuvre: str
    method: str = "weights"
    points: int = 15
    measure: str = "energy"
    weights: tuple | None = None  # explicit sweep in [0, 1); default: 0 .. energy-heavy anchor
    controller: str = "nmpc"
    solver: str = "embedded"
    mode: str = "rti"
    nmpc: dict = field(default_factory=dict)  # NMPCConfig overrides
    manoeuvres_file: str | None = None
    params_file: str | None = None
    seed: int = 0
    initial_soc_pct: float | None = None  # default: the parameter file's

    def validate(self, source: str = "pareto") -> StudySpec:
        if self.method not in METHODS:
            raise InputError(
                f"{source}: key 'method': expected one of {METHODS}, got {self.method!r}"
            )
        if self.measure not in MEASURES:
            raise InputError(
                f"{source}: key 'measure': expected one of {tuple(MEASURES)}, got {self.measure!r}"
            )
        if not isinstance(self.points, int) or isinstance(self.points, bool) or self.points < 3:
            raise InputError(
                f"{source}: key 'points': expected an integer >= 3, got {self.points!r}"
            )
        check_task_count(self.points, "points", f"{source}: key 'points'")
        if self.controller not in CONTROLLERS:
            raise InputError(f"{source}: key 'controller': expected one of {CONTROLLERS}")
        if self.weights is not None:
            w = np.asarray(self.weights, dtype=float) if _numeric(self.weights) else None
            if w is None or w.ndim != 1 or w.size < 3 or np.any(~np.isfinite(w)):
                raise InputError(
                    f"{source}: key 'weights': expected a list of >= 3 numbers in [0, 1)"
                )
            if np.any(w < 0) or np.any(w >= 1) or np.any(np.diff(w) <= 0) or w[0] != 0:
                raise InputError(
                    f"{source}: key 'weights': expected increasing numbers in [0, 1) starting at 0"
                )
            self.weights = tuple(float(x) for x in w)
            self.points = len(self.weights)
        soc = self.initial_soc_pct
        if soc is not None and not (_numeric(soc) and 0 < float(soc) <= 100):
            raise InputError(f"{source}: key 'initial_soc_pct': expected a SOC in (0, 100] %")
        if not isinstance(self.nmpc, dict):
            raise InputError(f"{source}: key 'nmpc': expected a mapping of NMPCConfig overrides")
        return self

    def definition(self) -> dict:
        return asdict(self)


def _numeric(x) -> bool:
    try:
        np.asarray(x, dtype=float)
        return True
    except (TypeError, ValueError):
        return False


# --------------------------------------------------------------------------------------------
# One closed-loop run (top-level so that process pools and dask can pickle it)
@lru_cache(maxsize=8)
def _params(path: str | None, soc_pct: float | None = None):
    """Parameters of ``path`` with the initial SOC ``soc_pct`` (None: the file's)."""
    from ..vehicle.parameters import load_params

    params = load_params(path)
    if soc_pct is None:
        return params
    return params.replace(**{"battery.initial_soc_pct": float(soc_pct)})


@lru_cache(maxsize=8)
def _manoeuvre(mid: str, path: str | None):
    from ..simulation.manoeuvres import get_manoeuvre

    return get_manoeuvre(mid, path)


_CONTROLLERS: dict[str, object] = {}


def _controller(task: dict, params):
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


def solver_name(spec: StudySpec) -> str:
    """Name of the study's solver (the string ``energympc bench`` reports for it)."""
    ctrl = _controller(_base_task(spec), _params(spec.params_file, spec.initial_soc_pct))
    return str(getattr(ctrl, "solver_name", getattr(ctrl, "name", spec.controller)))


EPS_FLOOR_A = 2.0  # the last power cap is the hover current + this [A] (keeps altitude control)


@lru_cache(maxsize=4)
def _throttle_current_table(params_file: str | None, soc_pct: float | None = None):
    """(I [A], dF) on a fine throttle grid from :func:`energympc.vehicle.model.current` (dFdiff = 0),
    rested pack at the initial SOC."""
    from .measures import current_at

    dF = np.linspace(0.0, 1.0, 20001)
    i_a = np.maximum.accumulate(current_at(_params(params_file, soc_pct), dF))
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
        hi[2] = min(
            hi[2],
            throttle_for_current(float(eps), task.get("params_file"), task.get("initial_soc_pct")),
        )
    return {
        "w_track": 1.0 - w,
        "w_energy": w,
        "energy_measure": NMPC_MEASURE[task["measure"]],
        "track_scale": float(task.get("track_scale", 1.0)),
        "energy_scale": float(task.get("energy_scale", 1.0)),
        "energy_eps": math.inf,  # no horizon cap (see the module docstring)
        "u_upper": tuple(hi),
    }


def _apply_tuning(ctrl, changes: dict):
    if hasattr(ctrl, "update_tuning"):
        ctrl.update_tuning(**changes)
    elif hasattr(ctrl, "set_config"):
        ctrl.set_config(ctrl.config.replace(**changes))
    else:
        raise InputError(f"controller {getattr(ctrl, 'name', ctrl)!r} has no runtime tuning")


def simulate_point(task: dict, reference=None):
    """(SimResult, manoeuvre, params, controller) of one study point; ``reference``: flown
    instead of the manoeuvre's (the open-loop optimum's path, :func:`optimal_path_point`)."""
    from ..simulation import simulate

    params = _params(task.get("params_file"), task.get("initial_soc_pct"))
    man = _manoeuvre(task["manoeuvre"], task.get("manoeuvres_file"))
    ctrl = _controller(task, params)
    wind = man.wind_model()
    if task["controller"] == "nmpc":
        # the NMPC's model gets the manoeuvre's mean wind (what a wind estimate would give; the
        # gusts stay unknown): without it a steady wind leaves an offset the OCP cannot see
        mean = (0.0, 0.0, 0.0) if wind is None else tuple(float(v) for v in wind.mean_velocity_mps)
        _apply_tuning(ctrl, {**energy_tuning(task), "wind_mps": mean})
    run = simulate
    if compiled_loop() and task["controller"] == "nmpc":
        from ..simulation.compiled import simulate_compiled, supports

        run = simulate_compiled if supports(ctrl) else simulate
    res = run(
        ctrl, reference or man.reference(), man.duration_s, params, x0=man.x0(params),
        wind=wind, seed=int(task.get("seed", 0)),
        position_tolerance_m=man.tolerance_m,
    )  # fmt: skip
    return res, man, params, ctrl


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
    if task["controller"] == "nmpc":
        from ..control.nmpc import closed_loop_cost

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


# --------------------------------------------------------------------------------------------
# The study
def _base_task(spec: StudySpec) -> dict:
    return {
        "manoeuvre": spec.manoeuvre, "measure": spec.measure, "controller": spec.controller,
        "solver": spec.solver, "mode": spec.mode, "nmpc": dict(spec.nmpc), "seed": spec.seed,
        "manoeuvres_file": spec.manoeuvres_file, "params_file": spec.params_file,
        "initial_soc_pct": spec.initial_soc_pct,
    }  # fmt: skip


def _positive(x, fallback):
    return float(x) if x is not None and math.isfinite(x) and x > 0 else float(fallback)


HEAVY_CANDIDATES = (0.5, 0.35, 0.25, 0.15)  # energy-heavy anchor tries, heaviest first
ABOVE_HOVER_MIN = 0.005  # above-hover savings are reported when the baseline's is > 0.5 % of use


def provisional_scales(track_row: dict, spec: StudySpec, params) -> dict:
    """Scales for the energy-heavy anchor, from the tracking-only run alone: its horizon
    tracking cost, and its horizon battery use *above hover* (the part that can change)."""
    from ..ocp import NMPCConfig
    from .measures import hover_use

    horizon_s = NMPCConfig.from_constraints(**spec.nmpc).horizon_s
    hov = hover_use(params, horizon_s)[MEASURES[spec.measure]]
    jt, je = track_row.get("ocp_track_mean"), track_row.get("ocp_energy_mean")
    if jt is None or je is None:
        return {"track_scale": 1.0, "energy_scale": 1.0}
    return {"track_scale": _positive(jt, 1.0), "energy_scale": _positive(je - hov, 1e-3 * je)}


def scales_from_anchors(track_row: dict, heavy_row: dict) -> dict:
    """Utopia/nadir of the horizon costs: tracking-only gives (J_t utopia, J_e nadir), the
    energy-heavy run (J_t nadir, J_e utopia); the scales are the nadir - utopia ranges."""
    jt_u, je_n = track_row.get("ocp_track_mean"), track_row.get("ocp_energy_mean")
    jt_n, je_u = heavy_row.get("ocp_track_mean"), heavy_row.get("ocp_energy_mean")
    if None in (jt_u, je_n, jt_n, je_u):  # a controller without horizon costs (PID)
        return {"track_scale": 1.0, "energy_scale": 1.0, "energy_utopia": None,
                "energy_nadir": None}  # fmt: skip
    return {
        "track_scale": _positive(jt_n - jt_u, max(abs(jt_u), 1e-9)),
        "energy_scale": _positive(je_n - je_u, max(abs(je_n) * 1e-3, 1e-12)),
        "track_utopia": jt_u, "track_nadir": jt_n, "energy_utopia": je_u, "energy_nadir": je_n,
    }  # fmt: skip


def equivalent_weight(w: float, old: dict, new: dict) -> float:
    """Weight giving, under scales ``new``, the same energy/tracking ratio as ``w`` under ``old``
    (the OCP is then the same up to a constant factor)."""
    rho = (w / old["energy_scale"]) / ((1.0 - w) / old["track_scale"])
    r = rho * new["energy_scale"] / new["track_scale"]
    return float(r / (1.0 + r))


def _usable(row: dict) -> bool:
    return bool(row.get("reached")) and not row.get("failures") and not row.get("ground_contact")


def run_study(
    spec: StudySpec,
    *,
    executor: str = "local",
    workers: int | None = None,
    out: str | Path | None = None,
    study_id: str | None = None,
    progress: bool = True,
    on_result=None,
) -> tuple[pd.DataFrame, dict]:
    """Anchors, then the sweep; (one row per sweep run, summary). Resumable under ``out``.

    1. ``p000``: tracking-only (w = 0), the baseline of the headline savings;
    2. energy-heavy candidates (:data:`HEAVY_CANDIDATES` under provisional scales), run in
       parallel: the heaviest that still reaches the target without a solver failure is the
       energy-heavy anchor (heavier weights let the vehicle sag or drop);
    3. scales = nadir - utopia of the anchors' horizon costs; the sweep spans the tracking-only
       point to the energy-heavy anchor: ``points`` weights evenly spaced in the normalised
       weight. Method ``epsilon`` needs no energy-heavy anchor (step 2 is skipped): power caps
       from the tracking-only run's peak current down to hover + EPS_FLOOR_A
       (:func:`epsilon_value`).
    """
    from .executors import executor_session, parse_executor
    from .store import ResultStore

    spec.validate()
    parse_executor(executor)
    man = _manoeuvre(spec.manoeuvre, spec.manoeuvres_file)  # unknown id -> InputError, early
    check_run_size(man.duration_s, 200.0, 50.0, f"pareto: manoeuvre '{spec.manoeuvre}'")
    params = _params(spec.params_file, spec.initial_soc_pct)
    t0 = time.perf_counter()
    store = None
    if out is not None:
        sid = study_id or f"{spec.manoeuvre}-{spec.method}-{spec.measure}-{spec.points}"
        store = ResultStore(out, sid, spec.definition())
    base = _base_task(spec)
    # Build (compile) the controller once here: forked pool workers inherit it, dask workers
    # load the compiled library from the codegen cache instead of rebuilding it.
    _controller(base, params)
    common = dict(executor=executor, workers=workers, store=store, progress=progress,
                  on_result=on_result)  # fmt: skip
    with executor_session(executor, workers):
        track, heavy, scales, rows, n_anchor_runs = _sweep(spec, base, params, common)
    df = pd.DataFrame(rows)
    summary = summarise_front(df, spec)
    summary["scales"] = scales
    summary["anchors"] = {"tracking_only": _brief(track), "energy_heavy": _brief(heavy)}
    summary["n_runs_total"] = len(df) + n_anchor_runs
    summary["wall_s"] = time.perf_counter() - t0
    summary["study_id"] = store.study_id if store else None
    return df, summary


def _sweep(spec: StudySpec, base: dict, params, common: dict):
    """Anchors then sweep (see :func:`run_study`)."""
    from .executors import run_tasks

    (track,) = _ok(run_tasks(run_point, [{**base, "task_id": "p000", "kind": "sweep",
                                          "weight": 0.0}], desc="anchor", **common))  # fmt: skip
    prov = provisional_scales(track, spec, params)
    n_anchor_runs = 0
    if spec.method == "epsilon" and spec.controller != "nmpc":
        raise InputError("pareto: method 'epsilon' needs the nmpc controller (a throttle cap)")
    if spec.controller == "nmpc" and spec.method == "weights":
        cands = [{**base, "task_id": f"anchor-{i}", "kind": "anchor", "weight": w, **prov}
                 for i, w in enumerate(HEAVY_CANDIDATES)]  # fmt: skip
        # heaviest first, one batch per round of workers: stop at the first usable batch
        from .executors import default_workers

        batch = max(1, min(common["workers"] or default_workers(), len(cands)))
        heavy = None
        for k in range(0, len(cands), batch):
            got = _ok(run_tasks(run_point, cands[k : k + batch], desc="anchors", **common))
            n_anchor_runs += len(got)
            usable = [r for r in got if _usable(r)]
            if usable:
                heavy = usable[0]
                break
        heavy = heavy or got[-1]
    else:  # epsilon (needs no weights) or a controller without energy weights (PID)
        heavy = track
    scales = scales_from_anchors(track, heavy)
    scales["heavy_anchor_weight_provisional"] = heavy["weight"]
    scales["heavy_anchor_reached"] = _usable(heavy)
    w_end = equivalent_weight(heavy["weight"], prov, scales) if heavy is not track else 0.95
    scales["heavy_anchor_weight"] = w_end
    sweep = np.asarray(spec.weights) if spec.weights else np.linspace(0.0, w_end, spec.points)
    tasks = []
    for i, w in enumerate(sweep):
        if i == 0:
            continue  # p000 is the tracking-only anchor already run
        t = {
            **base,
            "task_id": f"p{i:03d}",
            "kind": "sweep",
            "track_scale": scales["track_scale"],
            "energy_scale": scales["energy_scale"],
        }
        if spec.method == "weights":
            t["weight"] = float(w)
        else:
            t["weight"] = 0.0
            t["eps"] = epsilon_value(i, len(sweep), track, params)
        tasks.append(t)
    rows = [track] + _ok(run_tasks(run_point, tasks, desc=spec.manoeuvre, **common))
    return track, heavy, scales, rows, n_anchor_runs


def epsilon_value(i: int, n: int, track_row: dict, params) -> float | None:
    """Power cap [A] of point ``i`` of ``n``: none for i = 0 (tracking only), then equal steps
    from the tracking-only run's peak current down to the hover current + EPS_FLOOR_A."""
    from .measures import hover_use

    if i == 0:
        return None
    lo = hover_use(params, 1.0)["hover_current_a"] + EPS_FLOOR_A
    hi = max(float(track_row["peak_current_a"]), lo)
    return float(hi - (hi - lo) * i / (n - 1))


def _ok(rows: list[dict]) -> list[dict]:
    bad = [r for r in rows if "error" in r]
    if bad:
        raise RuntimeError(f"study run {bad[0]['task_id']} failed: {bad[0]['error']}")
    return rows


def _brief(row: dict) -> dict:
    keys = ("weight", "charge_mah", "charge_mah_above_hover", "tracking_rms_m", "reached",
            "failures", "ocp_track_mean", "ocp_energy_mean")  # fmt: skip
    return {k: row.get(k) for k in keys}


def summarise_front(df: pd.DataFrame, spec: StudySpec) -> dict:
    """Front, knee, hypervolume, monotonicity and headline savings of a sweep (adds columns
    ``pareto`` to ``df``)."""
    key = MEASURES[spec.measure]
    f1 = df["tracking_rms_m"].to_numpy(float)
    f2 = df[key].to_numpy(float)
    f2h = df[f"{key}_above_hover"].to_numpy(float)
    valid = df["reached"].to_numpy(bool)
    mask = front.non_dominated(f1, f2, valid)
    df["pareto"] = mask
    if spec.method == "weights":
        base = int(np.argmin(df["weight"].to_numpy()))  # w = 0: the tracking-only controller
    else:
        base = int(np.nonzero(df["eps"].isna().to_numpy())[0][0])  # no energy cap
    k = front.knee(f1, f2, mask)
    s5, i5 = front.saving_at(f1, f2, valid, base, 0.05)
    s10, i10 = front.saving_at(f1, f2, valid, base, 0.10)
    h5, _ = front.saving_at(f1, f2h, valid, base, 0.05)
    h10, _ = front.saving_at(f1, f2h, valid, base, 0.10)
    if not f2h[base] > ABOVE_HOVER_MIN * f2[base]:
        # the baseline hardly uses anything above hover (hover, yaw on the spot): a percentage
        # of a near-zero number says nothing
        h5 = h10 = None
    order = df["weight"].to_numpy() if spec.method == "weights" else np.arange(len(df))
    mono = front.monotone_violations(order, f1, f2)
    return {
        "manoeuvre": spec.manoeuvre,
        "method": spec.method,
        "measure": key,
        "n_points": int(len(df)),
        "n_reached": int(valid.sum()),
        "n_pareto": int(mask.sum()),
        "baseline_index": base,
        "knee_index": k,
        "knee": None if k is None else _point(df.iloc[k], key),
        "tracking_only": _point(df.iloc[base], key),
        "saving_pct_at_5pct_tracking": s5,
        "saving_pct_at_10pct_tracking": s10,
        "saving_pct_above_hover_at_5pct_tracking": h5,
        "saving_pct_above_hover_at_10pct_tracking": h10,
        "saving_point_5pct": None if i5 is None else _point(df.iloc[i5], key),
        "saving_point_10pct": None if i10 is None else _point(df.iloc[i10], key),
        "hypervolume": front.normalised_hypervolume(f1, f2h, mask, base),
        "monotonicity": mono,
        "hover_charge_mah": float(df["hover_charge_mah"].iloc[0]),
    }


def _point(r, key) -> dict:
    return {
        "weight": float(r["weight"]),
        "eps": None if r.get("eps") is None or pd.isna(r.get("eps")) else float(r["eps"]),
        key: float(r[key]),
        f"{key}_above_hover": float(r[f"{key}_above_hover"]),
        "tracking_rms_m": float(r["tracking_rms_m"]),
    }


def json_points(df: pd.DataFrame) -> list[dict]:
    cols = ["weight", "eps", "charge_mah", "soc_used_pct", "energy_wh", "charge_mah_above_hover",
            "energy_wh_above_hover", "peak_current_a", "min_cell_voltage_v", "tracking_rms_m",
            "attitude_rms_deg",
            "settling_time_s", "max_tilt_deg", "solve_ms_median", "solve_ms_p99", "failures",
            "reached", "pareto"]  # fmt: skip
    out = []
    for _, r in df.iterrows():
        d = {}
        for c in cols:
            v = r.get(c)
            if c in ("reached", "pareto"):
                d[c] = bool(v)
            elif c == "failures":
                d[c] = int(v)
            else:
                d[c] = None if v is None or pd.isna(v) else float(v)
        out.append(d)
    return out


def bound_comparison(spec, df, params) -> dict:
    """The convex lower bound of the manoeuvre and the tracking-only / knee runs' ratios to it."""
    from .bound import problem_for_manoeuvre, solve_bound
    from .cache import cached

    man = _manoeuvre(spec.manoeuvre, spec.manoeuvres_file)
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


# ---- the public API of the study ---------------------------------------------------------------
@dataclass
class ParetoResult:
    """A computed tracking/battery front.

    ``runs``: one row per sweep point (``weight``, ``eps``, ``tracking_rms_m`` [m],
    ``charge_mah`` [mAh], ``soc_used_pct`` [%], ``energy_wh`` [Wh], the same ``*_above_hover``,
    ``peak_current_a`` [A], ``reached``, ``pareto`` (on the front), solve times [ms]);
    ``summary``: the front's knee, savings at +5 % / +10 % tracking error, hypervolume,
    monotonicity (:func:`summarise_front`), anchors and scales.

    Example::

        res = pareto_study("relocate_2m", points=3)
        res.knee["weight"], res.knee["charge_mah"]   # the knee of the front
        res.front[["tracking_rms_m", "charge_mah"]]   # the non-dominated runs
    """

    runs: pd.DataFrame
    summary: dict

    @property
    def front(self) -> pd.DataFrame:
        """The non-dominated runs, best tracking first."""
        return self.runs[self.runs["pareto"]].sort_values("tracking_rms_m")

    @property
    def knee(self) -> dict | None:
        """The knee point (``weight``, ``tracking_rms_m`` [m], the measure and its value above
        hover), or None when the front has fewer than 3 points."""
        return self.summary.get("knee")

    @property
    def measure(self) -> str:
        """Column of the battery measure (``charge_mah``, ``soc_used_pct`` or ``energy_wh``)."""
        return self.summary["measure"]


def pareto_study(manoeuvre: str, *, points: int = 5, method: str = "weights",
                 measure: str = "energy", out: str | Path | None = None,
                 executor: str = "local", workers: int | None = None, progress: bool = False,
                 **spec_fields) -> ParetoResult:  # fmt: skip
    """Sweep the energy weight (``method="weights"``) or a current cap (``"epsilon"``) of the
    energy-aware NMPC on one manoeuvre and return the front (:func:`run_study`; ``out`` makes it
    resumable). ``spec_fields``: any other :class:`StudySpec` field (``params_file``, ``mode``,
    ``nmpc`` overrides, ...). ``measure``: ``charge`` [mAh], ``soc`` [%] or ``energy`` [Wh].

    Example::

        res = pareto_study("hover", points=3, workers=2)
        print(res.knee)
    """
    spec = StudySpec(manoeuvre=manoeuvre, method=method, points=points, measure=measure,
                     **spec_fields).validate("pareto_study")  # fmt: skip
    df, summary = run_study(spec, executor=executor, workers=workers, out=out,
                            progress=progress)  # fmt: skip
    return ParetoResult(df, summary)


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

    man = _manoeuvre(spec.manoeuvre, spec.manoeuvres_file)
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


def optimal_path_point(spec: StudySpec, opt: dict, man) -> dict:
    """One closed-loop run: the study's NMPC with tracking-only weights, its reference the
    open-loop optimum's trajectory (:class:`energympc.control.reference.Trajectory`), same plant, wind
    and initial state as the sweep. Energy and the reached flag are the run's; the tracking
    error is against the manoeuvre's own reference (what the sweep's points are measured by)."""
    from ..control.reference import Trajectory

    task = {**_base_task(spec), "task_id": "optimal_path", "kind": "optimal_path",
            "weight": 0.0}  # fmt: skip
    # The optimum stops on the edge of the target's tolerance (it may: that is its cheapest).
    # Tracked as is, the closed loop ends just outside it; so the path is moved onto the target,
    # the end offset blended in over the flight with a smoothstep s = 3 tau^2 - 2 tau^3 (at rest
    # at both ends; a few cm: its cost is far below a mWh).
    t_s, X = np.asarray(opt["t_s"], float), np.array(opt["X"], float)
    T = float(t_s[-1])
    offset = man.reference().states([T])[0, 6:9] - X[-1, 6:9]
    tau = t_s / T
    X[:, 6:9] += np.outer(3 * tau**2 - 2 * tau**3, offset)
    X[:, 0:3] += np.outer((6 * tau - 6 * tau**2) / T, offset)
    ref = Trajectory(t_s, X, source="open-loop optimum")
    res, man, params, _ = simulate_point(task, reference=ref)
    m = res.metrics
    t = res.df["t_s"].to_numpy()
    pos = res.df[["pn_m", "pe_m", "pd_m"]].to_numpy()
    err = np.linalg.norm(pos - man.reference().states(t)[:, 6:9], axis=1)
    use = run_use(m, params, man.duration_s)
    return {
        "reference": "open-loop optimum, moved onto the target",
        "end_offset_m": float(np.linalg.norm(offset)),
        "weight": 0.0,
        "energy_wh": use["energy_wh"],
        "final_position_error_m": float(err[-1]),
        "tracking_rms_m": float(np.sqrt(np.mean(err**2))),
        "reached": bool(m["finite"] and err[-1] <= man.tolerance_m),
        "min_cell_voltage_v": m["min_cell_voltage_v"],
        "peak_current_a": m["peak_current_a"],
    }


OPTIMUM_CODE = ["studies/optimum.py", "vehicle/model.py", "vehicle/parameters.py", "battery/*.py"]
BOUND_CODE = ["studies/bound.py", "vehicle/model.py", "vehicle/parameters.py", "battery/*.py"]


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
