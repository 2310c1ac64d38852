"""Fit the pack current against throttle (report 6.1) so that the SOC state uses a measured curve.

FILE is a Tyto Robotics / RCbenchmark CSV export (detected, no options needed), a generic CSV
(with --map; --no-header --map NAME=INDEX[:UNIT] for header-less text), a flight log (PX4 ULog
.ulg: battery_status against actuator_motors/actuator_outputs; ArduPilot DataFlash .bin/.log:
BAT/CURR against the RCOU motor channels or CTUN) or an experiment YAML of kind 'current' (any
recording format, e.g. ROS bags). What the reader skipped or assumed (blank commands, DShot,
sweeps, tare, a supply current limit, the motor channels) is listed in the warnings. The fit is
a constrained least squares (cvxpy): current non-negative and non-decreasing over the measured
throttle range.
"""

from __future__ import annotations

import argparse

NAME = "fit-current"
HELP = "fit current vs throttle (poly order 1-3 or momentum theory) and update battery.current_a"


def _mapping(items):
    out = {}
    for it in items or []:
        if "=" not in it:
            raise argparse.ArgumentTypeError(f"--map expects CHANNEL=COLUMN[:UNIT], got {it!r}")
        ch, col = it.split("=", 1)
        col, _, unit = col.partition(":") if ":" in col else (col, "", "")
        out[ch.strip()] = {"column": col, **({"unit": unit} if unit else {})}
    return out


def add_arguments(p):
    from ._common import nonneg_float

    p.add_argument(
        "file",
        metavar="FILE",
        help="bench export or flight log (Tyto CSV, CSV, .ulg, .bin, .log, .yaml)",
    )
    p.add_argument(
        "--model",
        choices=("poly", "physics"),
        default="poly",
        help="poly: a0 + a1 dF + ... (default); physics: I0 + k T(dF)^1.5 / V",
    )
    p.add_argument(
        "--order",
        type=int,
        choices=(1, 2, 3),
        default=None,
        help="polynomial order (default: by leave-one-level-out cross-validation)",
    )
    p.add_argument(
        "--with-diff",
        action="store_true",
        help="add the a_diff dFdiff^2 term (needs a dFdiff column)",
    )
    p.add_argument(
        "--map",
        action="append",
        metavar="CH=COL[:UNIT]",
        help="generic CSV mapping, e.g. --map dF=throttle --map current_a=I:mA "
        "--map t_s=time:ms (dF from a pulse: --map dF=pwm:esc_us)",
    )
    p.add_argument(
        "--esc-range",
        nargs=2,
        type=float,
        metavar=("LO_US", "HI_US"),
        default=None,
        help="ESC pulse of dF = 0 and 1 (default 1000 2000; DataFlash: MOT_PWM_MIN/MAX)",
    )
    p.add_argument(
        "--esc-protocol",
        choices=("auto", "pwm", "dshot"),
        default="auto",
        help="ESC command column: PWM pulses [us] or DShot values 0-2047 (default: detected)",
    )
    p.add_argument(
        "--no-header",
        action="store_true",
        help="the file has no header row: --map NAME=INDEX[:UNIT] with 1-based column indices",
    )
    p.add_argument(
        "--sweep",
        type=int,
        default=None,
        metavar="K",
        help="fit sweep K only (sweeps separated by blank lines; default: all)",
    )
    p.add_argument(
        "--settle-s",
        type=nonneg_float,
        default=0.0,
        help="drop samples this long after each throttle change (continuous logs)",
    )
    p.add_argument(
        "--params",
        metavar="FILE",
        help="parameter file whose battery.current_a to update (created from the "
        "shipped tvc2.yaml if absent); its thrust curve feeds --model physics",
    )
    p.add_argument("--out", metavar="DIR", help="write fit_current.txt/.json/.png")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args) -> int:
    from ..errors import InputError
    from ..identification.current import fit_current
    from ..identification.paramfile import base_params, updated, write_params
    from ..identification.report import current_lines_from_dict, write_current_report
    from ..io.atomic import final_paths, staged_folder
    from ..report.outputs import check_output_dir, check_output_file
    from ._common import print_json

    try:
        columns = _mapping(args.map)
    except argparse.ArgumentTypeError as e:
        raise InputError(str(e)) from None
    if columns and ("dF" not in columns or "current_a" not in columns):
        raise InputError("--map: expected at least dF=COLUMN and current_a=COLUMN")
    if args.esc_range is not None and args.esc_range[1] <= args.esc_range[0]:
        raise InputError(f"--esc-range: expected LO < HI, got {args.esc_range}")
    if args.no_header:
        if not columns:
            raise InputError("--no-header: expected --map NAME=INDEX[:UNIT] (1-based column index)")
        from ..io.bench import parse_index_map

        parse_index_map(columns)
    if args.out:
        check_output_dir(args.out, "--out")
    if args.params:
        check_output_file(args.params, "--params")
    base, _ = base_params(args.params)
    fit = fit_current(
        args.file,
        params=base,
        model=args.model,
        order=args.order,
        with_diff=args.with_diff,
        columns=columns or None,
        esc_range_us=None if args.esc_range is None else tuple(args.esc_range),
        settle_s=args.settle_s,
        esc_protocol=args.esc_protocol,
        no_header=args.no_header,
        sweep=args.sweep,
    )
    new = None
    if args.params:
        sec = fit.battery_section()
        new = updated(base, {"battery.current_a": sec["current_a"],
                             "battery.source": sec["source"]}, args.params)  # fmt: skip
    written = []
    if args.out:
        with staged_folder(args.out) as tmp:  # the report all or none
            written += [str(p) for p in final_paths(write_current_report(fit, tmp), tmp, args.out)]
    if new is not None:
        written.append(str(write_params(new, args.params, "energympc fit-current")))
    d = fit.as_dict()
    if args.json:
        print_json({**d, "written": written})
    else:
        print("\n".join(current_lines_from_dict(d)))
        for w in written:
            print(f"wrote {w}")
    return 0
