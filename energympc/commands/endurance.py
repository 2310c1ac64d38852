"""Hover time and range at the best cruise speed from an initial SOC, to the SOC reserve or the
low-voltage cut-off, from the model; checked against a full simulated hover to the limit."""

from __future__ import annotations

from ._common import add_battery_estimate_argument, nonneg_float, positive_float, print_json

HELP = "hover time and best-speed range to the reserve or the cut-off (model + simulated check)"


def add_arguments(p) -> None:
    p.add_argument("--initial-soc", type=positive_float, default=100.0, metavar="PCT",
                   help="state of charge at take-off [%%] (default 100)")  # fmt: skip
    p.add_argument("--reserve", type=nonneg_float, default=20.0, metavar="PCT",
                   help="SOC reserve that ends the flight [%%] (default 20)")  # fmt: skip
    p.add_argument("--params", metavar="FILE", help="vehicle parameters YAML (default: shipped)")
    p.add_argument("--no-simulation", action="store_true",
                   help="skip the closed-loop hover check (faster)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_battery_estimate_argument(p)


def run(args) -> int:
    from ..studies.endurance import endurance_summary
    from ..vehicle.parameters import load_params

    params = load_params(args.params)
    soc, res = args.initial_soc, args.reserve
    out = endurance_summary(params, soc, res, simulated=not args.no_simulation,
                            battery_estimate=args.battery_estimate)  # fmt: skip
    if args.json:
        print_json(out)
        return 0
    print(f"from {soc:g} % SOC to the first of: SOC reserve {res:g} %, "
          f"loaded cell {out['v_min_cell']:g} V")  # fmt: skip
    print(f"  hover   {out['hover_time_s']:7.1f} s   (limit: {out['limit']})")
    if "simulated_hover_time_s" in out:
        rel = 100 * out["hover_time_rel_diff"]
        print(f"  simulated closed-loop hover {out['simulated_hover_time_s']:7.1f} s "
              f"({rel:+.2f} %, limit: {out['simulated_limit']})")  # fmt: skip
    if "estimated_reserve_time_s" in out:
        print(
            f"  flown on the {out['battery_estimate']} estimate: it reaches the reserve at "
            f"{out['estimated_reserve_time_s']:.1f} s ({out['reserve_decision_error_s']:+.1f} s "
            "from the true crossing)"
        )
    print(f"  range   {out['best_range_m']:7.0f} m   at {out['best_speed_mps']:g} m/s")
    return 0
