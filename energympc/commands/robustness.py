"""Monte Carlo robustness of the supervised NMPC (report 4.1): wind 0-5 m/s from any direction
with gusts, mass +-20 %, inertia +-30 %, thrust, differential-thrust and gimbal coefficients
+-10 %, for the tracking-only and the energy-aware settings on the same draws.

A run succeeds when the vehicle stays airborne, no state is NaN and it ends within 0.3 m of the
reference. Runs are stored as they finish under ``<out>/<study-id>/`` (an interrupted study
resumes); ``<out>/<study-id>/robustness_runs.csv`` and ``summary.json`` are written at the end.
"""

from __future__ import annotations

import time

from ..errors import InputError
from ._common import (
    add_initial_soc_argument,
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
    p.add_argument(
        "--clock",
        choices=("cpu", "wall"),
        default="cpu",
        help="solve time against the deadline: the controller's own CPU time (default; "
        "the study's workers share the machine) or wall time",
    )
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


def run(args) -> int:
    from ..io.atomic import write_csv, write_json
    from ..report.outputs import check_output_dir
    from ..simulation.manoeuvres import get_manoeuvre
    from ..studies.executors import parse_executor, run_tasks
    from ..studies.robustness import SETTINGS, default_tasks, run_case, summarise
    from ..studies.store import ResultStore, check_study_id

    settings = [s.strip() for s in args.settings.split(",") if s.strip()]
    bad = [s for s in settings if s not in SETTINGS]
    if bad or not settings:
        raise InputError(
            f"--settings: expected a comma list of {', '.join(SETTINGS)}, got {args.settings!r}"
        )
    if not args.w_energy < 1:
        raise InputError(f"--w-energy: expected a weight in [0, 1), got {args.w_energy:g}")
    if args.initial_soc_range and args.initial_soc_range[0] > args.initial_soc_range[1]:
        lo, hi = args.initial_soc_range
        raise InputError(f"--initial-soc-range: expected LO <= HI, got {lo:g} {hi:g}")
    initial_soc = tuple(args.initial_soc_range) if args.initial_soc_range else args.initial_soc
    soc_values = initial_soc if isinstance(initial_soc, tuple) else (initial_soc,)
    parse_executor(args.executor)
    get_manoeuvre(args.manoeuvre)
    sup = "nosup" if args.no_supervisor else "sup"
    study_id = check_study_id(
        args.study_id
        or f"robust-{args.manoeuvre}-{sup}-w{args.w_energy:g}-i{args.integral_gain:g}"
        f"-wind{args.wind_max:g}-{args.clock}"
        + (f"-soc{'-'.join(f'{v:g}' for v in soc_values)}" if initial_soc is not None else "")
        + f"-s{args.seed}"
    )
    extra = {
        "clock": args.clock,
        "integral_gain_per_s": args.integral_gain,
        "wind_max_mps": args.wind_max,
        "gust_max_mps": args.gust_max,
        "success_m": args.success_m,
    }
    if initial_soc is not None:  # absent by default: the ids of earlier studies stay valid
        extra["initial_soc"] = list(initial_soc) if isinstance(initial_soc, tuple) else initial_soc
    tasks = default_tasks(
        args.runs,
        manoeuvre=args.manoeuvre,
        settings=settings,
        w_energy=args.w_energy,
        supervisor=not args.no_supervisor,
        seed0=args.seed,
        **extra,
    )
    definition = {
        "manoeuvre": args.manoeuvre,
        "w_energy": args.w_energy,
        "supervisor": sup,
        **extra,
        "seed0": args.seed,
    }
    store = ResultStore(check_output_dir(args.out, "--out"), study_id, definition)
    wall = time.perf_counter()
    rows = run_tasks(
        run_case,
        tasks,
        executor=args.executor,
        workers=args.workers,
        store=store,
        progress=not args.no_progress,
        desc="robustness",
    )
    wall = time.perf_counter() - wall
    errors = [r for r in rows if "error" in r]
    good = [r for r in rows if "error" not in r]
    per = summarise(good)
    head = per.get("energy") or per[settings[0]] if per else {}
    summary = {
        "study_id": study_id,
        "manoeuvre": args.manoeuvre,
        "supervisor": not args.no_supervisor,
        "runs": head.get("runs", 0),
        "headline_setting": "energy" if "energy" in per else settings[0],
        "success_rate": head.get("success_rate"),
        "fallback_rate": head.get("fallback_rate"),
        "charge_mah_p50": head.get("charge_mah_p50"),
        "charge_mah_p95": head.get("charge_mah_p95"),
        "initial_soc": initial_soc,
        "min_cell_voltage_v": min((r["min_cell_voltage_v"] for r in good), default=None),
        "cutoff_crossings": sum(len(v["cutoff_crossings"]) for v in per.values()),
        "settings": per,
        "errors": [{"task_id": r["task_id"], "error": r["error"]} for r in errors],
        "wall_s": wall,
        "executor": args.executor,
    }
    import pandas as pd

    folder = store.folder
    if good:
        write_csv(folder / "robustness_runs.csv", pd.DataFrame(good))
    write_json(folder / "summary.json", summary)
    if args.json:
        print_json(summary)
    else:
        print(
            f"robustness of the {'supervised ' if not args.no_supervisor else ''}NMPC on "
            f"{args.manoeuvre}: {len(good)} runs in {wall:.0f} s ({args.executor})"
        )
        for s, v in per.items():
            print(
                f"  {s:9s} success {100 * v['success_rate']:.1f} % of {v['runs']}, fallback in "
                f"{100 * v['fallback_rate']:.1f} % of runs, final error p95 "
                f"{v['final_error_m_p95']:.3f} m, charge p50 {v['charge_mah_p50']:.1f} / p95 "
                f"{v['charge_mah_p95']:.1f} mAh, min cell "
                f"{_fmt(v['min_cell_voltage_v_min'], '.3f')} V, below the cut-off in "
                f"{len(v['cutoff_crossings'])} runs"
            )
        if errors:
            print(f"  {len(errors)} runs raised (first: {errors[0]['error']})")
        print(f"  wrote {folder}/robustness_runs.csv and summary.json")
    return 1 if errors else 0


def _fmt(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)
