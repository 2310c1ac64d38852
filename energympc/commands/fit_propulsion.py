"""Fit thrust and electrical power against throttle and supply voltage from thrust-stand exports
(Tyto Robotics / RCbenchmark CSV that log the voltage).

dF_eff = dF (V / V_ref)^gamma; T = c2 dF_eff^2 + c1 dF_eff + c0 (report eq. 7 at V = V_ref);
P = polynomial of order 2-3 in dF_eff. Several FILEs (sessions of the same motor and propeller)
are pooled. --predict OTHER predicts another export of the same motor and propeller at another
supply voltage, over the points where the fit does not extrapolate.
"""

from __future__ import annotations

NAME = "fit-propulsion"
HELP = "fit thrust and power vs throttle and supply voltage (Tyto/RCbenchmark exports)"


def add_arguments(p):
    p.add_argument("file", nargs="+", metavar="FILE", help="bench export(s) of one motor/prop")
    p.add_argument(
        "--predict",
        action="append",
        metavar="OTHER",
        help="export of the same motor and propeller at another supply voltage to predict",
    )
    p.add_argument(
        "--power-order",
        type=int,
        choices=(2, 3),
        help="order of P(dF_eff) (default: 3 if it lowers the power RMSE by > 0.2 %%, else 2)",
    )
    p.add_argument(
        "--gamma",
        type=float,
        metavar="G",
        help="fix the voltage exponent (default: fitted when the voltage varies "
        "independently of the throttle, else 1)",
    )
    p.add_argument(
        "--esc-range",
        nargs=2,
        type=float,
        metavar=("LO_US", "HI_US"),
        default=(1000.0, 2000.0),
        help="ESC pulse of dF = 0 and 1 (default 1000 2000)",
    )
    p.add_argument(
        "--params",
        metavar="FILE",
        help="parameter file to update (created from the shipped tvc2.yaml if absent): "
        "thrust_n (eq. 7), propulsion.v_ref_v / voltage_exponent and battery.current_a.a and "
        ".throttle_range. Only meaningful when the bench unit is the vehicle's propulsion unit",
    )
    p.add_argument("--out", metavar="DIR", help="write fit_propulsion.json and .png")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args) -> int:
    from ..errors import InputError
    from ..identification.paramfile import base_params, updated, write_params
    from ..identification.propulsion_fit import (
        fit_propulsion,
        params_updates,
        predict_other,
        propulsion_lines,
        write_propulsion_report,
    )
    from ._common import check_input_files, print_json

    if args.esc_range[1] <= args.esc_range[0]:
        raise InputError(f"--esc-range: expected LO < HI, got {args.esc_range}")
    from ..io.atomic import final_paths, staged_folder
    from ..report.outputs import check_output_dir, check_output_file

    if args.out:  # outputs checked before the fit runs (nothing created by the check)
        check_output_dir(args.out, "--out")
    if args.params:
        check_output_file(args.params, "--params")
    if args.gamma is not None and not (0.0 < args.gamma < 10.0):
        raise InputError(f"--gamma: expected 0 < G < 10, got {args.gamma:g}")
    check_input_files(args.file, "FILE")
    check_input_files(args.predict, "--predict")
    fit = fit_propulsion(
        args.file,
        power_order=args.power_order,
        gamma=args.gamma,
        esc_range_us=tuple(args.esc_range),
    )
    if args.predict:
        predict_other(fit, args.predict, tuple(args.esc_range))
    new = None
    if args.params:
        base, _ = base_params(args.params)
        new = updated(base, params_updates(fit), args.params)  # validated before writing
    written = []
    if args.out:
        with staged_folder(args.out) as tmp:  # the report all or none
            paths = write_propulsion_report(fit, tmp)
        written += [str(p) for p in final_paths(paths, tmp, args.out)]
    if new is not None:
        written.append(str(write_params(new, args.params, "energympc fit-propulsion")))
    if args.json:
        print_json({**fit.as_dict(), "written": written})
    else:
        print("\n".join(propulsion_lines(fit)))
        for w in written:
            print(f"wrote {w}")
    return 0
