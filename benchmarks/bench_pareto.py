"""Wall time of a Pareto front (issue 5 item 2): 15 closed-loop runs of a 5 s manoeuvre on the
embedded energy-aware NMPC, plus the anchors, on a process pool of ``--workers`` (2 = the target
machine). Each study starts from an empty result store (no resume); the solver library comes from
the codegen cache, as it does for a user after the first run (``--cold`` points
``$ENERGYMPC_CACHE`` at an empty temporary folder first, so that the C build is included; the
user's cache is not touched).

    python benchmarks/bench_pareto.py [--manoeuvre relocate_2m] [--points 15] [--workers 2]
        [--serial] [--figure DIR] [--json]

``--serial`` also runs the same study in one process, for the pool's speed-up in the same run.
``--figure DIR`` writes the front's CSV/PNG/markdown there (the README figure).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time


def _study(manoeuvre, points, executor, workers):
    from energympc.studies.spec import StudySpec
    from energympc.studies.sweep import run_study

    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        df, summary = run_study(StudySpec(manoeuvre, points=points), executor=executor,
                                workers=workers, out=out, progress=False)  # fmt: skip
        wall = time.perf_counter() - t0
    return df, summary, wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--manoeuvre", default="relocate_2m")
    ap.add_argument("--points", type=int, default=15)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--serial", action="store_true", help="also run it serially")
    ap.add_argument("--cold", action="store_true", help="include the C build (empty cache)")
    ap.add_argument("--figure", metavar="DIR", help="write CSV/PNG/markdown of the front here")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    cold_dir = None
    if a.cold:
        cold_dir = tempfile.mkdtemp(prefix="energympc-cold-")
        os.environ["ENERGYMPC_CACHE"] = cold_dir
    t_import = time.perf_counter()
    from energympc.studies.point import solver_name

    t_import = time.perf_counter() - t_import
    df, summary, wall = _study(a.manoeuvre, a.points, "local", a.workers)
    n_runs = len(df) + sum(1 for k in summary["anchors"] if k != "tracking_only")
    res = {
        "manoeuvre": a.manoeuvre,
        "points": a.points,
        "workers": a.workers,
        "cpu_count": os.cpu_count(),
        "solver": None,
        "wall_s": wall,
        "target_s": 30.0,
        "closed_loop_runs": int(summary.get("n_runs_total", n_runs)),
        "n_pareto": summary["n_pareto"],
        "saving_pct_at_10pct_tracking": summary["saving_pct_at_10pct_tracking"],
        "run_solve_ms_median": float(df["solve_ms_median"].median()),
        "run_solve_ms_p99_max": float(df["solve_ms_p99"].max()),
        "import_s": t_import,
    }
    from energympc.studies.spec import StudySpec

    res["solver"] = solver_name(StudySpec(a.manoeuvre))
    res["cold_cache"] = bool(a.cold)
    if cold_dir:
        shutil.rmtree(cold_dir, ignore_errors=True)
    if a.serial:
        _, _, wall_serial = _study(a.manoeuvre, a.points, "serial", 1)
        res["serial_wall_s"] = wall_serial
        res["pool_speedup"] = wall_serial / wall
    if a.figure:
        from energympc.studies.report import write_outputs

        summary["solver"] = res["solver"]
        res["files"] = write_outputs(a.figure, df, summary, summary["measure"])
    if a.json:
        json.dump(res, sys.stdout, indent=2)
        print()
        return 0
    print(f"Pareto front of {a.manoeuvre}: {a.points} points on {a.workers} workers "
          f"({res['solver']}, {res['cpu_count']} CPUs)")  # fmt: skip
    print(f"  wall                      {wall:7.1f} s   (target <= 30 s)")
    if a.serial:
        print(f"  serial wall               {res['serial_wall_s']:7.1f} s   "
              f"(pool speed-up {res['pool_speedup']:.2f}x)")  # fmt: skip
    print(f"  closed-loop runs          {res['closed_loop_runs']:7d}     (sweep + anchors)")
    print(f"  non-dominated points      {res['n_pareto']:7d}")
    print(f"  solve ms median / p99max  {res['run_solve_ms_median']:7.2f} / "
          f"{res['run_solve_ms_p99_max']:.2f}")  # fmt: skip
    print(f"  saved at <=10% tracking   {res['saving_pct_at_10pct_tracking']:7.2f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
