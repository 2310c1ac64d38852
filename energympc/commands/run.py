"""Fly the energy-aware NMPC in closed loop, supervised (PID fallback), and write its report.

The reference is a manoeuvre of the library (``--manoeuvre ID``) or a CSV time series
(``--reference FILE.csv`` with columns ``t`` [s], ``x``, ``y``, ``z`` [m, NED: north, east, down]
and ``yaw`` [rad] or ``yaw_deg``). A CSV reference below the ground (z > 0) is refused: the file
is known before the flight and should be fixed; a reference that goes below ground *during* a run
(``--inject-below-ground T``, a joystick, a waypoint feed) is clamped by the supervisor to
``--min-altitude`` above the ground and flagged in the report.

Writes to ``--out DIR`` (default ``runs/<name>``): ``run.csv`` (one row per plant step),
``controls.csv`` (one row per control step, with the supervisor's mode), ``events.json``,
``metrics.json``, PNG plots and ``report.html`` (self-contained, with the prediction slider).
"""

from __future__ import annotations

import math
from pathlib import Path

from ._common import (
    add_initial_soc_argument,
    add_plant_arguments,
    finite_float,
    nonneg_float,
    plant_from_args,
    positive_float,
    positive_int,
    print_json,
    with_initial_soc,
)

HELP = "closed loop of the supervised energy-aware NMPC on a manoeuvre or a CSV reference"


def _fraction(text: str) -> float:
    v = finite_float(text)
    if not 0.0 <= v < 1.0:
        import argparse

        raise argparse.ArgumentTypeError(f"expected a weight in [0, 1), got {text!r}")
    return v


def add_arguments(p) -> None:
    src = p.add_mutually_exclusive_group()
    src.add_argument("--manoeuvre", metavar="ID", help="manoeuvre id (default: pitch_recovery)")
    src.add_argument("--reference", metavar="CSV", help="reference time series: t, x, y, z, yaw")
    p.add_argument("--manoeuvres", metavar="FILE", help="manoeuvre library YAML")
    p.add_argument(
        "--duration",
        type=positive_float,
        metavar="S",
        help="simulated time [s] (default: the manoeuvre's; CSV: last t + 2 s)",
    )
    g = p.add_argument_group("energy")
    g.add_argument(
        "--w-energy",
        type=_fraction,
        default=0.3,
        metavar="W",
        help="energy weight w of J = (1-w) J_track/s_t + w J_energy/s_e (default 0.3; "
        "0 = tracking only)",
    )
    g.add_argument(
        "--eps",
        type=positive_float,
        metavar="E",
        help="epsilon-constraint: energy used over the horizon <= E (in --measure)",
    )
    g.add_argument(
        "--measure",
        choices=("charge", "soc", "energy"),
        default="energy",
        help="energy measure: charge [mAh], soc [%%], energy at the terminals [Wh] (default)",
    )
    g.add_argument(
        "--track-scale",
        type=positive_float,
        metavar="S",
        help="s_t (default: tracking cost of the first OCP, tracking-only)",
    )
    g.add_argument(
        "--energy-scale",
        type=positive_float,
        metavar="S",
        help="s_e (default: energy over the horizon of that first OCP)",
    )
    g.add_argument(
        "--battery-reserve",
        type=nonneg_float,
        metavar="PCT",
        help="SOC reserve [%%]: NMPC terminal constraint and hold-and-land trigger",
    )
    g.add_argument(
        "--i-max",
        type=positive_float,
        metavar="A",
        help="pack current limit of the NMPC [A] (default: the parameter file's battery.i_max_a)",
    )
    g.add_argument(
        "--no-battery-limits",
        action="store_true",
        help="the NMPC without its loaded-cell-voltage and current limits (the supervisor "
        "keeps its hold-and-land on the predicted voltage)",
    )
    add_initial_soc_argument(g)
    g = p.add_argument_group("plant and disturbances")
    add_plant_arguments(g)
    g = p.add_argument_group("controller and supervisor")
    g.add_argument("--solver", choices=("embedded", "ipopt"), default="embedded")
    g.add_argument("--mode", choices=("rti", "converged"), default="rti")
    g.add_argument("--no-supervisor", action="store_true", help="NMPC alone (no fallback)")
    g.add_argument("--no-delay-compensation", action="store_true")
    g.add_argument(
        "--rearm-after",
        type=positive_int,
        default=10,
        metavar="N",
        help="consecutive healthy shadow solves before the NMPC is re-armed",
    )
    g.add_argument(
        "--deadline",
        type=positive_float,
        default=0.8,
        metavar="FRACTION",
        help="solve deadline as a fraction of the control period (default 0.8)",
    )
    g.add_argument(
        "--integral-gain",
        type=nonneg_float,
        default=1.0,
        metavar="K",
        help="offset-free reference integrator gain [1/s] (default 1; 0 disables)",
    )
    g.add_argument(
        "--clock",
        choices=("wall", "cpu"),
        default="wall",
        help="solve time measured as wall time (default) or as this thread's CPU time",
    )
    g.add_argument(
        "--min-altitude",
        type=nonneg_float,
        default=0.2,
        metavar="M",
        help="references are clamped to at least this height [m] (default 0.2)",
    )
    g = p.add_argument_group("fault injection")
    g.add_argument(
        "--inject-latency-ms",
        type=nonneg_float,
        metavar="MS",
        help="add MS to the solve time every K-th step (with --inject-every)",
    )
    g.add_argument("--inject-every", type=positive_int, metavar="K")
    g.add_argument(
        "--inject-fail-every",
        type=positive_int,
        metavar="K",
        help="the solver fails (NaN command) every K-th step",
    )
    g.add_argument(
        "--inject-nan-every",
        type=positive_int,
        metavar="K",
        help="the state estimate is NaN every K-th control step",
    )
    g.add_argument(
        "--inject-below-ground",
        type=nonneg_float,
        metavar="T",
        help="from T [s] the reference points 0.5 m below the ground",
    )
    g = p.add_argument_group("output")
    g.add_argument("--out", metavar="DIR", help="output folder (default runs/<name>)")
    g.add_argument("--no-report", action="store_true", help="skip report.html and plots")
    g.add_argument("--json", action="store_true", help="print one JSON object")


# --------------------------------------------------------------------------------------------
def run(args) -> int:
    import time

    from ..control.reference import read_reference_csv
    from ..control.tuning import normalised_tuning
    from ..limits import check_run_size
    from ..report.outputs import check_output_dir
    from ..simulation import faults, simulate
    from ..supervisor import SupervisorConfig
    from ..supervisor.build import build_nmpc, build_supervised
    from ..vehicle.parameters import load_constraints, load_params

    # ---- validate everything before running or writing -----------------------------------
    params = load_params(args.params)
    params = with_initial_soc(params, args.initial_soc)
    constraints = load_constraints(args.constraints)
    inject = faults.parse_inject(
        args.inject_latency_ms, args.inject_every, args.inject_fail_every, args.inject_nan_every
    )
    if args.reference:
        reference, t_last = read_reference_csv(args.reference)
        name = Path(args.reference).stem
        duration = args.duration or t_last + 2.0
        from ..simulation import initial_state

        x0 = initial_state(params, reference.position(0.0))
        wind = None
        tol = 0.3
    else:
        from ..simulation.manoeuvres import get_manoeuvre

        man = get_manoeuvre(args.manoeuvre or "pitch_recovery", args.manoeuvres)
        name, reference, x0 = man.id, man.reference(), man.x0(params)
        duration = args.duration or man.duration_s
        wind, tol = man.wind_model(), man.tolerance_m
    wind, mismatch, plant_params, delay_s = plant_from_args(args, params, wind)
    if args.inject_below_ground is not None:
        reference = faults.BelowGround(reference, args.inject_below_ground)
    out_dir = check_output_dir(args.out if args.out else Path("runs") / name, "--out")
    check_run_size(duration, args.plant_rate, args.control_rate, "--duration")

    extra = {}
    if args.eps is not None:
        extra["energy_eps"] = args.eps
    if args.battery_reserve is not None:
        extra["soc_reserve_pct"] = args.battery_reserve
    if args.i_max is not None:
        extra["i_max_a"] = args.i_max
    if args.no_battery_limits:
        extra.update(v_min_cell_v=-math.inf, i_max_a=math.inf)

    # ---- build and fly ---------------------------------------------------------------------
    nmpc = build_nmpc(params, constraints, solver=args.solver, mode=args.mode, **extra)
    tuning = normalised_tuning(nmpc, params, reference, x0, args.w_energy, args.measure)
    if args.track_scale:
        tuning["track_scale"] = args.track_scale
    if args.energy_scale:
        tuning["energy_scale"] = args.energy_scale
    nmpc.update_tuning(**tuning)
    primary = faults.wrap_controller(nmpc, inject)
    cfg = SupervisorConfig(
        rearm_after=args.rearm_after,
        deadline_fraction=args.deadline,
        delay_compensation=not args.no_delay_compensation,
        min_altitude_m=args.min_altitude,
        battery_reserve_pct=args.battery_reserve,
        clock=args.clock,
        integral_gain_per_s=args.integral_gain,
    )
    if args.no_supervisor:
        from ..control.delay import DelayCompensated

        controller = primary
        if not args.no_delay_compensation:
            controller = DelayCompensated(
                primary, params, delay_s, (constraints.u_lower, constraints.u_upper)
            )
    else:
        controller = build_supervised(
            params,
            constraints,
            primary,
            control_rate_hz=args.control_rate,
            delay_s=delay_s,
            config=cfg,
        )
    wall = time.perf_counter()
    res = simulate(
        controller,
        reference,
        duration,
        params,
        x0=x0,
        plant_params=plant_params,
        plant_rate_hz=args.plant_rate,
        control_rate_hz=args.control_rate,
        delay_s=delay_s,
        wind=wind,
        seed=args.seed,
        measure=faults.measurement(inject),
        u_bounds=(constraints.u_lower, constraints.u_upper),
        position_tolerance_m=tol,
    )
    wall = time.perf_counter() - wall
    summary = summarise_run(res, controller, cfg, duration)
    summary.update(
        name=name,
        controller=getattr(controller, "name", "nmpc"),
        solver=args.solver,
        mode=args.mode,
        w_energy=args.w_energy,
        eps=args.eps,
        measure=args.measure,
        battery_reserve_pct=args.battery_reserve,
        initial_soc_pct=float(params.battery["initial_soc_pct"]),
        delay_s=delay_s,
        delay_compensation=not args.no_delay_compensation,
        wind=None
        if wind is None
        else {
            "speed_mps": wind.speed_mps,
            "from_deg": wind.from_deg,
            "gust_std_mps": wind.gust_std_mps,
        },
        mismatch=dict(mismatch.factors),
        inject=inject,
        wall_s=wall,
        control_rate_hz=args.control_rate,
        plant_rate_hz=args.plant_rate,
    )
    summary = _json_safe(summary)

    # ---- write -----------------------------------------------------------------------------
    from ..io.atomic import write_csv, write_json

    write_csv(out_dir / "run.csv", res.df)
    ctl = res.controls.copy()
    write_csv(out_dir / "controls.csv", ctl)
    write_json(
        out_dir / "events.json",
        {
            "fallback_events": summary["fallback_events"],
            "reference_events": summary["reference_events"],
            "controller_exceptions": summary["controller_exceptions"],
        },
    )
    write_json(out_dir / "metrics.json", summary)
    if not args.no_report:
        from ..report.html import write_report
        from ..report.plots import save_run_plots

        save_run_plots(res, out_dir, plant_params.battery["capacity_ah"], title=name)
        meta = {
            "run": name,
            "controller": summary["controller"],
            "w_energy": args.w_energy,
            "wind": "none"
            if wind is None
            else f"{wind.speed_mps:g} m/s from {wind.from_deg:g} deg",
            "delay_ms": round(delay_s * 1e3, 1),
        }
        if args.battery_reserve is not None:
            meta["battery_reserve_pct"] = args.battery_reserve
        write_report(
            out_dir / "report.html",
            res,
            title=f"energympc run: {name}",
            events=summary["fallback_events"],
            notes=summary["reference_events"],
            metrics=summary,
            meta=meta,
            deadline_ms=None if args.no_supervisor else cfg.deadline_ms,
        )
    if args.json:
        print_json(summary)
    else:
        m = summary
        print(f"{name}: {m['controller']}, {duration:g} s simulated in {wall:.1f} s")
        print(
            f"  tracking rms {m['tracking_rms_m']:.3f} m, final error "
            f"{m['final_position_error_m']:.3f} m, max tilt {m['max_tilt_deg']:.1f} deg"
        )
        print(
            f"  battery: {m['charge_used_mah']:.1f} mAh, SOC {m['soc_final_pct']:.2f} % at the "
            f"end, peak {m['peak_current_a']:.1f} A"
        )
        print(
            f"  solve median {m['solve_ms_median']:.3f} ms, p99 {m['solve_ms_p99']:.3f} ms, "
            f"deadline misses {m['deadline_misses']}, fallback {m['fallback_time_s']:.2f} s in "
            f"{len(m['fallback_events'])} events"
        )
        for e in m["fallback_events"]:
            d = "open" if e["duration_s"] is None else f"{e['duration_s']:.2f} s"
            print(f"    t = {e['t_s']:.2f} s  {e['mode']}: {e['reason']} ({d})")
        for e in m["reference_events"]:
            print(f"    t = {e['t_s']:.2f} s  reference: {e['event']}")
        for e in m["controller_exceptions"]:
            what = e.get("status") or e["reason"]
            print(f"    t = {e['t_s']:.2f} s  UNEXPECTED EXCEPTION ({what}, {e['count']} times;"
                  " traceback in events.json)")  # fmt: skip
        print(
            f"  wrote {out_dir}/ (run.csv, controls.csv, metrics.json, events.json"
            + ("" if args.no_report else ", plots, report.html")
            + ")"
        )
    return 0


def summarise_run(res, controller, cfg, duration: float) -> dict:
    """Metrics of a run plus the supervisor's record (events, deadline misses, fallback time)."""
    import numpy as np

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
        m["fallback_time_s"] = n_fb * cfg.control_period_s
        m["fallback_fraction"] = n_fb / max(len(ctl), 1)
    else:
        m["fallback_time_s"], m["fallback_fraction"] = 0.0, 0.0
    m["deadline_misses"] = int(getattr(controller, "deadline_misses", 0))
    solve = np.array([s.get("solve_ms", np.nan) for s in res.steps], float)
    solve = solve[np.isfinite(solve)]
    if solve.size:
        m["solve_ms_median"] = float(np.median(solve))
        m["solve_ms_p99"] = float(np.percentile(solve, 99))
        m["solve_ms_max"] = float(np.max(solve))
    # the NMPC's battery limits (energympc.control.nmpc): the limits, how often the throttle bound they
    # set was below full throttle, and the largest shortfall (non-zero: not even idle met them)
    ncfg = getattr(controller, "primary", controller)
    ncfg = getattr(getattr(ncfg, "inner", ncfg), "cfg", None)
    if ncfg is not None and hasattr(ncfg, "v_min_cell_v"):
        caps = np.array([s.get("throttle_cap", np.nan) for s in res.steps], float)
        m["nmpc_v_min_cell_v"] = ncfg.v_min_cell_v
        m["nmpc_i_max_a"] = ncfg.i_max_a
        m["throttle_cap_min"] = float(np.nanmin(caps)) if np.isfinite(caps).any() else None
        m["throttle_capped_steps"] = int(np.sum(caps < ncfg.u_upper[2]))
        m["battery_slack_v_max"] = max((s.get("battery_slack_v", 0.0) for s in res.steps),
                                       default=0.0)  # fmt: skip
        m["battery_slack_a_max"] = max((s.get("battery_slack_a", 0.0) for s in res.steps),
                                       default=0.0)  # fmt: skip
    cmd = ctl[[c for c in ctl.columns if c.startswith("cmd_")]].to_numpy()
    m["commands_finite"] = bool(np.all(np.isfinite(cmd)))
    return m


def _json_safe(obj):
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
