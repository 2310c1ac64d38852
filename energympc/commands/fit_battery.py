"""Fit the pack's Thevenin model (R0, one or two RC pairs, OCV) to a pulse test, a discharge test
or a flight log (issue 9).

FILE: a PX4 ULog (.ulg, topic battery_status), an ArduPilot DataFlash log (.bin/.log, BAT or CURR),
a MAVLink .tlog or live URL (udpin:0.0.0.0:14550, energympc/io/mavlink.py) or a CSV with
columns t_s, current_a, voltage_v (current positive on discharge). The initial SOC
comes from a rest period through the prior OCV curve (the --params file's, else the shipped
pack's), then coulomb counting; without a rest it is fitted. --validate-fraction F fits on the
first 1-F of the log and predicts the voltage of the rest from its current. Cells and capacity
left out come from the log's parameters (said in the output, JSON "from_log"); --rc and --method
left out are chosen by validation inside the fitting part
(energympc/identification/battery_options.py).
"""

from __future__ import annotations

NAME = "fit-battery"
HELP = "fit R0, RC pairs and the OCV of the pack from a battery log (pulse, discharge, flight)"


def add_arguments(p):
    from ._common import finite_float, positive_int

    p.add_argument("file", metavar="FILE", help="battery log (.ulg, .bin, .log, .tlog, .csv) or a "
                   "live MAVLink URL (udpin:0.0.0.0:14550[?duration_s=60&samples=N])")  # fmt: skip
    p.add_argument(
        "--cells",
        type=positive_int,
        metavar="N",
        help="cells in series (default: the log's, e.g. PX4 BAT1_N_CELLS)",
    )
    p.add_argument(
        "--parallel", type=positive_int, default=1, metavar="P", help="cells in parallel (1)"
    )
    p.add_argument(
        "--capacity-ah",
        type=finite_float,
        metavar="Q",
        help="capacity of one cell string [Ah] (default: the log's BATT_CAPACITY / BAT1_CAPACITY, "
        "else the --params file's, else fitted)",
    )
    p.add_argument(
        "--fit-capacity",
        action="store_true",
        help="also fit the capacity (aged pack, current-sensor gain): the OCV keeps the "
        "prior's shape with an offset",
    )
    p.add_argument(
        "--rc",
        choices=("1", "2", "auto"),
        default="auto",
        help="number of RC pairs (default auto: chosen with --method by validation inside the "
        "fitting part)",
    )
    p.add_argument(
        "--method",
        choices=("knots", "map", "auto"),
        default="auto",
        help="knots: free OCV knots over the fitted band, initial SOC from the first rest; "
        "map: the prior OCV mapped affinely, initial SOC, capacity, initial RC state and "
        "current-voltage delay fitted with priors (energympc/identification/battery_map.py); "
        "auto (default): chosen by validation inside the fitting part (the simplest within one "
        "standard error of the best; energympc/identification/battery_options.py)",
    )
    p.add_argument(
        "--validate-fraction",
        type=finite_float,
        metavar="F",
        help="fit on the first 1-F of the log, predict the rest (0 < F < 1)",
    )
    p.add_argument("--out", metavar="DIR", help="write fit_battery.json and fit_battery.png")
    p.add_argument(
        "--params",
        metavar="FILE",
        help="parameter file whose battery keys to update with the fit (created from the "
        "shipped tvc2.yaml if absent); its OCV table is the prior",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args) -> int:
    from ..battery import BatteryParams
    from ..errors import InputError
    from ..identification.battery_input import read_log
    from ..identification.battery_options import fit_with_defaults
    from ..identification.battery_report import battery_lines, params_updates, write_battery_report
    from ..identification.paramfile import base_params, updated, write_params
    from ..io.atomic import final_paths, staged_folder
    from ..report.outputs import check_output_dir, check_output_file
    from ._common import print_json

    if args.capacity_ah is not None and args.capacity_ah <= 0:
        raise InputError(f"--capacity-ah: expected a capacity > 0 Ah, got {args.capacity_ah:g}")
    if args.out:  # outputs checked before the fit runs (nothing created by the check)
        check_output_dir(args.out, "--out")
    if args.params:
        check_output_file(args.params, "--params")
    base, exists = base_params(args.params)
    prior = BatteryParams.from_params(base) if exists else BatteryParams.default()
    df = read_log(args.file)
    fit = fit_with_defaults(
        df,
        cells=args.cells,
        n_parallel=args.parallel,
        capacity_ah=args.capacity_ah,
        n_rc=None if args.rc == "auto" else int(args.rc),
        method=None if args.method == "auto" else args.method,
        validate_fraction=args.validate_fraction,
        prior=prior,
        params_file=args.params if exists else None,
        source=str(args.file),
        fit_capacity=args.fit_capacity,
    )
    new = None
    if args.params:
        if exists and int(prior.n_series) != fit.n_series:
            fit.warnings.append(
                f"--cells {fit.n_series} differs from {args.params} ({prior.n_series} cells): "
                "only the per-cell R0, RC and OCV keys are written"
            )
        # only the keys this fit identified: per-cell R0, the RC pairs, the OCV table
        fitted = prior.replace(
            r0_ohm=fit.r0_ohm, rc=tuple(fit.rc), ocv_cell_v=fit.params.ocv_cell_v
        )
        ups = params_updates(prior, fitted)
        ups["battery.source"] = f"energympc fit-battery {args.file}"
        new = updated(base, ups, args.params)
    written = []
    if args.out:
        with staged_folder(args.out) as tmp:  # the report all or none
            paths = write_battery_report(fit, tmp)
        written += [str(p) for p in final_paths(paths, tmp, args.out)]
    if new is not None:
        written.append(str(write_params(new, args.params, "energympc fit-battery")))
    if args.json:
        print_json({**fit.as_dict(), "written": written})
    else:
        print("\n".join(battery_lines(fit)))
        for w in written:
            print(f"wrote {w}")
    return 0
