"""Identify model coefficients from bench recordings (report 2.2) described by experiment YAMLs.

Each EXPERIMENT names its recording(s), the kind (thrust, diff_torque, vectoring, gimbal, inertia,
delay, bias, current) and the column/topic mapping; see identification/experiments/*.yaml. All
experiments are processed before anything is written: on bad input nothing is written.
"""

from __future__ import annotations

HELP = "fit thrust / torque / vectoring / gimbal / inertia / delay from bench experiments"


def add_arguments(p):
    p.add_argument("experiments", nargs="+", metavar="EXPERIMENT", help="experiment YAML(s)")
    p.add_argument(
        "--params",
        metavar="FILE",
        help="parameter file to update (created from the shipped tvc2.yaml if absent)",
    )
    p.add_argument("--base", metavar="FILE", default=None,
                   help="parameters used by the pipeline (mass, g, biases); default: --params "
                        "if it exists, else the shipped tvc2.yaml")  # fmt: skip
    p.add_argument("--out", metavar="DIR", help="write a report (txt, json, png) per experiment")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args) -> int:
    from ..identification.paramfile import base_params, updated, write_params
    from ..identification.pipeline import identify
    from ..identification.report import summary_lines, write_report
    from ..io.atomic import final_paths, staged_folder
    from ..report.outputs import check_output_dir, check_output_file
    from ..vehicle.parameters import load_params
    from ._common import print_json

    if args.out:
        check_output_dir(args.out, "--out")
    if args.params:
        check_output_file(args.params, "--params")
    if args.base:
        base = load_params(args.base)
    else:
        base, _ = base_params(args.params)
    results = [identify(e, base) for e in args.experiments]  # raises before any write
    merged, owner, notes = {}, {}, []
    for r in results:
        for k, v in r.updates.items():
            if k in merged and k in owner:
                notes.append(f"{k}: {owner[k]} overridden by {r.source}")
            merged[k] = v
            owner[k] = r.source
    new = None
    if args.params:
        target_base, _ = base_params(args.params)
        new = updated(target_base, merged, args.params)  # validated before writing
    written = []
    if args.out:
        stems = {}
        with staged_folder(args.out) as tmp:  # every experiment's report or none
            for r in results:
                from pathlib import Path

                stem = Path(r.source).stem
                stems[stem] = stems.get(stem, 0) + 1
                stem = stem if stems[stem] == 1 else f"{stem}_{stems[stem]}"
                written += [str(p) for p in final_paths(write_report(r, tmp, stem), tmp, args.out)]
    if new is not None:
        written.append(str(write_params(new, args.params, "energympc identify")))
    if args.json:
        print_json({"experiments": [r.as_dict() for r in results], "updates": merged,
                    "overridden": notes, "written": written})  # fmt: skip
    else:
        for r in results:
            print("\n".join(summary_lines(r)))
        for n in notes:
            print(f"note: {n}")
        for w in written:
            print(f"wrote {w}")
    return 0
