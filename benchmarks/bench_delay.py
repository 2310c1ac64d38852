"""What input-delay compensation buys the NMPC (issue 6), measured side by side in one run.

Cases: the report's benchmark (-30 deg pitch recovery at (0, 0, -1) m, 3 s at 50 Hz, Fig. 13),
the same in the report's 5 m/s wind from 45 deg with gusts, and the 2 m relocation in that wind.
Each is flown by the embedded RTI NMPC (no supervisor, so that only the compensation differs)
on a plant with the identified 28 ms input delay (and twice that), without and with
compensation, plus on a delay-free plant as the bound of what compensation can recover. Wind
cases are the median over ``--seeds`` gust seeds.

    python benchmarks/bench_delay.py [--seeds 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np


def _run(nmpc, params, constraints, man, duration, delay_s, compensate, seed):
    from energympc.control.delay import DelayCompensated
    from energympc.simulation import simulate
    from energympc.simulation.cost import closed_loop_cost

    ctrl = nmpc
    if compensate:
        ctrl = DelayCompensated(nmpc, params, delay_s, (constraints.u_lower, constraints.u_upper))
    ref = man.reference()
    res = simulate(
        ctrl,
        ref,
        duration,
        params,
        x0=man.x0(params),
        delay_s=delay_s,
        wind=man.wind_model(),
        seed=seed,
    )
    m = res.metrics
    t = res.df["t_s"].to_numpy()
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (res.df["qx"] ** 2 + res.df["qy"] ** 2), -1, 1)))
    upright = np.nonzero(tilt > 5.0)[0]
    t_up = float(t[upright[-1] + 1]) if upright.size and upright[-1] + 1 < t.size else math.nan
    if not upright.size:
        t_up = 0.0
    return {
        "closed_loop_cost": closed_loop_cost(res.df, ref, nmpc.cfg),
        "tracking_rms_m": m["tracking_rms_m"],
        "max_position_error_m": m["max_position_error_m"],
        "attitude_rms_deg": m["attitude_rms_deg"],
        "upright_s": t_up,  # tilt below 5 deg for good
        "final_position_error_m": m["final_position_error_m"],
        "charge_used_mah": m["charge_used_mah"],
        "solve_ms_median": m["solve_ms_median"],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    from energympc.simulation.manoeuvres import get_manoeuvre
    from energympc.supervisor.build import build_nmpc
    from energympc.vehicle.parameters import load_constraints, load_params

    params, constraints = load_params(), load_constraints()
    nmpc = build_nmpc(params, constraints)
    d0 = params.input_delay_s
    cases = [
        ("benchmark (pitch -30 deg)", "pitch_recovery", 3.0, [0]),
        ("pitch -30 deg, 5 m/s wind", "pitch_recovery_wind", 5.0, list(range(args.seeds))),
        ("relocate 2 m, 5 m/s wind", "relocate_2m_wind", 5.0, list(range(args.seeds))),
    ]
    variants = [
        ("no delay (bound)", 0.0, False),
        ("28 ms, uncompensated", d0, False),
        ("28 ms, compensated", d0, True),
        ("56 ms, uncompensated", 2 * d0, False),
        ("56 ms, compensated", 2 * d0, True),
    ]
    wall = time.perf_counter()
    out = {}
    for label, mid, duration, seeds in cases:
        man = get_manoeuvre(mid)
        out[label] = {}
        for vlabel, delay, comp in variants:
            rows = [_run(nmpc, params, constraints, man, duration, delay, comp, s) for s in seeds]
            out[label][vlabel] = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    wall = time.perf_counter() - wall
    summary = {"cases": out, "wall_s": wall, "seeds": args.seeds}
    for label, res in out.items():
        u, c = res["28 ms, uncompensated"], res["28 ms, compensated"]
        summary.setdefault("gain_28ms", {})[label] = {
            "closed_loop_cost_pct": 100 * (c["closed_loop_cost"] / u["closed_loop_cost"] - 1),
            "tracking_rms_pct": 100 * (c["tracking_rms_m"] / u["tracking_rms_m"] - 1),
            "attitude_rms_pct": 100 * (c["attitude_rms_deg"] / u["attitude_rms_deg"] - 1),
        }
    if args.json:
        json.dump(summary, sys.stdout, indent=2, default=float)
        print()
        return 0
    keys = [
        "closed_loop_cost",
        "tracking_rms_m",
        "max_position_error_m",
        "attitude_rms_deg",
        "upright_s",
        "charge_used_mah",
    ]
    for label, res in out.items():
        print(f"\n{label}")
        print(f"  {'variant':24s}" + "".join(f"{k:>22s}" for k in keys))
        for vlabel, r in res.items():
            print(f"  {vlabel:24s}" + "".join(f"{r[k]:22.4f}" for k in keys))
        g = summary["gain_28ms"][label]
        print(
            f"  compensation at 28 ms: cost {g['closed_loop_cost_pct']:+.1f} %, tracking rms "
            f"{g['tracking_rms_pct']:+.1f} %, attitude rms {g['attitude_rms_pct']:+.1f} %"
        )
    print(f"\nwall {wall:.1f} s (embedded RTI NMPC, 200 Hz plant, 50 Hz control)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
