"""Monte Carlo robustness study (report 4.1): wind, gusts and model mismatch, supervised NMPC.

Each run draws, from its own seed, a mean wind of U(0, ``wind_max_mps``) from a uniform direction
with gusts of std U(0, ``gust_max_mps``), and a plant whose mass is scaled by U(0.8, 1.2), inertia
by U(0.7, 1.3), and every thrust, differential-thrust and gimbal coefficient by U(0.9, 1.1)
independently (:meth:`energympc.vehicle.mismatch.Mismatch.random`); the controller keeps the nominal
model. The *same* draws fly each setting (tracking-only, energy-aware), so their difference is
the controller's. A run succeeds when the vehicle is airborne (never touched the ground), no state
is NaN, and it ends within ``success_m`` of the reference.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

SETTINGS = ("tracking", "energy")


@dataclass(frozen=True)
class StudyRequest:
    """A robustness study as ``energympc robustness`` states it: ``runs`` per setting, energy
    weight w in [0, 1) of the energy-aware setting, wind and gust maxima [m/s], success distance
    [m], the supervisor's integrator gain [1/s] and deadline clock ("model": reproducible;
    ``compute_ms`` [ms]: a fixed modelled step time), the initial SOC [%] (None: the
    parameters', a value, or a (lo, hi) range drawn per run), first seed, executor. ``draw``:
    fly only the draw of that seed (a failure of the full study, alone: the same result).
    ``battery_estimate``: the estimator in the loop, or "truth"
    (:mod:`energympc.simulation.battery_estimate`)."""

    runs: int = 200
    manoeuvre: str = "relocate_2m"
    settings: str | tuple = SETTINGS  # or a comma list: "tracking,energy"
    w_energy: float = 0.5
    supervisor: bool = True
    wind_max_mps: float = 5.0
    gust_max_mps: float = 1.0
    success_m: float = 0.3
    integral_gain_per_s: float = 1.0
    clock: str = "model"
    compute_ms: float | None = None
    initial_soc: float | tuple | None = None
    seed0: int = 0
    executor: str = "local"
    workers: int | None = None
    study_id: str | None = None
    progress: bool = True
    draw: int | None = None
    battery_estimate: str = "ekf"  # what the controller reads for the battery state


@dataclass
class StudyResult:
    """The study's ``summary.json``, its folder, the rows that ran and that raised, and the
    host's timings (``timing.json``: apart from the summary, which does not depend on the host
    under the "model" clock)."""

    summary: dict
    folder: object
    rows: list
    errors: list
    host_timing: dict = dataclasses.field(default_factory=dict)


def default_tasks(runs: int, *, manoeuvre="relocate_2m", settings=SETTINGS, w_energy=0.5,
                  supervisor=True, seed0=0, **extra) -> list[dict]:  # fmt: skip
    """One task per (setting, seed); ids are stable so that a study resumes."""
    from ..limits import check_task_count

    check_task_count(runs * len(settings), "runs", "robustness")
    tasks = []
    for setting in settings:
        for i in range(runs):
            tasks.append({
                "task_id": f"{setting}-{seed0 + i:05d}", "setting": setting, "seed": seed0 + i,
                "manoeuvre": manoeuvre, "w_energy": w_energy if setting == "energy" else 0.0,
                "supervisor": supervisor, **extra,
            })  # fmt: skip
    return tasks


def draw_case(seed: int, wind_max_mps=5.0, gust_max_mps=1.0, initial_soc=None) -> dict:
    """The disturbances of run ``seed`` (wind, gusts, mismatch factors, initial SOC): same for
    every setting. ``initial_soc``: None (the parameters'), a SOC [%] or a (lo, hi) range drawn
    uniformly from its own stream (so the other draws do not change with it)."""
    from ..vehicle.mismatch import Mismatch

    rng = np.random.default_rng([seed, 20240])
    wind = {
        "speed_mps": float(rng.uniform(0.0, wind_max_mps)),
        "from_deg": float(rng.uniform(0.0, 360.0)),
        "gust_std_mps": float(rng.uniform(0.0, gust_max_mps)),
    }
    out = {"wind": wind, "mismatch": Mismatch.random(rng).factors, "initial_soc_pct": None}
    if initial_soc is not None:
        lo, hi = (initial_soc, initial_soc) if np.isscalar(initial_soc) else initial_soc
        soc_rng = np.random.default_rng([seed, 20241])
        out["initial_soc_pct"] = float(soc_rng.uniform(float(lo), float(hi)))
    return out


_CACHE: dict = {}

# Task keys that only shape the run (the draw, the plant, the success test), not the controller.
# Every other key of a task, present or added later, is part of the controller's cache key.
RUN_ONLY_KEYS = frozenset(
    {"task_id", "seed", "wind_max_mps", "gust_max_mps", "success_m", "duration_s"}
)


def _file_digest(path) -> str | None:
    """Content hash of a task's input file: an edited file is another controller."""
    import hashlib
    from pathlib import Path

    if path is None:
        return None
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None  # the loader reports it with the file's name


def controller_key(task: dict) -> str:
    """Cache key of a task's controller: every task entry that can shape it (manoeuvre and its
    library, parameter and constraints files with their contents, solver, mode, energy weight,
    supervisor, clock, integral gain, ...), i.e. all but :data:`RUN_ONLY_KEYS`."""
    import json

    shaping = {k: v for k, v in task.items() if k not in RUN_ONLY_KEYS}
    for k in ("params_file", "constraints_file", "manoeuvres_file"):
        shaping[k + "_sha256"] = _file_digest(task.get(k))
    return json.dumps(shaping, sort_keys=True, default=repr)


def _controller(task: dict, params, constraints):
    """One compiled NMPC per worker process and controller key (:func:`controller_key`); the
    simulator resets it at the start of every run."""
    key = controller_key(task)
    if key not in _CACHE:
        from ..simulation.battery_estimate import DEFAULT_KIND, VoltageMargin, battery_observer
        from ..simulation.flight import fixed_compute
        from ..simulation.manoeuvres import get_manoeuvre
        from ..supervisor import SupervisorConfig
        from ..supervisor.build import build_supervised_nmpc

        man = get_manoeuvre(task["manoeuvre"], task.get("manoeuvres_file"))
        cfg = SupervisorConfig(
            clock=task.get("clock", "model"),
            integral_gain_per_s=float(task.get("integral_gain_per_s", 1.0)),
            **fixed_compute(task.get("compute_ms")),
        )
        # the estimator in the loop (reset by every run; its sensor seed is the run's)
        observer = battery_observer(task.get("battery_estimate", DEFAULT_KIND), params)
        # scales of the nominal manoeuvre's first OCP: the same for every draw of the study
        ctrl = build_supervised_nmpc(
            params, constraints, man.reference(), man.x0(params),
            w_energy=float(task.get("w_energy", 0.0)), measure="energy",
            solver=task.get("solver", "embedded"), mode=task.get("mode", "rti"),
            supervised=task.get("supervisor", True), config=cfg,
            wrap=lambda nmpc: nmpc if observer is None else VoltageMargin(nmpc, observer),
        )  # fmt: skip
        _CACHE[key] = (ctrl, observer)
    return _CACHE[key]


def run_case(task: dict) -> dict:
    """One Monte Carlo run -> a row (units in the names; ``solve_ms_*`` on the deadline clock:
    modelled under "model"; ``wall_s`` the host's)."""
    from ..limits import check_run_size
    from ..simulation import Wind, simulate
    from ..simulation.flight import compute_times_ms
    from ..simulation.manoeuvres import get_manoeuvre
    from ..vehicle.mismatch import Mismatch
    from ..vehicle.parameters import load_constraints, load_params

    params = load_params(task.get("params_file"))
    constraints = load_constraints(task.get("constraints_file"))
    man = get_manoeuvre(task["manoeuvre"], task.get("manoeuvres_file"))
    case = draw_case(int(task["seed"]), task.get("wind_max_mps", 5.0),
                     task.get("gust_max_mps", 1.0), task.get("initial_soc"))  # fmt: skip
    if case["initial_soc_pct"] is not None:
        params = params.replace(**{"battery.initial_soc_pct": case["initial_soc_pct"]})
    plant = Mismatch(case["mismatch"]).apply(params)
    duration_s = float(task.get("duration_s", man.duration_s))
    check_run_size(duration_s, 200.0, 50.0, f"robustness: task {task.get('task_id', '')}")
    ctrl, observer = _controller(task, params, constraints)
    if observer is not None:
        observer.seed = int(task["seed"])
    wall = time.perf_counter()
    res = simulate(
        ctrl, man.reference(), duration_s, params,
        x0=man.x0(params), plant_params=plant, wind=Wind(**case["wind"]),
        seed=int(task["seed"]), u_bounds=(constraints.u_lower, constraints.u_upper),
        battery=observer,
    )  # fmt: skip
    wall = time.perf_counter() - wall
    m = res.metrics
    modes = res.controls["mode"] if "mode" in res.controls else None
    fb = int((modes == "fallback").sum()) if modes is not None else 0
    events = ctrl.events(m["duration_s"]) if hasattr(ctrl, "events") else []
    z_end = float(res.df["pd_m"].iloc[-1])
    success_m = float(task.get("success_m", 0.3))
    airborne = bool(not m["ground_contact"] and z_end < -0.05)
    success = bool(m["finite"] and airborne and m["final_position_error_m"] <= success_m)
    solve = compute_times_ms(res, task.get("clock", "model"))
    solve = solve[np.isfinite(solve)]
    solve = solve if solve.size else np.array([np.nan])
    return {
        "setting": task["setting"],
        "seed": int(task["seed"]),
        "wind_mps": case["wind"]["speed_mps"],
        "wind_from_deg": case["wind"]["from_deg"],
        "gust_std_mps": case["wind"]["gust_std_mps"],
        "initial_soc_pct": float(params.battery["initial_soc_pct"]),
        "min_cell_voltage_v": m["min_cell_voltage_v"],
        "v_min_cell_v": float(params.battery["v_min_cell_v"]),
        "mass_factor": case["mismatch"]["mass_kg"],
        "inertia_factor": case["mismatch"]["inertia_kgm2.xx"],
        "success": success,
        "airborne": airborne,
        "finite": bool(m["finite"]),
        "final_position_error_m": m["final_position_error_m"],
        "tracking_rms_m": m["tracking_rms_m"],
        "max_tilt_deg": m["max_tilt_deg"],
        "charge_used_mah": m["charge_used_mah"],
        "energy_used_wh": m["energy_used_wh"],
        "peak_current_a": m["peak_current_a"],
        "solve_ms_median": float(np.median(solve)),
        "solve_ms_p99": float(np.percentile(solve, 99)),
        "fallback_steps": fb,
        "control_steps": len(res.controls),
        "fallback_events": len([e for e in events if e["mode"] == "fallback"]),
        "fallback_reasons": sorted({e["reason"] for e in events if e["mode"] == "fallback"}),
        "deadline_misses": int(getattr(ctrl, "deadline_misses", 0)),
        "battery_estimate": m.get("battery_estimate", "truth"),
        "soc_estimate_error_max_pct": m.get("soc_estimate_error_max_pct", 0.0),
        "wall_s": wall,
    }


def _q(a, p):
    a = np.asarray([v for v in a if v is not None and math.isfinite(v)], float)
    return float(np.percentile(a, p)) if a.size else None


def _below_cutoff(row: dict) -> bool:
    v = row.get("min_cell_voltage_v")
    return v is not None and math.isfinite(v) and v < row.get("v_min_cell_v", 3.3)


def summarise(rows: list[dict]) -> dict:
    """Per-setting success rate, fallback rate, tracking and battery distributions."""
    out = {}
    for setting in sorted({r["setting"] for r in rows if "error" not in r}):
        rs = [r for r in rows if r.get("setting") == setting and "error" not in r]
        n = len(rs)
        out[setting] = {
            "runs": n,
            "success_rate": sum(r["success"] for r in rs) / n,
            "fallback_rate": sum(r["fallback_events"] > 0 for r in rs) / n,
            "fallback_time_fraction": sum(r["fallback_steps"] for r in rs)
            / max(1, sum(r["control_steps"] for r in rs)),
            "failures": [r["seed"] for r in rs if not r["success"]],
            "final_error_m_p50": _q([r["final_position_error_m"] for r in rs], 50),
            "final_error_m_p95": _q([r["final_position_error_m"] for r in rs], 95),
            "final_error_m_max": _q([r["final_position_error_m"] for r in rs], 100),
            "tracking_rms_m_p50": _q([r["tracking_rms_m"] for r in rs], 50),
            "tracking_rms_m_p95": _q([r["tracking_rms_m"] for r in rs], 95),
            # runs whose loaded cell voltage went below the pack's low-voltage cut-off
            "cutoff_crossings": [r["seed"] for r in rs if _below_cutoff(r)],
            "min_cell_voltage_v_min": _q([r.get("min_cell_voltage_v") for r in rs], 0),
            "initial_soc_pct_range": [
                _q([r.get("initial_soc_pct") for r in rs], 0),
                _q([r.get("initial_soc_pct") for r in rs], 100),
            ],  # fmt: skip
            "energy_wh_p50": _q([r.get("energy_used_wh") for r in rs], 50),
            "charge_mah_p50": _q([r["charge_used_mah"] for r in rs], 50),
            "charge_mah_p95": _q([r["charge_used_mah"] for r in rs], 95),
            "solve_ms_p50": _q([r["solve_ms_median"] for r in rs], 50),
            "solve_ms_p99_max": _q([r["solve_ms_p99"] for r in rs], 100),
            "deadline_misses": int(sum(r["deadline_misses"] for r in rs)),
        }
    return out


def check_request(req: StudyRequest) -> StudyRequest:
    """``req`` with its settings as a tuple and its study id (given, or derived from what
    defines the study), once its options are known to be valid."""
    from ..simulation.battery_estimate import check_kind
    from ..simulation.manoeuvres import get_manoeuvre
    from ..supervisor.config import CLOCK_CHOICES
    from .executors import parse_executor
    from .store import check_study_id

    text = req.settings if isinstance(req.settings, str) else ",".join(req.settings)
    settings = tuple(v.strip() for v in text.split(",") if v.strip())
    if not settings or any(v not in SETTINGS for v in settings):
        raise InputError(f"--settings: expected a comma list of {', '.join(SETTINGS)}, got "
                         f"{text!r}")  # fmt: skip
    if not req.w_energy < 1:
        raise InputError(f"--w-energy: expected a weight in [0, 1), got {req.w_energy:g}")
    soc = req.initial_soc
    if isinstance(soc, tuple) and soc[0] > soc[1]:
        raise InputError(f"--initial-soc-range: expected LO <= HI, got {soc[0]:g} {soc[1]:g}")
    if req.clock not in CLOCK_CHOICES:
        raise InputError(f"--clock: expected one of {', '.join(CLOCK_CHOICES)}, got {req.clock!r}")
    if req.draw is not None and (not isinstance(req.draw, int) or req.draw < 0):
        raise InputError(f"--draw: expected a draw's seed (an integer >= 0), got {req.draw!r}")
    parse_executor(req.executor)
    check_kind(req.battery_estimate)
    get_manoeuvre(req.manoeuvre)
    soc_values = soc if isinstance(soc, tuple) else (soc,)
    # a draw alone is a study of its own: it flies again rather than reading the full study's
    study_id = check_study_id(
        req.study_id
        or f"robust-{req.manoeuvre}-{'sup' if req.supervisor else 'nosup'}-w{req.w_energy:g}"
        f"-i{req.integral_gain_per_s:g}-wind{req.wind_max_mps:g}-{req.clock}"
        f"-battery-{req.battery_estimate}"
        + (f"-c{req.compute_ms:g}" if req.compute_ms is not None else "")
        + (f"-soc{'-'.join(f'{v:g}' for v in soc_values)}" if soc is not None else "")
        + (f"-draw{req.draw}" if req.draw is not None else f"-s{req.seed0}")
    )
    return dataclasses.replace(req, settings=settings, study_id=study_id)


def run_study(req: StudyRequest, out_dir) -> StudyResult:
    """Run (or resume) the study under ``out_dir/<study-id>/`` and write its
    ``robustness_runs.csv`` (the rows that ran) and ``summary.json`` there."""
    from ..io.atomic import staged_folder, write_csv, write_json
    from .executors import run_tasks
    from .store import ResultStore

    req = check_request(req)
    soc = req.initial_soc
    extra = {"clock": req.clock, "integral_gain_per_s": req.integral_gain_per_s,
             "wind_max_mps": req.wind_max_mps, "gust_max_mps": req.gust_max_mps,
             "success_m": req.success_m, "battery_estimate": req.battery_estimate}  # fmt: skip
    if soc is not None:  # absent by default: the ids of earlier studies stay valid
        extra["initial_soc"] = list(soc) if isinstance(soc, tuple) else soc
    if req.compute_ms is not None:  # likewise
        extra["compute_ms"] = req.compute_ms
    # the draw alone: the task of its seed, as the full study builds it (same id, same entries)
    runs, seed0 = (1, req.draw) if req.draw is not None else (req.runs, req.seed0)
    tasks = default_tasks(runs, manoeuvre=req.manoeuvre, settings=req.settings,
                          w_energy=req.w_energy, supervisor=req.supervisor, seed0=seed0,
                          **extra)  # fmt: skip
    definition = {
        "manoeuvre": req.manoeuvre,
        "w_energy": req.w_energy,
        "supervisor": "sup" if req.supervisor else "nosup",
        **extra,
        "seed0": seed0,
        **({"draw": req.draw} if req.draw is not None else {}),
    }
    store = ResultStore(out_dir, req.study_id, definition)
    wall = time.perf_counter()
    rows = run_tasks(run_case, tasks, executor=req.executor, workers=req.workers, store=store,
                     progress=req.progress, desc="robustness")  # fmt: skip
    wall = time.perf_counter() - wall
    errors = [r for r in rows if "error" in r]
    good = [r for r in rows if "error" not in r]
    summary = study_summary(req, good, errors)
    timing = {"wall_s": wall, "executor": req.executor}
    with staged_folder(store.folder) as tmp:  # all files or none; the store beside them stays
        if good:
            import pandas as pd

            write_csv(tmp / "robustness_runs.csv", pd.DataFrame(good))
        write_json(tmp / "summary.json", summary)
        write_json(tmp / "timing.json", timing)
    return StudyResult(summary, store.folder, good, errors, timing)


def study_summary(req: StudyRequest, good: list, errors: list) -> dict:
    """``summary.json``: the headline setting's (energy-aware when flown) rates and charge
    quantiles, the cell-voltage minimum, per-setting summaries (:func:`summarise`: the
    failures name their draws' seeds), errors, the deadline clock. Nothing of the host's: under
    the "model" clock the same study gives the same bytes (the wall time is ``timing.json``)."""
    per = summarise(good)
    head = per.get("energy") or per[req.settings[0]] if per else {}
    return {
        "study_id": req.study_id,
        "manoeuvre": req.manoeuvre,
        "supervisor": req.supervisor,
        "runs": head.get("runs", 0),
        "headline_setting": "energy" if "energy" in per else req.settings[0],
        "success_rate": head.get("success_rate"),
        "fallback_rate": head.get("fallback_rate"),
        "charge_mah_p50": head.get("charge_mah_p50"),
        "charge_mah_p95": head.get("charge_mah_p95"),
        "initial_soc": req.initial_soc,
        "min_cell_voltage_v": min((r["min_cell_voltage_v"] for r in good), default=None),
        "cutoff_crossings": sum(len(v["cutoff_crossings"]) for v in per.values()),
        "settings": per,
        "errors": [{"task_id": r["task_id"], "error": r["error"]} for r in errors],
        "executor": req.executor,
        "clock": req.clock,
        "battery_estimate": req.battery_estimate,
        "soc_estimate_error_max_pct": max(
            (r.get("soc_estimate_error_max_pct", 0.0) for r in good), default=None
        ),  # fmt: skip
        "draw": req.draw,
    }
