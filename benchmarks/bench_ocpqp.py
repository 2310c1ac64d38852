"""The QP that flies (riccati.c) against Clarabel on the QPs of closed-loop flights.

The QPs are harvested as in the reference tests (energympc.validation.qp_harvest): RTI flights
of hover, relocate_2m, yaw_90 and climb_1m (SOC 100 %, and the end-of-life pack at 30 % with
its battery limits), every 5th step, and from each step its variants: as flown ("flown"), an energy
budget of 0.5x the horizon's unconstrained energy, tight voltage/current limits ("battery"),
and a ground in the plan's way. riccati.c is timed on its C call alone (ctypes, every buffer
in place, cold: no warm start), Clarabel by its own solve time (1e-12 tolerances, the
reference of the tests; its setup in Python is not counted). Medians, p90 and p99 over the
cases, and the worst difference of the two solutions (relative, as the tests measure it).

    python benchmarks/bench_ocpqp.py [--reps 20] [--json]

A cold solve starts from no active set (an RTI step starts from the shifted one: its QP time in
``energympc bench`` is the in-loop figure).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from energympc.solvers import riccati_qp as Q
from energympc.validation import qp_harvest as Hv
from energympc.validation import qp_reference as R
from energympc.vehicle.parameters import load_params

FLIGHTS = [("hover", 100.0, False, {}), ("relocate_2m", 100.0, False, {}),
           ("yaw_90", 100.0, False, {}),
           ("climb_1m", 30.0, True, {"v_min_cell_v": 3.3, "i_max_a": 60.0})]  # fmt: skip
KINDS = ("flown", "energy0.5x", "battery", "ground")


def harvest() -> list[tuple[str, Q.QP]]:
    eol = load_params("studies/packs/tvc2_end_of_life.yaml")
    out = []
    for man, soc, old, changes in FLIGHTS:
        snaps = Hv.fly(man, params=eol if old else None, soc_pct=soc, duration_s=0.6, every=5,
                       **changes)  # fmt: skip
        for sn in snaps:
            out += [(name, qp) for name, qp in Hv.variants(sn, budgets=(0.5,)) if name in KINDS]
    return out


def measure(cases, reps: int) -> dict:
    rows = {k: {"riccati_ms": [], "clarabel_ms": [], "err": []} for k in KINDS}
    for name, qp in cases:
        s = Q.solver_for(qp)
        call = s.timed_call(qp)
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            call()
            ts.append(time.perf_counter() - t0)
        ref = R.reference(qp, s)
        c = R.compare(qp, s.solve(qp), ref)
        r = rows[name]
        r["riccati_ms"].append(1e3 * float(np.median(ts)))
        r["clarabel_ms"].append(1e3 * ref.solve_s)
        r["err"].append(0.0 if c.certified else max(c.err_w, c.err_obj, c.err_slack))
    return rows


def summary(rows: dict) -> dict:
    def q(v):
        v = np.asarray(v, float)
        v = v[np.isfinite(v)]
        return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)),
                "p99": float(np.percentile(v, 99))} if v.size else None  # fmt: skip

    out = {}
    for k, r in rows.items():
        if r["riccati_ms"]:
            out[k] = {"cases": len(r["riccati_ms"]), "riccati_ms": q(r["riccati_ms"]),
                      "clarabel_ms": q(r["clarabel_ms"]),
                      "ratio_median": float(np.median(r["riccati_ms"]) /
                                            np.nanmedian(r["clarabel_ms"])),
                      "worst_difference": float(np.nanmax(r["err"]))}  # fmt: skip
    return out


def table(s: dict) -> str:
    lines = [
        "| QPs | cases | riccati.c median / p90 / p99 [ms] | Clarabel median / p90 / p99 "
        "[ms] | ratio | worst difference |",
        "|---|---|---|---|---|---|",
    ]
    for k, v in s.items():
        a, b = v["riccati_ms"], v["clarabel_ms"]
        lines.append(f"| {k} | {v['cases']} | {a['median']:.3f} / {a['p90']:.3f} / "
                     f"{a['p99']:.3f} | {b['median']:.2f} / {b['p90']:.2f} / {b['p99']:.2f} | "
                     f"{v['ratio_median']:.3f} | {v['worst_difference']:.1e} |")  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20, help="timed calls of riccati.c per QP")
    ap.add_argument("--json", action="store_true", help="print JSON instead of the table")
    a = ap.parse_args()
    if a.reps < 1:
        ap.error("--reps: expected an integer >= 1")
    s = summary(measure(harvest(), a.reps))
    load = os.getloadavg()[0]
    if a.json:
        print(json.dumps({"qps": s, "load_1min": load}, indent=2))
    else:
        print(table(s))
        print(f"\n(load average {load:.2f}; riccati.c: its C call, cold; Clarabel: its solve time)")


if __name__ == "__main__":
    main()
