"""The general OCP-QP solver (energympc/solvers/ocpqp.c) against the OCP-specific riccati.c on
the NMPC's own QP at the report's benchmark case (N = 25, RK4 x 4, 14 states, 4 inputs).

The QP is the one an RTI step solves: the controller runs a few RTI steps of the -30 deg
recovery, then the next step's linearisation (CompiledSQP.prepare at the shifted plan) is
solved by riccati.c (ems_feedback, warm-started with the shifted active set and multipliers as
in the controller) and, from the same ems_lin data, by ocpqp.c: input boxes (hard), ground
z <= z_max on nodes 1..N (hard state bounds), and, in the second case, the energy
epsilon-constraint (a soft horizon-coupling row, L1 weight rho) and the SOC reserve (a soft
bound on SOC_N), which riccati.c handles by capping their multipliers at rho. The Hessian
regularisation riccati.c adds (hess_reg on every diagonal entry) is added to H here.

Both are called through ctypes with their data already in place; times are medians over
interleaved repetitions (side by side, one process), wall and this thread's CPU time (the CPU
time is what to compare on a loaded machine). ocpqp runs cold and warm (multipliers and slacks
of the previous step's QP, primal step 0). Solutions are compared with each other and with
Clarabel on the same QP.

    PYTHONPATH=$PWD python benchmarks/bench_ocpqp.py [--reps 300]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import time

import numpy as np

from energympc.bench.case import benchmark_case
from energympc.control.nmpc import NMPCController
from energympc.ocp import BIG, NMPCConfig, soft_constraint_bounds
from energympc.solvers import ocpqp
from energympc.vehicle import model as M
from energympc.vehicle.model import NU, NX, STATE_NAMES  # noqa: E402

IZ, ISOC = STATE_NAMES.index("pd_m"), STATE_NAMES.index("soc_pct")  # riccati.c's IZ, ISOC


def ocp_qp(ctrl: NMPCController, cfg: NMPCConfig) -> ocpqp.OCPQP:
    """The QP riccati.c solves after ``prepare`` (delta form around L.w), as an OCPQP."""
    L, o = ctrl.solver.lib, ctrl.ocp
    N, nz = o.N, NX + NU
    lin = ctrl.ocp.linearization_function()
    b, A, B, g, H, dE, gN, HN, E, _ = (np.asarray(v) for v in lin(L.w, L.P))
    reg = max(cfg.hess_reg, 1e-12)
    Hs = np.array([H[:, nz * k : nz * (k + 1)] + reg * np.eye(nz) for k in range(N)])
    w = L.w
    U = np.array([w[k * nz + NX : (k + 1) * nz] for k in range(N)])
    qp = ocpqp.OCPQP(
        A=np.array([A[:, NX * k : NX * (k + 1)] for k in range(N)]),
        B=np.array([B[:, NU * k : NU * (k + 1)] for k in range(N)]),
        b=b.T.copy(), H=Hs, g=g.T.copy(), HN=HN + reg * np.eye(NX), gN=gN.ravel(),
        x0=L.x0 - w[:NX],
        idxbu=[np.arange(NU, dtype=np.int32)] * N,
        lbu=[np.asarray(cfg.u_lower) - U[k] for k in range(N)],
        ubu=[np.asarray(cfg.u_upper) - U[k] for k in range(N)],
    )  # fmt: skip
    eps, res = soft_constraint_bounds(cfg)
    idxbx = [np.zeros(0, np.int32)] + [np.array([IZ], np.int32)] * N
    lbx = [np.zeros(0)] + [np.array([-np.inf])] * N
    ubx = [np.zeros(0)] + [np.array([cfg.z_max_m - w[k * nz + IZ]]) for k in range(1, N + 1)]
    soft = []
    if res > -BIG:  # SOC_N >= reserve: a second bound on x_N
        idxbx[N] = np.array([IZ, ISOC], np.int32)
        lbx[N] = np.array([-np.inf, res - w[N * nz + ISOC]])
        ubx[N] = np.array([ubx[N][0], np.inf])
    qp.idxbx, qp.lbx, qp.ubx = idxbx, lbx, ubx
    if res > -BIG:
        soft.append(qp.row_offset(N) + 1)
    if eps < BIG:  # energy used over the horizon <= eps: one coupling row
        qp.Cc = np.concatenate([dE.T.ravel(), np.zeros(NX)])[None, :]
        qp.lc, qp.uc = np.array([-np.inf]), np.array([eps - float(np.ravel(E)[0])])
        soft.append(qp.nrows - 1)
    if soft:
        n = len(soft)
        qp.soft = np.array(soft, np.int32)
        qp.zl = qp.zu = np.full(n, cfg.slack_penalty)
        qp.Zl = qp.Zu = np.zeros(n)
    return qp


def case() -> tuple[np.ndarray, object]:
    """benchmark_case() with x0 padded to the model's NX (RC voltages 0: a pack at rest)."""
    x0, ref = benchmark_case()
    return np.concatenate([x0, np.zeros(NX - len(x0))]), ref


def run_case(cfg: NMPCConfig, reps: int, warmup_steps: int = 4) -> dict:
    x0, ref = case()
    ctrl = NMPCController(cfg, solver="embedded", mode="rti")
    t, x = 0.0, x0.copy()
    dt = 0.02
    qps = []
    for i in range(warmup_steps + 2):
        u, info = ctrl.step(t, x, ref)
        # next state: the plan's prediction at t + dt (the plant model itself, interpolated)
        T, X = info["predicted_t"], info["predicted_x"]
        t += dt
        x = np.array([np.interp(t, T, X[:, j]) for j in range(NX)])
        if i >= warmup_steps:  # the QP of the next RTI step, as EmbeddedSolver.solve sets it up
            L = ctrl.solver.lib
            ctrl._shift_active(t)
            L.set_options(cfg)
            L.act[:], L.lam[:] = ctrl._act, ctrl._lam
            np.copyto(L.P, ctrl.parameters(t, ref))
            np.copyto(L.x0, x)
            np.copyto(L.w, ctrl._shifted(t))
            L.prepare()
            qps.append((ocp_qp(ctrl, cfg), L.act.copy(), L.lam.copy()))
    L = ctrl.solver.lib
    (qp_prev, _, _), (qp, act0, lam0) = qps
    s = ocpqp.Solver(qp)
    prev = s.solve(qp_prev)  # the previous step's QP: the warm start
    data = s.pack(qp)
    lib, o = s.lib, s.opts
    keep = {k: v.copy() for k, v in s.out.items()}

    def ours(warm: bool) -> int:
        if warm:  # the previous step's multipliers and slacks; its primal step is no guess
            for k, v in keep.items():  # for this one (the plan has moved by it): start at 0
                s.out[k][:] = 0.0 if k in ("x", "u") else v
        o.warm_start = int(warm)
        return lib.ocpqp_solve(ctypes.byref(s.solver), ctypes.byref(data), ctypes.byref(o),
                               ctypes.byref(s.sol))  # fmt: skip

    def theirs() -> int:
        L.act[:], L.lam[:] = act0, lam0
        return L.feedback()

    t_r, t_c, t_w = [], [], []  # (wall, cpu) pairs
    for _ in range(reps):
        for fn, acc in ((theirs, t_r), (lambda: ours(False), t_c), (lambda: ours(True), t_w)):
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            acc.append((time.perf_counter() - t0, time.process_time() - c0))
    st_r = theirs()
    it_r = int(L.info[0])
    dw = L.dw.copy()
    st_w = ours(True)
    it_w = s.sol.iter
    st_c = ours(False)
    it_c = s.sol.iter
    res = s.solve(qp)
    z = np.concatenate([np.hstack([res.x[:-1], res.u]).ravel(), res.x[-1]])
    try:  # the dense reference of the test suite, when run from the repository
        import sys

        sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
        from test_ocpqp_reference import reference

        ref = reference(qp)
        ref_err = {"clarabel_status": ref[0],
                   "ocpqp_vs_clarabel": float(np.max(np.abs(z - ref[1]))),
                   "riccati_vs_clarabel": float(np.max(np.abs(dw - ref[1])))}  # fmt: skip
    except ImportError:
        ref_err = {}
    pairs = (("riccati", t_r), ("cold", t_c), ("warm", t_w))
    med = {k: np.median(np.array(v), axis=0) * 1e3 for k, v in pairs}
    r3 = lambda a: [round(float(x), 3) for x in a]  # noqa: E731
    return {
        "median_ms_wall_cpu_riccati": r3(med["riccati"]),
        "median_ms_wall_cpu_ocpqp_cold": r3(med["cold"]),
        "median_ms_wall_cpu_ocpqp_warm": r3(med["warm"]),
        "ratio_cold_wall_cpu": r3(med["cold"] / med["riccati"]),
        "ratio_warm_wall_cpu": r3(med["warm"] / med["riccati"]),
        "riccati_status": st_r, "riccati_iterations": it_r,
        "ocpqp_status": (st_c, st_w), "ocpqp_iterations_cold": it_c,
        "ocpqp_iterations_warm": it_w, "prev_iterations": prev.iterations,
        "max_abs_dw_difference": float(np.max(np.abs(z - dw))),
        "max_abs_dw": float(np.max(np.abs(dw))),
        "active_input_bounds": int(np.sum(act0 != 0)), "slacks": res.slacks, **ref_err,
    }  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=300)
    a = ap.parse_args(argv)
    print("load average:", os.getloadavg())
    base = NMPCConfig.from_constraints()
    cases = {"default (input boxes, ground)": base}
    # an energy budget that binds: 95 % of what the unconstrained plan uses, and a SOC reserve
    ctrl = NMPCController(base, solver="embedded", mode="rti")
    x0, ref = case()
    ctrl.step(0.0, x0, ref)
    j_track, j_energy = ctrl.plan_cost_terms(ctrl.step(0.02, x0, ref)[1], ref)
    cases["energy budget 0.95x + SOC reserve (soft)"] = base.replace(
        energy_eps=0.95 * j_energy, soc_reserve_pct=float(x0[M.ISOC]) - 0.5
    )
    for name, cfg in cases.items():
        r = run_case(cfg, a.reps)
        print(f"\n{name}")
        for k, v in r.items():
            print(f"  {k}: {v}")
    print("load average:", os.getloadavg())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
