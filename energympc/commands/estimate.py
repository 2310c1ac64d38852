"""Run the battery estimators (EKF on the pack model, PX4- and ArduPilot-style baselines) over a
flight log, or over simulated flights against their truth (issue 19).

LOG: a PX4 ULog (battery_status), an ArduPilot DataFlash log (BAT or CURR; text .log or binary
.bin), a MAVLink .tlog or live URL (BATTERY_STATUS; energympc/io/mavlink.py) or a battery CSV.
Per estimator: the SOC trace (and the RC voltages where estimated) next to
the coulomb reference (the measured current counted from the SOC at rest, with the capacity), the
innovation RMS per cell, the resistance and the remaining time to the reserve at the end
(energympc/estimation/logs.py). Cells and capacity left out come from the log's parameters (said
in the output); with no capacity anywhere it stops and asks for --capacity-ah.

--monte-carlo N: N simulated flights against their truth (energympc/validation/estimators.py):
per estimator the SOC RMSE after 60 s and the remaining-hover-time error at 50 % SOC, and the
targets of issue 19. The same command gives the same bytes; with --out DIR every finished draw is
stored at once and a rerun resumes.
"""

from __future__ import annotations

import argparse
import sys

from ._common import finite_float, nonneg_float, positive_int, print_json

HELP = "run the battery estimators over a flight log, or over simulated flights (--monte-carlo)"


def _offset(text: str) -> float:
    v = finite_float(text)
    if not -100.0 <= v <= 100.0:
        raise argparse.ArgumentTypeError(f"expected a SOC offset in [-100, 100] %, got {text!r}")
    return v


def add_arguments(p) -> None:
    p.add_argument("file", metavar="LOG", nargs="?",
                   help="battery log (.ulg, .bin, .log, .tlog, .csv) or a live MAVLink URL "
                        "(udpin:0.0.0.0:14550[?duration_s=60&samples=N]); not with "
                        "--monte-carlo")  # fmt: skip
    p.add_argument("--cells", type=positive_int, metavar="N",
                   help="cells in series (default: the log's, e.g. PX4 BAT1_N_CELLS)")  # fmt: skip
    p.add_argument("--capacity-ah", type=finite_float, metavar="C",
                   help="pack capacity [Ah] (default: the log's BATT_CAPACITY / "
                        "BAT1_CAPACITY)")  # fmt: skip
    p.add_argument("--initial-soc-offset", type=_offset, metavar="PCT",
                   help="start every estimator PCT %% SOC away from the coulomb reference's start "
                        "(default: each estimator's own start rule)")  # fmt: skip
    p.add_argument("--params", metavar="FILE", default=None,
                   help="parameter file whose battery section is the pack model (OCV, R0, RC, "
                   "cells, capacity), e.g. one fit-battery --params wrote; default: the shipped "
                   "pack with the log's cells and capacity")  # fmt: skip
    p.add_argument("--estimators", metavar="LIST", default=None,
                   help="comma-separated: ekf,px4,ardupilot (default all)")  # fmt: skip
    p.add_argument("--reserve-pct", type=nonneg_float, default=20.0, metavar="R",
                   help="SOC reserve of the remaining time [%%] (default 20)")  # fmt: skip
    p.add_argument("--monte-carlo", type=positive_int, metavar="N",
                   help="fly N simulated draws instead of reading a log")  # fmt: skip
    p.add_argument("--seed", type=int, default=0,
                   help="first draw's seed with --monte-carlo (draws SEED..SEED+N-1; "
                        "default 0)")  # fmt: skip
    p.add_argument("--jobs", type=positive_int, default=1, metavar="J",
                   help="worker processes with --monte-carlo (default 1)")  # fmt: skip
    p.add_argument("--out", metavar="DIR",
                   help="write the traces (estimate_<name>.csv) and estimate.json; with "
                        "--monte-carlo the per-draw results and the resume store")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _check(args) -> None:
    from ..errors import InputError

    log_only = (("--cells", args.cells), ("--capacity-ah", args.capacity_ah),
                ("--initial-soc-offset", args.initial_soc_offset),
                ("--params", args.params))  # fmt: skip
    if args.monte_carlo is not None:
        if args.file is not None:
            raise InputError(f"{args.file}: --monte-carlo flies simulated draws; give a LOG or "
                             "--monte-carlo N, not both")  # fmt: skip
        given = [name for name, v in log_only if v is not None]
        if given or args.estimators is not None:
            raise InputError(f"{(given or ['--estimators'])[0]}: applies to a LOG, not to "
                             "--monte-carlo (its draws set the pack and the start)")  # fmt: skip
    elif args.file is None:
        raise InputError("estimate: expected a LOG file (.ulg, .bin, .log, .csv) or "
                         "--monte-carlo N")  # fmt: skip
    elif args.capacity_ah is not None and args.capacity_ah <= 0:
        raise InputError(f"--capacity-ah: expected a capacity > 0 Ah, got {args.capacity_ah:g}")


def _monte_carlo(args) -> int:
    from ..validation.estimators import monte_carlo, write_monte_carlo

    def progress(done, n):
        if done % 10 == 0 or done == n:
            print(f"estimate --monte-carlo: {done}/{n} draws", file=sys.stderr, flush=True)

    store = None
    if args.out:
        from ..report.outputs import check_output_dir

        store = check_output_dir(args.out, "--out") / "estimate_monte_carlo_store.json"
    out = monte_carlo(args.monte_carlo, args.seed, reserve_pct=args.reserve_pct, jobs=args.jobs,
                      store=store, progress=progress)  # fmt: skip
    written = [str(p) for p in write_monte_carlo(out, args.out)] if args.out else []
    out.pop("draws")
    if args.json:
        print_json({**out, "written": written})
        return 0
    print(f"{out['monte_carlo']['draws']} draws, seeds {out['monte_carlo']['seeds']}")
    print(f"{'estimator':<10} {'SOC rmse>60s % median/p95/max':>27} "
          f"{'|t_rem err| % median/p95/max':>30}")  # fmt: skip
    for name, f in out["estimators"].items():
        a, b = f["soc_rmse_after_60s_pct"], f["remaining_time_error_pct"]
        print(f"{name:<10} {a['median']:9.2f}{a['p95']:9.2f}{a['max']:9.2f} "
              f"{b['median']:10.2f}{b['p95']:10.2f}{b['max']:10.2f}")  # fmt: skip
    for t in out["targets"]:
        print(f"target {t['estimator']}: {t['figure']} {t['value']:.3g} <= {t['limit']:g}: "
              f"{'holds' if t['holds'] else 'MISSED'}")  # fmt: skip
    for w in written:
        print(f"wrote {w}")
    return 0


def run(args) -> int:
    _check(args)
    if args.monte_carlo is not None:
        return _monte_carlo(args)
    from ..estimation.logs import estimate_log

    if args.out:
        from ..report.outputs import check_output_dir

        check_output_dir(args.out, "--out")
    res = estimate_log(args.file, cells=args.cells, capacity_ah=args.capacity_ah,
                       initial_soc_offset_pct=args.initial_soc_offset, estimators=args.estimators,
                       reserve_pct=args.reserve_pct, params_file=args.params)  # fmt: skip
    written = [str(p) for p in res.write(args.out)] if args.out else []
    if args.json:
        print_json({**res.as_dict(), "written": written})
        return 0
    print("\n".join(res.lines()))
    for w in written:
        print(f"wrote {w}")
    return 0
