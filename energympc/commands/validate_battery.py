"""Compare energympc's Thevenin pack with PyBaMM's (pybamm.equivalent_circuit.Thevenin).

Both get the same cell parameters (OCV curve, R0, RC pairs, capacity, initial SOC) and the same
zero-order-hold current profile: 'relocation' (the simulated relocate_2m current, 5 s) and
'hover10min' (10 minutes of hover with a relocation burst every 50 s). PyBaMM runs in a venv of
its own under the user cache, created on the first run (it pins another casadi than energympc).
Target: pack terminal voltage within 2 mV and SOC within 0.05 % at every sample. Exit status 0
when the target is met, 1 when it is not, 2 on bad input or when PyBaMM cannot be set up.
"""

from __future__ import annotations

NAME = "validate-battery"
HELP = "compare the Thevenin pack with PyBaMM's on simulated current profiles"


def add_arguments(p):
    p.add_argument(
        "--against",
        choices=("pybamm",),
        required=True,
        help="the reference model (pybamm: pybamm.equivalent_circuit.Thevenin)",
    )
    p.add_argument("--params", metavar="FILE", help="vehicle parameter file (default: tvc2.yaml)")
    p.add_argument(
        "--profile",
        choices=("relocation", "hover10min", "both"),
        default="both",
        help="current profile(s) to compare (default both)",
    )
    p.add_argument(
        "--controller",
        default="pid",
        metavar="NAME",
        help="controller that flies the profiles' manoeuvres (default pid; nmpc draws the "
        "harder relocation, bursts to ~68 A)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args) -> int:
    from ..validation.pybamm_reference import PROFILES, validate_against_pybamm
    from ..vehicle.parameters import load_params
    from ._common import print_json

    params = load_params(args.params) if args.params else load_params()
    which = PROFILES if args.profile == "both" else (args.profile,)
    rep = validate_against_pybamm(params, which, args.controller)
    if args.json:
        print_json(rep)
    else:
        print(f"energympc Thevenin pack vs PyBaMM {rep['pybamm_version']} ({rep['pybamm_model']})")
        print(f"  solver {rep['pybamm_solver']}; venv {rep['venv']}")
        for name, d in rep["profiles"].items():
            pr = d["profile"]
            print(f"  {name}: {pr['description']}")
            print(f"    {pr['samples']} samples over {pr['duration_s']:g} s, "
                  f"{pr['min_current_a']:.1f}-{pr['max_current_a']:.1f} A, "
                  f"{pr['charge_ah']:.3f} Ah; pack {d['pack']}, "
                  f"SOC {d['soc_range_pct'][1]:.1f} -> {d['soc_range_pct'][0]:.1f} %")  # fmt: skip
            if d["pack_scaled"]:
                print(f"    (the {rep['pack']} holds less than this profile draws: the same "
                      f"cells, {d['pack']})")  # fmt: skip
            print(f"    max |dV| {d['max_voltage_diff_mv']:.2e} mV (pack), "
                  f"{d['max_cell_voltage_diff_mv']:.2e} mV (cell); "
                  f"max |dSOC| {d['max_soc_diff_pct']:.2e} %")  # fmt: skip
        tm = rep["timing_s"]
        made = "created" if rep["venv_created"] else "reused"
        print(f"  venv {made} in {tm['venv']:.1f} s, profiles {tm['profiles']:.1f} s, "
              f"PyBaMM run {tm['pybamm_run']:.1f} s")  # fmt: skip
        t = rep["target"]
        verdict = "within" if rep["within_target"] else "OUTSIDE"
        print(f"  max |dV| {rep['max_voltage_diff_mv']:.2e} mV, "
              f"max |dSOC| {rep['max_soc_diff_pct']:.2e} %: {verdict} the target "
              f"({t['voltage_mv']:g} mV, {t['soc_pct']:g} %)")  # fmt: skip
    return 0 if rep["within_target"] else 1
