"""The C OCP-QP solver (energympc/solvers/ocpqp.c) against a dense reference: Clarabel (an
interior-point conic solver, installed with cvxpy) on the same QP written out as one sparse
matrix problem, at tight tolerances.

SYNTHETIC problems, seeded: random dynamics A = I + 0.3 G (G Gaussian), B Gaussian, stage
Hessians M M' + delta I, Gaussian gradients and initial states, and bounds drawn so that a good
part of them are active. Families (125 problems each; about 500 of the 625 are feasible, the
others have infeasible hard rows and must be reported infeasible by both solvers):
  basic         box bounds on states and inputs, general stage rows, terminal rows;
  soft          soft rows that cannot all hold (targets out of reach behind hard input bounds),
                L1 (up to 1e4) and L2 weights, some pure L1 (exact penalty), some pure L2;
  coupling      horizon-coupling rows (an "energy" sum_k c_k' z_k <= e), hard and soft;
  degenerate    duplicate and redundant active rows (a bound listed twice, a general row equal to
                a bound, a row implied by others), inputs with a zero
                Hessian block (bounded, and moved by B, so the solution stays unique);
  illcond       Hessian eigenvalues over 8 decades, badly scaled states.
The solution is unique in every family (positive-definite reduced Hessian), so the primal
solution, the slacks and the objective are compared; multipliers are not unique in the
degenerate family, so they are checked through the KKT conditions instead.

Relative error used: |a - b|_inf / max(1, |b|_inf) over the whole vector (x, u and slacks
together): relative where the solution is large, absolute (1e-7) where it is near zero.
"""

from __future__ import annotations

import clarabel
import numpy as np
import pytest
import scipy.sparse as sp

from energympc.solvers.ocpqp import OCPQP, Solver

TOL = 1e-7
FAMILIES = ("basic", "soft", "coupling", "degenerate", "illcond")
PER_FAMILY = 125


# ---- dense reference ---------------------------------------------------------------------------
def row_vectors(qp: OCPQP):
    """All flat rows as (nrows, nv) with their bounds (independent of the C code's layout)."""
    N, nx, nu = qp.N, qp.nx, qp.nu
    nz, nv = nx + nu, qp.nv
    rows, lo, hi = [], [], []
    for k in range(N + 1):
        for i, lb, ub in zip(qp.idxbx[k], qp.lbx[k], qp.ubx[k], strict=True):
            a = np.zeros(nv)
            a[k * nz + i] = 1
            rows.append(a), lo.append(lb), hi.append(ub)
        if k < N:
            for i, lb, ub in zip(qp.idxbu[k], qp.lbu[k], qp.ubu[k], strict=True):
                a = np.zeros(nv)
                a[k * nz + nx + i] = 1
                rows.append(a), lo.append(lb), hi.append(ub)
        for j in range(len(qp.C[k])):
            a = np.zeros(nv)
            a[k * nz : k * nz + nx] = qp.C[k][j]
            if k < N:
                a[k * nz + nx : (k + 1) * nz] = qp.D[k][j]
            rows.append(a), lo.append(qp.lg[k][j]), hi.append(qp.ug[k][j])
    for j in range(qp.ncpl):
        rows.append(np.asarray(qp.Cc[j], float)), lo.append(qp.lc[j]), hi.append(qp.uc[j])
    return np.array(rows).reshape(-1, nv), np.array(lo, float), np.array(hi, float)


def reference(qp: OCPQP):
    """Clarabel on the dense QP in w = [x_0, u_0, ..., x_N, sl, su]: (w, sl, su, objective)."""
    N, nx, nu = qp.N, qp.nx, qp.nu
    nz, nv = nx + nu, qp.nv
    R, lo, hi = row_vectors(qp)
    soft = np.zeros(0, int) if qp.soft is None else np.asarray(qp.soft, int)
    ns = len(soft)
    n = nv + 2 * ns
    Pd = np.zeros((n, n))
    q = np.zeros(n)
    for k in range(N):
        Pd[k * nz : (k + 1) * nz, k * nz : (k + 1) * nz] = qp.H[k]
        q[k * nz : (k + 1) * nz] = qp.g[k]
    Pd[N * nz : nv, N * nz : nv] = qp.HN
    q[N * nz : nv] = qp.gN
    if ns:
        Pd[nv + np.arange(ns), nv + np.arange(ns)] = qp.Zl
        Pd[nv + ns + np.arange(ns), nv + ns + np.arange(ns)] = qp.Zu
        q[nv : nv + ns], q[nv + ns :] = qp.zl, qp.zu
    Aeq, beq = [], []
    for i in range(nx):
        a = np.zeros(n)
        a[i] = 1
        Aeq.append(a), beq.append(qp.x0[i])
    for k in range(N):
        for i in range(nx):
            a = np.zeros(n)
            a[(k + 1) * nz + i] = 1
            a[k * nz : k * nz + nx] = -qp.A[k][i]
            a[k * nz + nx : (k + 1) * nz] = -qp.B[k][i]
            Aeq.append(a), beq.append(qp.b[k][i])
    Ain, bin_ = [], []
    srow = {int(r): j for j, r in enumerate(soft)}
    for r in range(len(lo)):
        for side, bound in ((0, lo[r]), (1, hi[r])):
            if not np.isfinite(bound):
                if r in srow:  # absent side of a soft row: its slack is 0
                    a = np.zeros(n)
                    a[nv + side * ns + srow[r]] = 1
                    Aeq.append(a), beq.append(0.0)
                continue
            a = np.zeros(n)
            a[:nv] = -R[r] if side == 0 else R[r]  # row >= lo  <=>  -row <= -lo
            if r in srow:
                a[nv + side * ns + srow[r]] = -1
            Ain.append(a), bin_.append(-bound if side == 0 else bound)
    for j in range(2 * ns):
        # sl, su >= 0; for a pure L2 side (zl = 0 < Zl) that bound is redundant (the optimal
        # slack max(0, lo - row) minimises 1/2 Zl s^2 over s >= lo - row anyway) and is left out
        # of the reference as it is of the solver: kept, a satisfied soft row has s = 0 with a
        # zero multiplier, a degenerate pair that interior points resolve only to sqrt(gap)
        lin, quad = (qp.zl, qp.Zl) if j < ns else (qp.zu, qp.Zu)
        if lin[j % ns] == 0 and quad[j % ns] > 0:
            continue
        a = np.zeros(n)
        a[nv + j] = -1
        Ain.append(a), bin_.append(0.0)
    A = sp.csc_matrix(np.vstack(Aeq + Ain))
    b = np.array(beq + bin_)
    cones = [clarabel.ZeroConeT(len(Aeq))] + ([clarabel.NonnegativeConeT(len(Ain))] if Ain else [])
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = 1e-13
    s.tol_feas = 1e-13
    s.tol_ktratio = 1e-10
    s.max_iter = 300
    s.equilibrate_enable = True
    sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(Pd)), q, A, b, cones, s).solve()
    w = np.array(sol.x)
    return str(sol.status), w[:nv], w[nv : nv + ns], w[nv + ns :], float(sol.obj_val)


# ---- random problems (SYNTHETIC) --------------------------------------------------------------
def _pd(rng, n, cond=1e2):
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return (Q * np.logspace(0, -np.log10(cond), n)) @ Q.T


def _soften(qp: OCPQP, rng, N: int, nx: int, nu: int) -> None:
    """Out-of-reach soft state bounds, hard input bounds, and every state bound and general
    row soft (L1 + L2, pure L1 or pure L2), coupling rows too."""
    soft_rows = []
    # targets out of reach: soft lower bounds far above what the hard inputs allow
    for k in range(1, N + 1):
        if rng.random() < 0.5:
            i = int(rng.integers(nx))
            qp.idxbx[k] = np.append(qp.idxbx[k], i).astype(np.int32)
            qp.lbx[k] = np.append(qp.lbx[k], rng.uniform(3, 20))
            qp.ubx[k] = np.append(qp.ubx[k], np.inf)
    for k in range(N):
        qp.idxbu[k] = np.arange(nu, dtype=np.int32)
        qp.lbu[k], qp.ubu[k] = -0.3 * np.ones(nu), 0.3 * np.ones(nu)
    nr = qp.nrows
    # every state bound and general row soft (the input bounds stay hard), coupling too
    for k in range(N + 1):
        o = qp.row_offset(k)
        nbx, nbu, ngk = qp.stage_rows(k)
        soft_rows += list(range(o, o + nbx)) + list(range(o + nbx + nbu, o + nbx + nbu + ngk))
    soft_rows += list(range(nr - qp.ncpl, nr))
    ns = len(soft_rows)
    kind = rng.integers(0, 3, ns)  # 0: L1 + L2, 1: pure L1, 2: pure L2
    qp.soft = np.array(soft_rows, dtype=np.int32)
    # L1 weights log-uniform up to 1e4 (the NMPC's exact-penalty rho is 1e4)
    qp.zl = np.where(kind == 2, 0.0, 10 ** rng.uniform(-0.3, 4, ns))
    qp.zu = np.where(kind == 2, 0.0, 10 ** rng.uniform(-0.3, 4, ns))
    qp.Zl = np.where(kind == 1, 0.0, rng.uniform(0.5, 20, ns))
    qp.Zu = np.where(kind == 1, 0.0, rng.uniform(0.5, 20, ns))


def random_qp(seed: int, family: str) -> OCPQP:
    rng = np.random.default_rng(seed)
    N = int(rng.integers(2, 9))
    nx = int(rng.integers(2, 6))
    nu = int(rng.integers(1, min(nx, 3) + 1))
    nz = nx + nu
    cond = 1e8 if family == "illcond" else 1e2
    A = np.eye(nx) + 0.3 * rng.standard_normal((N, nx, nx))
    B = rng.standard_normal((N, nx, nu))
    b = 0.3 * rng.standard_normal((N, nx))
    H = np.array([_pd(rng, nz, cond) for _ in range(N)])
    if family == "illcond":  # badly scaled states: x_i -> s_i x_i
        scale = np.logspace(-2, 2, nx)[rng.permutation(nx)]
        T = np.diag(np.concatenate([1 / scale, np.ones(nu)]))
        H = np.einsum("ij,kjl,lm->kim", T, H, T)
        A = np.einsum("ij,kjl,lm->kim", np.diag(scale), A, np.diag(1 / scale))
        B = np.einsum("ij,kjl->kil", np.diag(scale), B)
        b = b * scale
    zero_u = []
    if family == "degenerate":  # zero Hessian blocks (row and column) for some inputs
        zero_u = list(rng.choice(nu, size=int(rng.integers(1, nu + 1)), replace=False))
        for i in zero_u:
            H[:, nx + i, :] = 0
            H[:, :, nx + i] = 0
    g = rng.standard_normal((N, nz))
    HN = _pd(rng, nx, min(cond, 1e3)) * (10 if family != "illcond" else 1)
    gN = rng.standard_normal(nx)
    x0 = rng.standard_normal(nx) * (scale if family == "illcond" else 1.0)
    if family == "illcond":
        g[:, :nx] /= scale
        gN, HN = gN / scale, HN / np.outer(scale, scale)
    # bounds: nominal trajectory scale ~ a few units, bounds drawn at +-0.2..1.5 (active often)
    idxbx, lbx, ubx, idxbu, lbu, ubu, C, D, lg, ug = ([] for _ in range(10))
    for k in range(N + 1):
        nb = int(rng.integers(0, nx + 1)) if k > 0 else 0
        ix = np.sort(rng.choice(nx, size=nb, replace=False)).astype(np.int32)
        lb = -rng.uniform(0.5, 4.0, nb)
        ub = rng.uniform(0.5, 4.0, nb)
        lb[rng.random(nb) < 0.2] = -np.inf
        ub[rng.random(nb) < 0.2] = np.inf
        if family == "illcond":
            lb, ub = lb * scale[ix], ub * scale[ix]
        if k < N:
            nbu_ = int(rng.integers(0, nu + 1))
            iu = np.sort(rng.choice(nu, size=nbu_, replace=False)).astype(np.int32)
            if zero_u:  # bounded zero-curvature inputs
                iu = np.union1d(iu, zero_u).astype(np.int32)
            lu_ = -rng.uniform(0.2, 2.0, len(iu))
            uu_ = rng.uniform(0.2, 2.0, len(iu))
            idxbu.append(iu), lbu.append(lu_), ubu.append(uu_)
        ng_ = int(rng.integers(0, 3))
        Ck = rng.standard_normal((ng_, nx))
        Dk = rng.standard_normal((ng_, nu))
        lgk = -rng.uniform(1.0, 4.0, ng_)
        ugk = rng.uniform(1.0, 4.0, ng_)
        if family == "illcond":
            Ck = Ck / scale
        if family == "degenerate" and k > 0:
            if nb:  # a bound listed twice, and a general row equal to a bound
                ix = np.append(ix, ix[0]).astype(np.int32)
                lb, ub = np.append(lb, lb[0]), np.append(ub, ub[0])
                e = np.zeros(nx)
                e[ix[0]] = 1
                Ck = np.vstack([Ck, e])
                Dk = np.vstack([Dk, np.zeros(nu)])
                lgk, ugk = np.append(lgk, lb[0]), np.append(ugk, ub[0])
            if ng_:  # a redundant row: the first general row scaled, with a looser bound
                Ck = np.vstack([Ck, 2 * Ck[0]])
                Dk = np.vstack([Dk, 2 * Dk[0]])
                lgk, ugk = np.append(lgk, 2 * lgk[0] - 0.5), np.append(ugk, 2 * ugk[0] + 0.5)
        idxbx.append(ix), lbx.append(lb), ubx.append(ub)
        C.append(Ck), lg.append(lgk), ug.append(ugk)
        if k < N:
            D.append(Dk)
    qp = OCPQP(A, B, b, H, g, HN, gN, x0, idxbx, lbx, ubx, idxbu, lbu, ubu, C, D, lg, ug)
    nv = qp.nv
    if family == "coupling":
        ncpl = int(rng.integers(1, 3))
        Cc = np.abs(rng.standard_normal((ncpl, nv)))  # an energy-like sum with positive weights
        Cc[:, :nx] = 0
        qp.Cc, qp.lc = Cc, np.full(ncpl, -np.inf)
        qp.uc = rng.uniform(0.0, 0.5, ncpl) * np.abs(Cc).sum(axis=1) * 0.3
    if family in ("soft", "coupling"):
        _soften(qp, rng, N, nx, nu)
    return qp


CASES = [(f, 1000 * i + j) for i, f in enumerate(FAMILIES) for j in range(PER_FAMILY)]


@pytest.fixture(scope="module")
def outcomes():
    """Solve every case once with both solvers: {(family, seed): (ours, reference, qp)}."""
    out = {}
    for fam, seed in CASES:
        qp = random_qp(seed, fam)
        out[fam, seed] = (Solver(qp).solve(qp), reference(qp), qp)
    return out


def _relerr(a, b):
    return float(np.max(np.abs(a - b), initial=0.0) / max(1.0, np.max(np.abs(b), initial=0.0)))


def kkt_stationarity(qp: OCPQP, res) -> float:
    """|grad_w Lagrangian|_inf at our primal-dual point, computed here from the dense rows (x_0
    excluded: its stationarity only defines the multiplier of x_0 = x0)."""
    N, nx = qp.N, qp.nx
    nz = nx + qp.nu
    R, _, _ = row_vectors(qp)
    w = np.concatenate([np.hstack([res.x[:-1], res.u]).ravel(), res.x[-1]])
    rz = np.zeros(qp.nv)
    pi = res.multipliers["dynamics"]
    for k in range(N):
        rz[k * nz : (k + 1) * nz] = qp.H[k] @ w[k * nz : (k + 1) * nz] + qp.g[k]
    rz[N * nz :] += qp.HN @ w[N * nz :] + qp.gN
    for k in range(N):
        rz[k * nz : k * nz + nx] += qp.A[k].T @ pi[k]
        rz[k * nz + nx : (k + 1) * nz] += qp.B[k].T @ pi[k]
        rz[(k + 1) * nz : (k + 1) * nz + nx] -= pi[k]
    rz -= R.T @ (res.multipliers["lower"] - res.multipliers["upper"])
    return float(np.max(np.abs(rz[nx:])))


def test_suite_size(outcomes):
    solved = sum(ref[0] == "Solved" for _, ref, _ in outcomes.values())
    assert solved >= 500, solved


@pytest.mark.parametrize("family", FAMILIES)
def test_matches_clarabel(outcomes, family):
    n_solved, n_infeasible, worst = 0, 0, (0.0, None)
    for (fam, seed), (res, ref, qp) in outcomes.items():
        if fam != family:
            continue
        status, w_ref, sl_ref, su_ref, obj_ref = ref
        if status == "PrimalInfeasible":  # random hard rows can be infeasible: we must agree
            assert res.status == "infeasible", (fam, seed, res.status)
            n_infeasible += 1
            continue
        assert status == "Solved", (fam, seed, status)
        assert res.status == "ok", (fam, seed, res.status, res.residuals)
        w = np.concatenate([np.hstack([res.x[:-1], res.u]).ravel(), res.x[-1]])
        sl = np.concatenate([res.slacks["lower"], res.slacks["upper"]])
        e = _relerr(np.concatenate([w, sl]), np.concatenate([w_ref, sl_ref, su_ref]))
        e_obj = abs(res.objective - obj_ref) / max(1.0, abs(obj_ref))
        e_sl = _relerr(sl, np.concatenate([sl_ref, su_ref]))
        assert e < TOL and e_obj < TOL and e_sl < TOL, (fam, seed, e, e_obj, e_sl, res.iterations)
        # our multipliers: signs and stationarity (they are not unique in the degenerate family)
        assert np.all(res.multipliers["lower"] >= 0) and np.all(res.multipliers["upper"] >= 0)
        scale = max(1.0, float(np.max(np.abs(qp.g))), float(np.max(np.abs(qp.gN))))
        if qp.soft is not None:
            scale = max(scale, float(np.max(qp.zl)), float(np.max(qp.zu)))
        assert kkt_stationarity(qp, res) < 1e-7 * scale, (fam, seed)
        worst = max(worst, (max(e, e_obj), seed))
        n_solved += 1
    assert n_solved >= 0.7 * PER_FAMILY, (family, n_solved)
    print(f"{family}: {n_solved} solved, {n_infeasible} infeasible (both agree), worst {worst}")
