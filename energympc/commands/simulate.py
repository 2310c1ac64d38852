"""Run one manoeuvre in closed loop on the simulator (200 Hz plant, 50 Hz controller, 28 ms input
delay by default) and report tracking and battery use.

Wind, gusts and model mismatch (the plant runs on perturbed parameters while the controller keeps
the nominal ones, report 4.1) are options. ``--out DIR`` writes the run log (``run.csv``, one row
per plant step; ``controls.csv``, one row per control step), ``metrics.json`` and PNG plots of
states, inputs, current and SOC, only once the run has succeeded.
"""

from __future__ import annotations

import math

from ._common import (
    add_battery_estimate_argument,
    add_clock_arguments,
    add_initial_soc_argument,
    add_plant_arguments,
    host_clock_note,
    plant_options,
    positive_float,
    print_json,
    with_initial_soc,
)

HELP = "closed-loop simulation of a manoeuvre (tracking, current, SOC, energy)"


def add_arguments(p) -> None:
    from ..simulation.registry import available

    p.add_argument(
        "--manoeuvre",
        default="hover",
        metavar="ID",
        help="manoeuvre id from the library (default: hover)",
    )
    p.add_argument(
        "--manoeuvres",
        metavar="FILE",
        help="manoeuvre library YAML (default: the shipped energympc/data/manoeuvres.yaml)",
    )
    p.add_argument(
        "--controller",
        default="pid",
        metavar="NAME",
        help=f"controller: {', '.join(available())} (default: pid)",
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        metavar="S",
        help="simulated time [s] (default: the manoeuvre's)",
    )
    add_plant_arguments(p)
    add_initial_soc_argument(p)
    add_battery_estimate_argument(p)
    add_clock_arguments(p, fixed=False)
    p.add_argument("--json", action="store_true", help="print one JSON object of metrics")
    p.add_argument("--out", metavar="DIR",
                   help="write run.csv, controls.csv, metrics.json, PNG plots to DIR")  # fmt: skip


def _finite_or_none(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out


def run(args) -> int:
    import numpy as np

    from ..limits import check_run_size
    from ..report.outputs import check_output_dir
    from ..simulation import battery_observer, simulate
    from ..simulation.flight import require_a_solve, split_host_timing
    from ..simulation.manoeuvres import get_manoeuvre
    from ..simulation.plant_options import plant_setup
    from ..simulation.registry import make_controller
    from ..vehicle.parameters import load_constraints, load_params

    # Validate everything before running (and before writing anything).
    out_dir = check_output_dir(args.out, "--out") if args.out else None
    params = with_initial_soc(load_params(args.params), args.initial_soc)
    constraints = load_constraints(args.constraints)
    man = get_manoeuvre(args.manoeuvre, args.manoeuvres)
    duration = args.duration if args.duration is not None else man.duration_s
    wind, mismatch, plant_params, delay_s = plant_setup(plant_options(args), params,
                                                        man.wind_model())  # fmt: skip
    check_run_size(duration, args.plant_rate, args.control_rate, "--duration")

    observer = battery_observer(args.battery_estimate, params, seed=args.seed)
    controller = make_controller(args.controller, params, constraints, clock=args.clock,
                                 control_rate_hz=args.control_rate, delay_s=delay_s,
                                 observer=observer)  # fmt: skip
    res = simulate(
        controller, man.reference(), duration, params, x0=man.x0(params),
        plant_params=plant_params, plant_rate_hz=args.plant_rate,
        control_rate_hz=args.control_rate, delay_s=delay_s, wind=wind, seed=args.seed,
        u_bounds=(constraints.u_lower, constraints.u_upper), battery=observer,
    )  # fmt: skip
    require_a_solve(res, getattr(controller, "name", args.controller), constraints)
    m, host = split_host_timing(res, args.clock)  # the host's apart: the same bytes every run
    target = np.asarray(man.target_position(), float)
    final_pos = res.df[["pn_m", "pe_m", "pd_m"]].to_numpy()[-1]
    m["distance_to_target_m"] = float(np.linalg.norm(final_pos - target))
    m["reached"] = bool(m["finite"] and m["distance_to_target_m"] <= man.tolerance_m)
    summary = {
        "manoeuvre": man.id,
        "controller": getattr(controller, "name", args.controller),
        **m,
        "tolerance_m": man.tolerance_m,
        "wind": None
        if wind is None
        else {"speed_mps": wind.speed_mps, "from_deg": wind.from_deg,
              "gust_std_mps": wind.gust_std_mps},
        "mismatch": dict(mismatch.factors),
        "seed": args.seed,
        "plant_rate_hz": args.plant_rate,
        "control_rate_hz": args.control_rate,
        "delay_s": params.input_delay_s if delay_s is None else delay_s,
        "params": params.source,
        "initial_soc_pct": float(params.battery["initial_soc_pct"]),
    }  # fmt: skip
    if args.host_timing:
        summary["host_timing"] = _finite_or_none(host)
    summary = _finite_or_none(summary)

    if out_dir is not None:
        from ..io.atomic import staged_folder, write_csv, write_json
        from ..report.plots import save_run_plots

        with staged_folder(out_dir) as tmp:  # all the files or none (Ctrl-C, a failed plot)
            write_csv(tmp / "run.csv", res.df)
            write_csv(tmp / "controls.csv", res.controls)
            save_run_plots(res, tmp, plant_params.battery["capacity_ah"],
                           title=f"{man.id} ({summary['controller']})")  # fmt: skip
            write_json(tmp / "metrics.json", summary)

    host_clock_note(args.clock)
    if args.json:
        print_json(summary)
    else:
        w = "none" if wind is None else f"{wind.speed_mps:g} m/s from {wind.from_deg:g} deg"
        print(f"{man.id} with {summary['controller']}: {man.description}")
        print(f"  duration {m['duration_s']:.2f} s, wind {w}"
              + (f", mismatch {args.mismatch}" if args.mismatch else ""))  # fmt: skip
        print(
            f"  position error final {m['final_position_error_m']:.3f} m, "
            f"max {m['max_position_error_m']:.3f} m, rms {m['tracking_rms_m']:.3f} m; "
            f"reached: {'yes' if m['reached'] else 'no'} (tolerance {man.tolerance_m:g} m)"
        )
        st = m["settling_time_s"]
        print(
            f"  settling (5 cm) {'never' if not math.isfinite(st) else f'{st:.2f} s'}, "
            f"max tilt {m['max_tilt_deg']:.1f} deg, "
            f"final attitude error {m['final_attitude_error_deg']:.2f} deg"
        )
        print(
            f"  battery: SOC used {m['soc_used_pct']:.3f} %, charge {m['charge_used_mah']:.1f} "
            f"mAh, energy {m['energy_used_wh']:.3f} Wh, peak current {m['peak_current_a']:.1f} A"
        )
        print(
            f"  controller ({m['clock']} clock): median {m['solve_ms_median']:.3f} ms, "
            f"p99 {m['solve_ms_p99']:.3f} ms, failures {m['controller_failures']}"
        )
        if out_dir is not None:
            print(f"  wrote {out_dir}/run.csv, controls.csv, metrics.json and plots")
    return 0
