"""The supervisor's cost model of a step's computation time (issue 18, build item 4), measured.

``SupervisorConfig`` models the NMPC's step as t_ms = base + per_sqp_iteration x iterations +
per_qp_iteration x qp_iterations, plus the supervisor's own work and the PID's step. This script
measures the process CPU time of:

- the supervised embedded RTI on four manoeuvres (energy weight 0 and 0.3): one SQP iteration a
  step, a few QP iterations, so it gives base + per_sqp_iteration and the QP slope;
- cold starts of the NMPC from perturbed states (tens of SQP iterations): the SQP slope;
- the supervisor's own work (``info["supervisor_ms"]``) and the cascaded PID's step,

and prints the constants it fits beside the ones in ``SupervisorConfig``. Run it on a quiet
machine (it prints the load): CPU time is not immune to load on a shared VM (at load ~7 the
RTI step's CPU time doubled, and the QP slope drowned in the noise).

    python benchmarks/bench_compute_model.py [--cold 40] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

MANOEUVRES = ("relocate_2m", "relocate_2m_wind", "pitch_recovery", "climb_1m")


class _Recorder:
    """Wraps the NMPC: keeps the info of every step (the supervisor passes only some of it)."""

    def __init__(self, inner):
        self.inner, self.log = inner, []

    def __getattr__(self, name):
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reset(self, x0, t0=0.0):
        self.inner.reset(x0, t0)

    def step(self, t, x, reference):
        u, info = self.inner.step(t, x, reference)
        self.log.append(info)
        return u, info


def rti_steps(params, constraints) -> tuple[np.ndarray, list[float]]:
    """(rows iterations, qp_iterations, cpu_ms of the NMPC's timed steps, supervisor_ms)."""
    from energympc.simulation import simulate
    from energympc.simulation.manoeuvres import get_manoeuvre
    from energympc.supervisor.build import build_supervised_nmpc

    rows, own = [], []
    for mid in MANOEUVRES:
        man = get_manoeuvre(mid)
        for w in (0.0, 0.3):
            recs = []

            def wrap(nmpc, recs=recs):
                recs.append(_Recorder(nmpc))
                return recs[-1]

            ctrl = build_supervised_nmpc(params, constraints, man.reference(), man.x0(params),
                                         w_energy=w, wrap=wrap)  # fmt: skip
            res = simulate(ctrl, man.reference(), man.duration_s, params, x0=man.x0(params),
                           wind=man.wind_model())  # fmt: skip
            for info in recs[0].log[1:]:  # the first: the untimed pre-flight solve
                rows.append((info.get("iterations"), info.get("qp_iterations"), info["cpu_ms"]))
            own += [s["supervisor_ms"] for s in res.steps[1:]]
    return np.asarray(rows, float), own


def cold_starts(params, constraints, n: int) -> np.ndarray:
    """Rows (iterations, qp_iterations, cpu_ms) of ``n`` cold starts a manoeuvre, from states
    perturbed by 0.3 m and 0.3 m/s (seeded), at random times of the manoeuvre."""
    from energympc.simulation.manoeuvres import get_manoeuvre
    from energympc.supervisor.build import build_supervised_nmpc

    rng = np.random.default_rng(1)
    rows = []
    for mid in MANOEUVRES:
        man = get_manoeuvre(mid)
        nmpc = build_supervised_nmpc(params, constraints, man.reference(), man.x0(params),
                                     w_energy=0.3, supervised=False)  # fmt: skip
        nmpc = getattr(nmpc, "inner", nmpc)  # without the delay compensation
        for _ in range(n):
            x = man.x0(params).copy()
            x[:6] += rng.normal(0.0, 0.3, 6)
            t = float(rng.uniform(0.0, man.duration_s))
            nmpc.reset(x, t)
            _, info = nmpc.step(t, x, man.reference())
            rows.append((info.get("iterations"), info.get("qp_iterations"), info["cpu_ms"]))
    return np.asarray(rows, float)


def pid_step_ms(params, constraints, n: int = 2000) -> float:
    """Mean CPU time [ms] of the cascaded PID's step (hovering at the relocation's start)."""
    from energympc.control.pid import CascadedPID
    from energympc.simulation.manoeuvres import get_manoeuvre

    man = get_manoeuvre("relocate_2m")
    pid, x, ref = CascadedPID(params, constraints), man.x0(params), man.reference()
    pid.reset(x, 0.0)
    t0 = time.process_time()
    for k in range(n):
        pid.step(0.02 * k, x, ref)
    return (time.process_time() - t0) * 1e3 / n


def fit(rti: np.ndarray, cold: np.ndarray) -> dict:
    """The constants: the QP slope and base + SQP iteration from the RTI steps (least squares
    on the 90 % nearest the first fit: preemption makes a few steps slow), the SQP slope from
    the cold starts' medians given the QP slope."""
    rti = rti[np.all(np.isfinite(rti), axis=1)]
    cold = cold[np.all(np.isfinite(cold), axis=1) & (cold[:, 0] > 1)]
    A = np.column_stack([np.ones(len(rti)), rti[:, 1]])
    coef = np.linalg.lstsq(A, rti[:, 2], rcond=None)[0]
    r = np.abs(rti[:, 2] - A @ coef)
    keep = r <= np.percentile(r, 90)
    one_iteration_ms, per_qp = np.linalg.lstsq(A[keep], rti[keep, 2], rcond=None)[0]
    it, qp, ms = (float(np.median(cold[:, i])) for i in range(3))
    per_sqp = (ms - per_qp * qp - one_iteration_ms) / (it - 1.0)
    return {"compute_base_ms": float(one_iteration_ms - per_sqp),
            "compute_per_sqp_iteration_ms": float(per_sqp),
            "compute_per_qp_iteration_ms": float(per_qp),
            "rti_steps": len(rti), "rti_median_ms": float(np.median(rti[:, 2])),
            "cold_starts": len(cold), "cold_median_iterations": it,
            "cold_median_qp_iterations": qp, "cold_median_ms": ms}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cold", type=int, default=40, help="cold starts per manoeuvre (40)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    from energympc.supervisor import SupervisorConfig
    from energympc.vehicle.parameters import load_constraints, load_params

    params, constraints = load_params(), load_constraints()
    rti, own = rti_steps(params, constraints)
    out = fit(rti, cold_starts(params, constraints, args.cold))
    out.update(compute_supervisor_ms=float(np.median(own)),
               compute_fallback_ms=pid_step_ms(params, constraints),
               load_average_1min=os.getloadavg()[0])  # fmt: skip
    cfg = SupervisorConfig()
    if args.json:
        print(json.dumps(out, indent=2))
        return
    for k, v in out.items():
        now = getattr(cfg, k, None)
        print(f"{k:32s} {v:10.4g}" + (f"   (SupervisorConfig: {now:g})" if now is not None else ""))


if __name__ == "__main__":
    main()
