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

from ._common import (
    add_battery_estimate_argument,
    add_clock_arguments,
    add_initial_soc_argument,
    add_plant_arguments,
    finite_float,
    host_clock_note,
    nonneg_float,
    plant_options,
    positive_float,
    positive_int,
    print_json,
)

HELP = "closed loop of the supervised energy-aware NMPC on a manoeuvre or a CSV reference"


def _fraction(text: str) -> float:
    v = finite_float(text)
    if not 0.0 <= v < 1.0:
        import argparse

        raise argparse.ArgumentTypeError(f"expected a weight in [0, 1), got {text!r}")
    return v


def add_arguments(p) -> None:
    _add_reference_arguments(p)
    _add_energy_arguments(p.add_argument_group("energy"))
    add_plant_arguments(p.add_argument_group("plant and disturbances"))
    _add_supervisor_arguments(p.add_argument_group("controller and supervisor"))
    _add_fault_arguments(p.add_argument_group("fault injection"))
    g = p.add_argument_group("output")
    g.add_argument("--out", metavar="DIR", help="output folder (default runs/<name>)")
    g.add_argument("--no-report", action="store_true", help="skip report.html and plots")
    g.add_argument("--json", action="store_true", help="print one JSON object")


def _add_reference_arguments(p) -> None:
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


def _add_energy_arguments(g) -> None:
    g.add_argument(
        "--w-energy",
        type=_fraction,
        default=None,
        metavar="W",
        help="energy weight w of J = (1-w) J_track/s_t + w J_energy/s_e (default 0.3; "
        "0 = tracking only; 0 under --energy-budget-wh)",
    )
    g.add_argument("--energy-budget-wh", type=positive_float, metavar="E",
                   help="fly on at most E [Wh] (the energy row set every step)")  # fmt: skip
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
    add_battery_estimate_argument(g)


def _add_supervisor_arguments(g) -> None:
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
    add_clock_arguments(g)
    g.add_argument(
        "--min-altitude",
        type=nonneg_float,
        default=0.2,
        metavar="M",
        help="references are clamped to at least this height [m] (default 0.2)",
    )


def _add_fault_arguments(g) -> None:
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


def run(args) -> int:
    from ..report.flight import run_flight
    from ..simulation.flight import FlightRequest

    req = FlightRequest(
        manoeuvre=args.manoeuvre, manoeuvres_file=args.manoeuvres, reference_csv=args.reference,
        duration_s=args.duration, params_file=args.params, constraints_file=args.constraints,
        initial_soc_pct=args.initial_soc, plant=plant_options(args), w_energy=args.w_energy,
        eps=args.eps, measure=args.measure, track_scale=args.track_scale,
        energy_scale=args.energy_scale, battery_reserve_pct=args.battery_reserve,
        energy_budget_wh=args.energy_budget_wh, battery_estimate=args.battery_estimate,
        i_max_a=args.i_max, battery_limits=not args.no_battery_limits, solver=args.solver,
        mode=args.mode, supervised=not args.no_supervisor,
        delay_compensation=not args.no_delay_compensation, rearm_after=args.rearm_after,
        deadline_fraction=args.deadline, integral_gain_per_s=args.integral_gain,
        clock=args.clock, compute_ms=args.compute_ms, min_altitude_m=args.min_altitude,
        inject_latency_ms=args.inject_latency_ms, inject_every=args.inject_every,
        inject_fail_every=args.inject_fail_every, inject_nan_every=args.inject_nan_every,
        inject_below_ground_s=args.inject_below_ground,
    )  # fmt: skip
    flight, out_dir = run_flight(req, args.out, report=not args.no_report)
    host_clock_note(args.clock)
    if args.json:
        print_json({**flight.summary, "host_timing": flight.host_timing} if args.host_timing
                   else flight.summary)  # fmt: skip
    else:
        _print_summary(flight, out_dir, report=not args.no_report)
    return 0


def _print_summary(flight, out_dir, *, report: bool) -> None:
    m, name = flight.summary, flight.prepared.name
    print(f"{name}: {m['controller']}, {flight.prepared.duration_s:g} s simulated in "
          f"{flight.wall_s:.1f} s")  # fmt: skip
    print(
        f"  tracking rms {m['tracking_rms_m']:.3f} m, final error "
        f"{m['final_position_error_m']:.3f} m, max tilt {m['max_tilt_deg']:.1f} deg"
    )
    print(
        f"  battery: {m['charge_used_mah']:.1f} mAh, SOC {m['soc_final_pct']:.2f} % at the "
        f"end, peak {m['peak_current_a']:.1f} A"
    )
    print(
        f"  solve ({m['clock']} clock) median {m['solve_ms_median']:.3f} ms, p99 "
        f"{m['solve_ms_p99']:.3f} ms, "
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
        f"  wrote {out_dir}/ (run.csv, controls.csv, metrics.json, events.json, timing.json"
        + (", plots, report.html" if report else "")
        + ")"
    )
