"""The achievable optimum of a manoeuvre: the open-loop minimum terminal energy (IPOPT on the
16-state model, perfect knowledge, several starts), beside the hover energy and the convex lower
bound. See ``energympc.studies.optimum``.
"""

from __future__ import annotations

from ._common import add_initial_soc_argument, positive_int, print_json, with_initial_soc

HELP = "open-loop minimum-energy trajectory of a manoeuvre (IPOPT), hover energy and lower bound"


def add_arguments(p) -> None:
    p.add_argument("--manoeuvre", required=True, metavar="ID", help="manoeuvre id")
    p.add_argument("--manoeuvres", metavar="FILE", help="manoeuvre library YAML (default: shipped)")
    p.add_argument("--params", metavar="FILE", help="vehicle parameters YAML (default: shipped)")
    p.add_argument("--nodes", type=positive_int, default=25,
                   help="intervals over the manoeuvre (default 25)")  # fmt: skip
    add_initial_soc_argument(p)
    p.add_argument("--no-bound", action="store_true", help="skip the convex lower bound")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args) -> int:
    from ..errors import InputError
    from ..simulation.manoeuvres import get_manoeuvre
    from ..studies.comparisons import manoeuvre_optimum
    from ..vehicle.parameters import load_params

    if not 2 <= args.nodes <= 1000:  # (an IPOPT NLP of more intervals would not fit anyway)
        raise InputError(f"--nodes: expected an integer in [2, 1000], got {args.nodes}")
    params = with_initial_soc(load_params(args.params), args.initial_soc)
    man = get_manoeuvre(args.manoeuvre, args.manoeuvres)
    out = manoeuvre_optimum(man, params, nodes=args.nodes, bound=not args.no_bound)
    soc = out["initial_soc_pct"]
    if args.json:
        print_json(out)
        return 0
    print(f"{man.id}: {man.duration_s:g} s from {soc:g} % SOC, {out['nodes']} intervals")
    if out["energy_wh"] is None:
        print(f"  no feasible trajectory: {out['reason']}")
    else:
        print(
            f"  open-loop optimum {out['energy_wh']:.5f} Wh ({out['energy_wh_above_hover']:+.5f}"
            f" above hover {out['hover_energy_wh']:.5f} Wh), best start {out['best_start']}, "
            f"min cell {out['min_cell_voltage_v']:.3f} V, peak {out['peak_current_a']:.1f} A"
        )
    for r in out["starts"]:
        print(f"    start {r['start']:14s} {r['status']:22s} {r['energy_wh']:.5f} Wh "
              f"({r['iterations']} it)")  # fmt: skip
    if "bound_energy_wh" in out:
        print(
            f"  lower bound {out['bound_energy_wh']:.5f} Wh "
            f"({out['bound_energy_wh_above_hover']:+.5f} above hover)"
        )
    return 0
