"""Time per update of the battery EKF: the Python BatteryEKF against its C port (issue 19,
Build 6: energympc/solvers/ems_ekf.c), on the same seeded simulated draw
(energympc.simulation.battery_draws, 10 Hz power-module samples). The C figure is the library's
own loop over the samples (no per-call ctypes cost); the ctypes figure is one call per sample.

    python benchmarks/bench_ekf.py [--seed 0] [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    from energympc.battery import BatteryParams
    from energympc.estimation import BatteryEKF
    from energympc.simulation.battery_draws import battery_draw, hover_current_a
    from energympc.solvers.ekf_c import CompiledEKF
    from energympc.vehicle.parameters import load_params

    p = load_params()
    bp = BatteryParams.from_params(p)
    d = battery_draw(a.seed, bp, hover_current_a(p))
    s = d.samples[["t_s", "voltage_v", "current_a"]]
    rows = list(s.itertuples(index=False))
    soc0 = d.initial_soc_guess_pct

    def best(run) -> float:
        times = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            run()
            times.append(time.perf_counter() - t0)
        return min(times) / len(rows) * 1e6

    def python():
        f = BatteryEKF(bp, initial_soc_pct=soc0)
        for r in rows:
            f.update(*r)

    def c_ctypes():
        f = CompiledEKF(bp, initial_soc_pct=soc0)
        for r in rows:
            f.update(*r)

    out = {
        "samples": len(rows),
        "python_us_per_update": best(python),
        "c_ctypes_us_per_update": best(c_ctypes),
        "c_us_per_update": best(
            lambda: CompiledEKF(bp, initial_soc_pct=soc0).run_many(*(s[c] for c in s.columns))
        ),
    }
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            print(f"{k:24s} {v:.3f}" if isinstance(v, float) else f"{k:24s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
