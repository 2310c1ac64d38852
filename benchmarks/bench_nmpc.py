"""NMPC solver benchmark (report 3.1 case): the same code as ``energympc bench``.

python benchmarks/bench_nmpc.py [--json] [--quick] [--emit-c DIR]
"""

import sys

from energympc.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
