"""Lower bound on the battery any controller can use for a manoeuvre (convex relaxation, SOCP).

Translational point mass from the manoeuvre's start to its target in its duration, thrust limits
of eq. 7, a tilt cone, drag allowance, and a convex under-estimator of the current (or power)
curve of thrust; lossless convexification (Acikmese & Ploen 2007) makes it a second-order cone
program solved with cvxpy (Clarabel). See ``energympc.studies.bound``.
"""

from __future__ import annotations

from ._common import (
    add_initial_soc_argument,
    nonneg_float,
    positive_float,
    print_json,
    with_initial_soc,
)

HELP = "lower bound on battery use of a manoeuvre (cvxpy SOCP relaxation)"


def add_arguments(p) -> None:
    p.add_argument("--manoeuvre", required=True, metavar="ID", help="manoeuvre id")
    p.add_argument("--manoeuvres", metavar="FILE", help="manoeuvre library YAML (default: shipped)")
    p.add_argument("--params", metavar="FILE", help="vehicle parameters YAML (default: shipped)")
    p.add_argument("--tilt-max-deg", type=positive_float, default=60.0,
                   help="thrust tilt cone half-angle [deg] (default 60)")  # fmt: skip
    p.add_argument("--v-cap", type=positive_float, default=4.0,
                   help="speed cap [m/s] of the flights the bound covers (default 4)")  # fmt: skip
    p.add_argument("--end-speed", type=nonneg_float, default=0.2,
                   help="largest final speed [m/s] counted as at rest (default 0.2)")  # fmt: skip
    p.add_argument(
        "--vz-cap",
        type=positive_float,
        default=1.0,
        help="vertical speed cap [m/s] of the flights the bound covers (default 1)",
    )
    p.add_argument(
        "--end-vz",
        type=nonneg_float,
        default=0.05,
        help="largest final vertical speed [m/s] counted as at rest (default 0.05)",
    )
    add_initial_soc_argument(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args) -> int:
    from ..simulation.manoeuvres import get_manoeuvre
    from ..studies.bound import problem_for_manoeuvre, solve_bound
    from ..vehicle.parameters import load_params

    params = with_initial_soc(load_params(args.params), args.initial_soc)
    man = get_manoeuvre(args.manoeuvre, args.manoeuvres)
    out = {"manoeuvre": man.id, "duration_s": man.duration_s}
    out.update(
        solve_bound(
            problem_for_manoeuvre(man, params),
            params,
            tilt_max_deg=args.tilt_max_deg,
            v_cap_mps=args.v_cap,
            end_speed_mps=args.end_speed,
            vz_cap_mps=args.vz_cap,
            end_vz_mps=args.end_vz,
        )  # fmt: skip
    )
    if args.json:
        print_json(out)
        return 0
    print(f"{man.id}: {man.duration_s:g} s, lower bound on battery use (convex relaxation)")
    print(
        f"  charge  {out['charge_mah']:8.3f} mAh   (hover alone "
        f"{out['hover_charge_mah']:.3f} mAh, above hover {out['charge_mah_above_hover']:+.3f})"
    )
    print(f"  SOC     {out['soc_used_pct']:8.4f} %")
    print(
        f"  energy  {out['energy_wh']:8.4f} Wh    (hover alone "
        f"{out['hover_energy_wh']:.4f} Wh, above hover {out['energy_wh_above_hover']:+.4f})"
    )
    print(
        f"  {out['nodes']} nodes of {out['dt_s'] * 1e3:.0f} ms; drag allowance "
        f"{out['drag_allowance_n']:.3f} N; tilt cone active: {out['charge_mah_tilt_active']}"
    )
    hf = out["hover_floor"]
    if not hf["at_least_hover"]:
        print(f"  below the hover energy by {-hf['bound_minus_hover_wh']:.4f} Wh: {hf['reason']}")
    return 0
