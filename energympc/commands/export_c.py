"""Write the embedded NMPC as a self-contained C99 project: the CasADi-generated model functions
(linearisation, plant step, horizon costs), the Riccati QP, the RTI loop (shift, warm start,
preparation/feedback split, setters, status codes), the documented header ``energympc_nmpc.h``,
a Makefile and ``example_closed_loop.c``, which flies the report's benchmark case (3 s recovery
from -30 deg pitch, N = 25, H = 2 s, RK4 x the configured substeps) against the exported plant
model at 200 Hz with the identified input delay and writes a CSV. Build and run:
``make -C DIR run``."""

from __future__ import annotations

HELP = "write the embedded NMPC (RTI loop, QP, model) as a C99 project with a Makefile"


def add_arguments(p):
    p.add_argument("directory", metavar="DIR", help="output folder (created)")
    p.add_argument("--params", metavar="FILE", help="vehicle parameters YAML (default: shipped)")
    p.add_argument("--constraints", metavar="FILE",
                   help="constraints YAML with the nmpc tuning (default: shipped)")  # fmt: skip


def run(args) -> int:
    from ..bench.export import export_project
    from ..report.outputs import check_output_dir
    from ..vehicle.parameters import load_constraints, load_params

    check_output_dir(args.directory, "DIR")
    params = load_params(args.params)
    constraints = load_constraints(args.constraints) if args.constraints else None
    paths = export_project(args.directory, params=params, constraints=constraints)
    for path in paths:
        print(f"wrote {path}")
    print(f"build and fly the benchmark case: make -C {args.directory} run")
    return 0
