"""A supervised flight of ``energympc run``: the energy-aware NMPC (report 3) under the supervisor
with the PID fallback (report 5.2), on a manoeuvre or a CSV reference, in the simulated plant of
:mod:`.plant_options`, with the faults of :mod:`.faults` injected; and its summary (the run's
metrics plus the supervisor's record).

:func:`prepare_flight` loads and checks every input before anything runs; :func:`fly` builds the
controller (:func:`~energympc.supervisor.build.build_supervised_nmpc`), flies and summarises.
What is written lives in :mod:`energympc.report.flight`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from .plant_options import PlantOptions, plant_setup, wind_record


@dataclass(frozen=True)
class FlightRequest:
    """What to fly (``manoeuvre`` id or ``reference_csv``), on which files, and how: the energy
    weight w and measure, the NMPC's limits (``eps`` in the measure, reserve [%], ``i_max_a``
    [A]), the supervisor's settings and the injected faults (``inject_*``: every K-th step,
    latency [ms], below-ground reference from ``inject_below_ground_s`` [s])."""

    manoeuvre: str | None = None
    manoeuvres_file: str | None = None
    reference_csv: str | None = None
    duration_s: float | None = None
    params_file: str | None = None
    constraints_file: str | None = None
    initial_soc_pct: float | None = None
    plant: PlantOptions = field(default_factory=PlantOptions)
    # the energy-aware NMPC
    w_energy: float | None = None  # None: 0.3, or 0 under an energy budget (energy_weight)
    eps: float | None = None
    energy_budget_wh: float | None = None  # the flight on at most this [Wh] (control.budget)
    measure: str = "energy"
    track_scale: float | None = None
    energy_scale: float | None = None
    battery_reserve_pct: float | None = None
    i_max_a: float | None = None
    battery_limits: bool = True
    # what the controller reads for SOC and the RC voltages (.battery_estimate): an estimator
    # on the power module's samples, or the simulator's truth
    battery_estimate: str = "ekf"
    solver: str = "embedded"
    mode: str = "rti"
    # the supervisor
    supervised: bool = True
    delay_compensation: bool = True
    rearm_after: int = 10
    deadline_fraction: float = 0.8
    integral_gain_per_s: float = 1.0
    # the deadline clock (SupervisorConfig.clock): "model" (reproducible), "wall" or "cpu";
    # compute_ms [ms]: with "model", a fixed time for every NMPC step instead of the cost model
    clock: str = "model"
    compute_ms: float | None = None
    min_altitude_m: float = 0.2
    # fault injection
    inject_latency_ms: float | None = None
    inject_every: int | None = None
    inject_fail_every: int | None = None
    inject_nan_every: int | None = None
    inject_below_ground_s: float | None = None


@dataclass
class PreparedFlight:
    """The checked inputs of a flight: nothing has run yet."""

    name: str
    params: object
    constraints: object
    reference: object
    x0: np.ndarray
    duration_s: float
    wind: object
    tolerance_m: float
    mismatch: object
    plant_params: object
    delay_s: float
    inject: dict | None


@dataclass
class Flight:
    """A flown run: its :class:`~energympc.simulation.SimResult`, the controller, the summary
    (``metrics.json``: the same bytes for the same request under the "model" clock), its wall
    time [s] and the host's timings (:func:`host_timing`: not part of the summary)."""

    prepared: PreparedFlight
    result: object
    controller: object
    summary: dict
    wall_s: float
    host_timing: dict = field(default_factory=dict)


def prepare_flight(req: FlightRequest) -> PreparedFlight:
    """Every input of ``req`` loaded and checked (parameter, constraints and reference files,
    faults, plant options, run size), before anything runs or is written."""
    from ..control.reference import read_reference_csv
    from ..limits import check_run_size
    from ..vehicle.parameters import load_constraints, load_params
    from . import faults

    params = load_params(req.params_file)
    if req.initial_soc_pct is not None:
        params = params.replace(**{"battery.initial_soc_pct": float(req.initial_soc_pct)})
    constraints = load_constraints(req.constraints_file)
    inject = faults.parse_inject(req.inject_latency_ms, req.inject_every, req.inject_fail_every,
                                 req.inject_nan_every)  # fmt: skip
    if req.reference_csv:
        from .plant import initial_state

        reference, t_last = read_reference_csv(req.reference_csv)
        name = Path(req.reference_csv).stem
        duration = req.duration_s or t_last + 2.0
        x0, wind, tol = initial_state(params, reference.position(0.0)), None, 0.3
    else:
        from .manoeuvres import get_manoeuvre

        man = get_manoeuvre(req.manoeuvre or "pitch_recovery", req.manoeuvres_file)
        name, reference, x0 = man.id, man.reference(), man.x0(params)
        duration = req.duration_s or man.duration_s
        wind, tol = man.wind_model(), man.tolerance_m
    wind, mismatch, plant_params, delay_s = plant_setup(req.plant, params, wind)
    if req.inject_below_ground_s is not None:
        reference = faults.BelowGround(reference, req.inject_below_ground_s)
    check_run_size(duration, req.plant.plant_rate_hz, req.plant.control_rate_hz, "--duration")
    return PreparedFlight(name, params, constraints, reference, x0, duration, wind, tol, mismatch,
                          plant_params, delay_s, inject)  # fmt: skip


def nmpc_options(req: FlightRequest) -> dict:
    """The :func:`~energympc.supervisor.build.build_nmpc` overrides ``req`` sets."""
    nmpc_options = {}
    if req.eps is not None:
        nmpc_options["energy_eps"] = req.eps
    if req.battery_reserve_pct is not None:
        nmpc_options["soc_reserve_pct"] = req.battery_reserve_pct
    if req.i_max_a is not None:
        nmpc_options["i_max_a"] = req.i_max_a
    if not req.battery_limits:
        nmpc_options.update(v_min_cell_v=-math.inf, i_max_a=math.inf)
    return nmpc_options


def build_controller(req: FlightRequest, prep: PreparedFlight, observer=None):
    """The supervised energy-aware NMPC of ``req`` (or the NMPC alone), faults injected;
    ``observer`` (:func:`.battery_estimate.battery_observer`): its margin widens the NMPC's
    voltage limit (:class:`.battery_estimate.VoltageMargin`)."""
    from ..supervisor import SupervisorConfig
    from ..supervisor.build import build_supervised_nmpc
    from . import faults
    from .battery_estimate import VoltageMargin

    cfg = SupervisorConfig(
        rearm_after=req.rearm_after,
        deadline_fraction=req.deadline_fraction,
        delay_compensation=req.delay_compensation,
        min_altitude_m=req.min_altitude_m,
        battery_reserve_pct=req.battery_reserve_pct,
        clock=req.clock,
        integral_gain_per_s=req.integral_gain_per_s,
        **fixed_compute(req.compute_ms),
    )
    budget = _energy_budget(req, prep)

    def _margin(nmpc):
        return nmpc if observer is None else VoltageMargin(nmpc, observer)

    ctrl = build_supervised_nmpc(
        prep.params, prep.constraints, prep.reference, prep.x0,
        w_energy=energy_weight(req), measure=req.measure, track_scale=req.track_scale,
        energy_scale=req.energy_scale, solver=req.solver, mode=req.mode,
        nmpc_options=nmpc_options(req), supervised=req.supervised, config=cfg,
        control_rate_hz=req.plant.control_rate_hz, delay_s=prep.delay_s,
        wrap=lambda nmpc: faults.wrap_controller(
            _margin(budget.row(nmpc) if budget else nmpc), prep.inject),
    )  # fmt: skip
    return budget.governed(ctrl) if budget else ctrl


def energy_weight(req: FlightRequest) -> float:
    """The energy weight w of ``req``: as given, else 0.3, or 0 under an energy budget (its
    governor prices the energy every step: a weight given with a budget is an InputError)."""
    if req.energy_budget_wh is None:
        return 0.3 if req.w_energy is None else float(req.w_energy)
    if req.w_energy is not None:
        raise InputError("--energy-budget-wh and --w-energy: expected one of them (under a "
                         "budget the governor sets the energy price every step)")  # fmt: skip
    return 0.0


def _energy_budget(req: FlightRequest, prep: PreparedFlight):
    """The governor of ``--energy-budget-wh`` (:mod:`energympc.control.budget`), or None."""
    if req.energy_budget_wh is None:
        return None
    if req.eps is not None:
        raise InputError("--energy-budget-wh and --eps: expected one of them (the budget sets "
                         "the horizon's energy row every step)")  # fmt: skip
    from ..control.budget import EnergyBudget

    return EnergyBudget(req.energy_budget_wh, prep.duration_s, prep.params)


def fly(req: FlightRequest, prep: PreparedFlight) -> Flight:
    """Build the controller, fly ``prep`` and summarise; a run whose every solve failed with no
    fault injected raises (:func:`require_a_solve`) before anything is written."""
    import time

    from . import faults, simulate  # looked up at call time (the CLI's tests replace simulate)
    from .battery_estimate import battery_observer

    observer = battery_observer(req.battery_estimate, prep.params, seed=req.plant.seed)
    controller = build_controller(req, prep, observer)
    wall = time.perf_counter()
    res = simulate(
        controller, prep.reference, prep.duration_s, prep.params, x0=prep.x0,
        plant_params=prep.plant_params, plant_rate_hz=req.plant.plant_rate_hz,
        control_rate_hz=req.plant.control_rate_hz, delay_s=prep.delay_s, wind=prep.wind,
        seed=req.plant.seed, measure=faults.measurement(prep.inject),
        u_bounds=(prep.constraints.u_lower, prep.constraints.u_upper),
        position_tolerance_m=prep.tolerance_m, battery=observer,
    )  # fmt: skip
    wall = time.perf_counter() - wall
    name = getattr(controller, "name", "nmpc")
    if not prep.inject:  # failures the user injected are what was asked for: the PID flies
        require_a_solve(res, name, prep.constraints, nmpc_options(req))
    summary = summarise_run(res, controller, 1.0 / req.plant.control_rate_hz, prep.duration_s,
                            clock=req.clock)  # fmt: skip
    summary.update(
        name=prep.name,
        controller=name,
        solver=req.solver,
        mode=req.mode,
        w_energy=energy_weight(req),
        eps=req.eps,
        measure=req.measure,
        battery_estimate=req.battery_estimate,
        battery_reserve_pct=req.battery_reserve_pct,
        initial_soc_pct=float(prep.params.battery["initial_soc_pct"]),
        delay_s=prep.delay_s,
        delay_compensation=req.delay_compensation,
        wind=wind_record(prep.wind),
        mismatch=dict(prep.mismatch.factors),
        inject=prep.inject,
        **(controller.budget.summary(res.metrics) if req.energy_budget_wh is not None else {}),
        control_rate_hz=req.plant.control_rate_hz,
        plant_rate_hz=req.plant.plant_rate_hz,
    )
    return Flight(prep, res, controller, json_safe(summary), wall,
                  json_safe(host_timing(res, wall)))  # fmt: skip


def require_a_solve(res, controller: str, constraints, options: dict | None = None) -> None:
    """A run whose every control step failed (status not "ok": no command of the controller was
    flown, e.g. an NMPC horizon it cannot solve) is an :class:`InputError` naming the
    constraints file and the ``options`` the controller was given, instead of a run that
    exits 0."""
    status = res.controls["status"] if len(res.controls) else None
    if status is None or (status == "ok").any():
        return
    given = ", ".join(f"{k}={v:g}" for k, v in (options or {}).items())
    raise InputError(
        f"{constraints.source}: every solve of the controller '{controller}' failed"
        f"{' with ' + given if given else ''} ({len(status)} of {len(status)} control steps, "
        f"first status '{status.iloc[0]}'): expected settings under which it solves (keys "
        "'nmpc' and 'bounds')"
    )


def fixed_compute(compute_ms: float | None) -> dict:
    """The :class:`~energympc.supervisor.SupervisorConfig` fields of a fixed modelled time
    [ms] of every NMPC step (the cost model with its per-iteration terms 0); {} for None."""
    if compute_ms is None:
        return {}
    return {"compute_base_ms": float(compute_ms), "compute_per_sqp_iteration_ms": 0.0,
            "compute_per_qp_iteration_ms": 0.0}  # fmt: skip


# the run metrics (:mod:`.results`) that are the host's measured times
HOST_KEYS = ("solve_ms_median", "solve_ms_p99", "solve_ms_max")


def host_timing(res, wall_s: float) -> dict:
    """The host's timings of a run, apart from its reproducible summary: the run's wall time
    [s] and the controller steps' measured wall times [ms] (median, p99, max)."""
    solve = np.array([s.get("solve_ms", np.nan) for s in res.steps], float)
    return {"wall_s": wall_s, **_solve_ms_stats(solve)}


def _solve_ms_stats(solve_ms: np.ndarray) -> dict:
    """solve_ms_median / _p99 / _max of the finite entries (none when there is none)."""
    v = solve_ms[np.isfinite(solve_ms)]
    if not v.size:
        return {}
    return {"solve_ms_median": float(np.median(v)), "solve_ms_p99": float(np.percentile(v, 99)),
            "solve_ms_max": float(np.max(v))}  # fmt: skip


def compute_times_ms(res, clock: str = "model") -> np.ndarray:
    """Per control step, the primary's computation time [ms] on the flight's deadline clock:
    the supervisor's (``nmpc_ms``: modelled under the "model" clock, else measured); without a
    supervisor, the cost model of a default :class:`~energympc.supervisor.SupervisorConfig`
    ("model": a step without iteration counts, the PID's, costs its ``compute_fallback_ms``) or
    the step's own measured ``solve_ms`` ("wall") / ``cpu_ms`` ("cpu")."""
    from ..supervisor import SupervisorConfig

    model = SupervisorConfig()
    out = []
    for s in res.steps:
        if "nmpc_ms" in s:
            v = s["nmpc_ms"] if s.get("nmpc_status") != "skipped" else np.nan
        elif clock == "model":
            v = model.modelled_primary_ms(s) if "iterations" in s else model.compute_fallback_ms
            v += float(s.get("injected_latency_ms", 0.0))
        else:
            v = s.get("cpu_ms" if clock == "cpu" else "solve_ms", np.nan)
        out.append(v)
    return np.asarray(out, float)


def clock_metrics(res, clock: str = "model") -> dict:
    """``clock`` and the controller steps' computation times [ms] on it (median, p99, max of
    :func:`compute_times_ms`; none when no step has one)."""
    return {"clock": clock, **_solve_ms_stats(compute_times_ms(res, clock))}


def split_host_timing(res, clock: str = "model") -> tuple[dict, dict]:
    """(the run's metrics with its computation times on the deadline clock ``clock``
    (:func:`clock_metrics`), the host's measured ones the loop recorded (:data:`HOST_KEYS`))."""
    m = dict(res.metrics)
    host = {k: m.pop(k) for k in HOST_KEYS if k in m}
    m.update(clock_metrics(res, clock))
    return m, host


def summarise_run(res, controller, control_period_s: float, duration: float,
                  clock: str = "model") -> dict:  # fmt: skip
    """Metrics of a run plus the supervisor's record (events, deadline misses, fallback time
    with ``control_period_s`` [s] a control step) and the NMPC's battery limits. ``clock``:
    the deadline clock; ``solve_ms_*`` are the computation times on it
    (:func:`compute_times_ms`), so that under "model" the summary does not depend on the host
    (the host's own timings: :func:`host_timing`)."""
    m = dict(res.metrics)
    ctl = res.controls
    events = controller.events(duration) if hasattr(controller, "events") else []
    notes = controller.notes() if hasattr(controller, "notes") else []
    m["fallback_events"] = [e for e in events if e["mode"] == "fallback"]
    m["reference_events"] = notes + [
        {"t_s": e["t_s"], "event": f"{e['mode']} ({e['reason']})"}
        for e in events
        if e["mode"] not in ("fallback", "exception")
    ]
    if hasattr(controller, "events"):  # the supervisor's record (with where it was raised)
        m["controller_exceptions"] = [e for e in events if e["mode"] == "exception"]
    if "mode" in ctl:
        n_fb = int((ctl["mode"] == "fallback").sum())
        m["fallback_time_s"] = n_fb * control_period_s
        m["fallback_fraction"] = n_fb / max(len(ctl), 1)
    else:
        m["fallback_time_s"], m["fallback_fraction"] = 0.0, 0.0
    m["deadline_misses"] = int(getattr(controller, "deadline_misses", 0))
    for k in HOST_KEYS:
        m.pop(k, None)  # the loop's (the host's wall time): replaced by the deadline clock's
    m.update(clock_metrics(res, clock))
    m.update(_battery_limits(res, controller))
    cmd = ctl[[c for c in ctl.columns if c.startswith("cmd_")]].to_numpy()
    m["commands_finite"] = bool(np.all(np.isfinite(cmd)))
    return m


def _battery_limits(res, controller) -> dict:
    """The NMPC's battery limits (:mod:`energympc.control.nmpc`): the limits, the largest
    slacks of the QP's battery rows, the lowest loaded cell voltage the plans predicted (the
    QP's linearisation) and its largest shortfall below the limit beyond the reported slack
    (0 to rounding: the rows hold); with IPOPT, how often its throttle bound was below full
    throttle. Empty when the controller is not an NMPC."""
    ncfg = getattr(controller, "primary", controller)
    ncfg = getattr(getattr(ncfg, "inner", ncfg), "cfg", None)
    if ncfg is None or not hasattr(ncfg, "v_min_cell_v"):
        return {}
    caps = np.array([s.get("throttle_cap", np.nan) for s in res.steps], float)
    # the limit of each step: the base, raised by the battery estimate's margin when flown on
    # one (.battery_estimate.VoltageMargin)
    base = _v_min_base(controller, ncfg.v_min_cell_v)
    plan = [
        (s["v_cell_plan_min"], s.get("battery_slack_v", 0.0), s.get("voltage_margin_v", 0.0))
        for s in res.steps
        if s.get("v_cell_plan_min") is not None and np.isfinite(s["v_cell_plan_min"])
    ]
    short = [max(0.0, base + mg - v - sl) for v, sl, mg in plan]
    margins = [s["voltage_margin_v"] for s in res.steps if "voltage_margin_v" in s]
    return {
        "plan_v_cell_min_v": min((v for v, _, _ in plan), default=None),
        "plan_v_cell_shortfall_v": max(short, default=None),
        "nmpc_v_min_cell_v": base,
        "nmpc_voltage_margin_v_max": max(margins, default=None),
        "nmpc_i_max_a": ncfg.i_max_a,
        "throttle_cap_min": float(np.nanmin(caps)) if np.isfinite(caps).any() else None,
        "throttle_capped_steps": int(np.sum(caps < ncfg.u_upper[2])),
        "battery_slack_v_max": max((s.get("battery_slack_v", 0.0) for s in res.steps),
                                   default=0.0),
        "battery_slack_a_max": max((s.get("battery_slack_a", 0.0) for s in res.steps),
                                   default=0.0),
    }  # fmt: skip


def _v_min_base(controller, default: float) -> float:
    """The NMPC's cell-voltage limit before the estimate's margin (the wrappers forward it)."""
    c = controller
    for _ in range(6):
        if hasattr(c, "v_min_base"):
            return float(c.v_min_base)
        c = getattr(c, "primary", None) or getattr(c, "inner", None)
        if c is None:
            break
    return default


def json_safe(obj):
    """``obj`` with non-finite floats as None (strict JSON), through dicts and lists."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
