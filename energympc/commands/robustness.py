"""Monte Carlo robustness of the supervised NMPC (report 4.1): wind 0-5 m/s from any direction
with gusts, mass +-20 %, inertia +-30 %, thrust, differential-thrust and gimbal coefficients
+-10 %, for the tracking-only and the energy-aware settings on the same draws.

A run succeeds when the vehicle stays airborne, no state is NaN and it ends within 0.3 m of the
reference. Runs are stored as they finish under ``<out>/<study-id>/`` (an interrupted study
resumes); ``<out>/<study-id>/robustness_runs.csv`` and ``summary.json`` are written at the end.
"""

from __future__ import annotations

from ._common import (
    add_battery_estimate_argument,
    add_clock_arguments,
    add_initial_soc_argument,
    host_clock_note,
    nonneg_float,
    positive_float,
    positive_int,
    print_json,
    soc_percent,
)

HELP = "Monte Carlo robustness (wind, gusts, model mismatch) of the supervised NMPC"


def add_arguments(p) -> None:
    p.add_argument("--runs", type=positive_int, default=200, help="runs per setting (200)")
    p.add_argument(
        "--manoeuvre",
        default="relocate_2m",
        metavar="ID",
        help="manoeuvre id (default relocate_2m)",
    )
    p.add_argument(
        "--settings",
        default="tracking,energy",
        help="comma list of tracking, energy (default both)",
    )
    p.add_argument(
        "--w-energy",
        type=nonneg_float,
        default=0.5,
        metavar="W",
        help="energy weight of the energy-aware setting (default 0.5)",
    )
    p.add_argument("--no-supervisor", action="store_true", help="NMPC alone (no PID fallback)")
    p.add_argument("--wind-max", type=nonneg_float, default=5.0, metavar="MPS")
    p.add_argument("--gust-max", type=nonneg_float, default=1.0, metavar="MPS")
    p.add_argument(
        "--success-m",
        type=positive_float,
        default=0.3,
        metavar="M",
        help="end within this distance of the reference (default 0.3 m)",
    )
    p.add_argument(
        "--integral-gain",
        type=nonneg_float,
        default=1.0,
        metavar="K",
        help="supervisor's offset-free reference integrator [1/s] (default 1; 0 disables)",
    )
    add_clock_arguments(p)
    soc = p.add_mutually_exclusive_group()
    add_initial_soc_argument(soc)
    soc.add_argument(
        "--initial-soc-range",
        type=soc_percent,
        nargs=2,
        metavar=("LO", "HI"),
        help="draw each run's initial SOC [%%] uniformly in [LO, HI] (0 < LO <= HI <= 100)",
    )
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--draw", type=_seed, metavar="K",
                   help="fly only draw K (a seed, as the summary's failures name them) of every "
                        "setting: the same result as in the full study")  # fmt: skip
    p.add_argument(
        "--executor",
        default="local",
        help="serial | local (default) | dask-local | dask://HOST:PORT",
    )
    p.add_argument("--workers", type=positive_int, default=None)
    p.add_argument("--study-id", default=None, help="resumable study id (default: derived)")
    p.add_argument("--out", default="energympc-robustness", metavar="DIR")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_battery_estimate_argument(p)


def run(args) -> int:
    from ..report.outputs import check_output_dir
    from ..studies.robustness import StudyRequest, run_study

    soc = tuple(args.initial_soc_range) if args.initial_soc_range else args.initial_soc
    req = StudyRequest(
        runs=args.runs, manoeuvre=args.manoeuvre, settings=args.settings,
        w_energy=args.w_energy, supervisor=not args.no_supervisor, wind_max_mps=args.wind_max,
        gust_max_mps=args.gust_max, success_m=args.success_m,
        integral_gain_per_s=args.integral_gain, clock=args.clock, compute_ms=args.compute_ms,
        initial_soc=soc, seed0=args.seed, executor=args.executor, workers=args.workers,
        study_id=args.study_id, progress=not args.no_progress, draw=args.draw,
        battery_estimate=args.battery_estimate,
    )  # fmt: skip
    study = run_study(req, check_output_dir(args.out, "--out"))
    host_clock_note(args.clock)
    if args.json:
        print_json({**study.summary, "host_timing": study.host_timing} if args.host_timing
                   else study.summary)  # fmt: skip
        return 1 if study.errors else 0
    s = study.summary
    print(
        f"robustness of the {'supervised ' if s['supervisor'] else ''}NMPC on "
        f"{s['manoeuvre']}: {len(study.rows)} runs in {study.host_timing['wall_s']:.0f} s "
        f"({s['executor']}, {s['clock']} clock)"
    )
    for name, v in s["settings"].items():
        print(
            f"  {name:9s} success {100 * v['success_rate']:.1f} % of {v['runs']}, fallback in "
            f"{100 * v['fallback_rate']:.1f} % of runs, final error p95 "
            f"{v['final_error_m_p95']:.3f} m, charge p50 {v['charge_mah_p50']:.1f} / p95 "
            f"{v['charge_mah_p95']:.1f} mAh, min cell "
            f"{_fmt(v['min_cell_voltage_v_min'], '.3f')} V, below the cut-off in "
            f"{len(v['cutoff_crossings'])} runs"
        )
        if v["failures"]:
            print(f"    failed draws: {', '.join(map(str, v['failures'][:20]))}"
                  f"{' ...' if len(v['failures']) > 20 else ''} (one alone: --draw K)")  # fmt: skip
    if study.errors:
        print(f"  {len(study.errors)} runs raised (first: {study.errors[0]['error']})")
    print(f"  wrote {study.folder}/robustness_runs.csv and summary.json")
    return 1 if study.errors else 0


def _seed(text: str) -> int:
    import argparse

    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a draw's seed (an integer >= 0), got {text!r}")
    return v


def _fmt(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)
