"""The QP that flies (``riccati.c``) against an interior-point reference (Clarabel).

* :func:`random_qp`: a seeded random OCP-QP of a family (:data:`FAMILIES`) and given sizes
  (N 1..30, nx 1..16, nu 1..4, QR 0..3, QC 0..2). SYNTHETIC: dynamics A = 0.9 I + 0.3 G /
  sqrt(nx), B, b, x0 Gaussian; stage Hessians Q diag(e) Q' (e log-uniform, condition number
  up to 1e8 in ``illcond``); bounds and rows placed between a feasible trajectory z_f (random
  inputs flown through the dynamics) and the unconstrained optimum z_u, so that many are
  active and the hard ones are feasible; soft rows placed beyond z_f (slacks > 0).
* :func:`reference`: the same QP as one sparse problem in (w, s) with an explicit slack s >= 0
  per soft side (a'w - s <= beta, cost l1 s + 1/2 l2 s^2), solved by Clarabel at 1e-12.
* :func:`compare`: the agreement test of issue 18 (see :func:`compare` for the norms).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..ocp.config import NO_LIMIT  # |bound| >= this is absent (the C's EMS_NO_LIMIT)
from ..solvers.riccati_qp import INFEASIBLE, OK, QP, Result, Solver

TOL = 1e-7
FAMILIES = ("pd", "illcond", "degenerate", "many_active", "soft_l1", "soft_l2", "soft_both",
            "coupling", "infeasible")  # fmt: skip


def _present(v: float) -> bool:
    return bool(abs(v) < NO_LIMIT)


# ---- dense view of a QP (independent of the C layout) -----------------------------------------
@dataclass
class Side:
    """One inequality side a' w <= beta, soft with (l1, l2) or hard (l1 = inf); ``index`` is the
    candidate index of riccati.c (emsr_row_index)."""

    a: np.ndarray
    beta: float
    l1: float
    l2: float
    index: int


def _soft(l1: float, l2: float) -> bool:
    """riccati.c's rule: hard if l1 = inf, or l2 <= 0 and l1 >= NO_LIMIT."""
    return bool(np.isfinite(l1) and (l2 > 0 or l1 < NO_LIMIT))


def sides(qp: QP, solver: Solver) -> list[Side]:
    """Every present side of the bounds and rows of ``qp`` as a row over w."""
    N, nx, nu, qr, qc = qp.sizes
    nz, nv = nx + nu, qp.nw
    out: list[Side] = []

    def add(a, lo, hi, l1, l2, kind, k, i):
        l1, l2 = (l1, max(l2, 0.0)) if _soft(l1, l2) else (np.inf, 0.0)
        if _present(hi):
            out.append(Side(a, float(hi), l1, l2, solver.row_index(kind, k, i, 0)))
        if _present(lo):
            out.append(Side(-a, -float(lo), l1, l2, solver.row_index(kind, k, i, 1)))

    for k in range(1, N + 1):
        for i in range(nx):
            a = np.zeros(nv)
            a[k * nz + i] = 1
            add(a, qp.xlo[k, i], qp.xhi[k, i], np.inf, 0, 0, k, i)
    for k in range(N):
        for i in range(nu):
            a = np.zeros(nv)
            a[k * nz + nx + i] = 1
            add(a, qp.ulo[k, i], qp.uhi[k, i], np.inf, 0, 3, k, i)
    for k in range(N + 1):
        for r in range(qr):
            a = np.zeros(nv)
            n = nz if k < N else nx
            a[k * nz : k * nz + n] = qp.C[k, r, :n]
            add(a, qp.rlo[k, r], qp.rhi[k, r], qp.rl1[k, r], qp.rl2[k, r], 1, k, r)
    for c in range(qc):
        add(np.asarray(qp.Cc[c], float), qp.clo[c], qp.chi[c], qp.cl1[c], qp.cl2[c], 2, 0, c)
    return out


def equalities(qp: QP) -> tuple[np.ndarray, np.ndarray]:
    """E w = e: x_0 = x0 and the dynamics."""
    N, nx, nu, _, _ = qp.sizes
    nz, nv = nx + nu, qp.nw
    E, e = np.zeros((nx * (N + 1), nv)), np.zeros(nx * (N + 1))
    E[:nx, :nx] = np.eye(nx)
    e[:nx] = qp.x0
    for k in range(N):
        r = slice(nx * (k + 1), nx * (k + 2))
        E[r, k * nz : k * nz + nx] = -qp.A[k]
        E[r, k * nz + nx : (k + 1) * nz] = -qp.B[k]
        E[r, (k + 1) * nz : (k + 1) * nz + nx] = np.eye(nx)
        e[r] = qp.b[k]
    return E, e


def hessian(qp: QP) -> tuple[np.ndarray, np.ndarray]:
    """The Hessian and gradient of the QP over w."""
    N, nx, nu, _, _ = qp.sizes
    nz, nv = nx + nu, qp.nw
    Hw, gw = np.zeros((nv, nv)), np.zeros(nv)
    for k in range(N):
        Hw[k * nz : (k + 1) * nz, k * nz : (k + 1) * nz] = qp.H[k]
        gw[k * nz : (k + 1) * nz] = qp.g[k]
    Hw[N * nz :, N * nz :] = qp.HN
    gw[N * nz :] = qp.gN
    return Hw, gw


def objective(qp: QP, w: np.ndarray, slack: dict[int, float], ss: list[Side]) -> float:
    """1/2 w' H w + g' w + sum over soft sides of l1 s + 1/2 l2 s^2."""
    Hw, gw = hessian(qp)
    J = 0.5 * w @ Hw @ w + gw @ w
    for s in ss:
        v = slack.get(s.index, 0.0)
        if np.isfinite(s.l1) and v > 0:
            J += s.l1 * v + 0.5 * s.l2 * v * v
    return float(J)


# ---- the reference ------------------------------------------------------------------------------
@dataclass
class Reference:
    status: str  # "ok", "infeasible" or the Clarabel status
    w: np.ndarray | None
    slack: dict[int, float]
    objective: float
    iterations: int
    solve_s: float = float("nan")  # Clarabel's own solve time [s]


def _conic(qp: QP, solver: Solver, reg: float):
    """The QP in (w, s) as min 1/2 x'Px + q'x, A x = b (first neq rows), A x <= b (the rest):
    riccati.c's QP with explicit slacks s >= 0 of the soft sides."""
    ss = sides(qp, solver)
    soft = [j for j, s in enumerate(ss) if np.isfinite(s.l1)]
    nv, ns = qp.nw, len(soft)
    Hw, gw = hessian(qp)
    Hw = Hw + reg * np.eye(nv)
    P = np.zeros((nv + ns, nv + ns))
    P[:nv, :nv] = Hw
    q = np.concatenate([gw, np.zeros(ns)])
    E, e = equalities(qp)
    G = np.zeros((len(ss) + ns, nv + ns))
    h = np.zeros(len(ss) + ns)
    for j, s in enumerate(ss):
        G[j, :nv], h[j] = s.a, s.beta
    for c, j in enumerate(soft):
        G[j, nv + c] = -1.0
        G[len(ss) + c, nv + c] = -1.0
        P[nv + c, nv + c] = ss[j].l2
        q[nv + c] = ss[j].l1
    A = np.vstack([np.hstack([E, np.zeros((len(e), ns))]), G])
    return ss, soft, P, q, A, np.concatenate([e, h]), len(e)


def certified(qp: QP, solver: Solver, w: np.ndarray, reg: float = 1e-12) -> bool:
    """Whether ``w`` (with its optimal slacks) is a KKT point of the QP, checked on its own:
    feasible to 1e-10 and multipliers (equalities free, the sides it meets >= 0) that make
    the Lagrangian's gradient vanish to 1e-9 of the data's scale (bounded least squares). A
    convex QP's KKT point is its optimum: the certificate where an IPM's point is the less
    accurate one (directions as flat as the Levenberg term)."""
    from scipy.optimize import lsq_linear

    ss, soft, P, q, A, b, neq = _conic(qp, solver, reg)
    s = [max(float(ss[j].a @ w - ss[j].beta), 0.0) for j in soft]
    x = np.concatenate([w, s])
    scale = max(1.0, np.max(np.abs(x)))
    r = A @ x - b
    if (
        np.max(np.abs(r[:neq]), initial=0.0) > 1e-10 * scale
        or np.max(r[neq:], initial=0.0) > 1e-10 * scale
    ):
        return False
    act = neq + np.flatnonzero(r[neq:] > -1e-9 * scale)
    M = A[np.concatenate([np.arange(neq), act])].T
    grad = P @ x + q
    if M.shape[1] == 0:  # nothing to balance the gradient with
        return bool(np.max(np.abs(grad)) <= 1e-9 * max(1.0, np.max(np.abs(q))))
    lo = np.concatenate([np.full(neq, -np.inf), np.zeros(act.size)])
    sol = lsq_linear(M, -grad, bounds=(lo, np.full(lo.size, np.inf)), tol=1e-14, lsmr_tol="auto",
                     max_iter=5000)  # fmt: skip
    res = np.max(np.abs(M @ sol.x + grad), initial=0.0)
    return bool(res <= 1e-9 * max(1.0, np.max(np.abs(q)), np.max(np.abs(P @ x))))


def reference(qp: QP, solver: Solver, reg: float = 1e-12) -> Reference:
    """Clarabel on the QP in (w, s), tolerances 1e-12 (see the module's docstring). ``reg``:
    the Levenberg term riccati.c adds to every stage's diagonal (its ``opts.reg``; the same
    QP, so that directions as flat as the term itself compare)."""
    import clarabel

    ss, soft, P, q, A, b, neq = _conic(qp, solver, reg)
    nv = qp.nw
    Acl, bcl = sp.csc_matrix(A), b
    e = b[:neq]
    h = b[neq:]
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = 1e-12
    st.tol_ktratio = 1e-10
    st.tol_infeas_abs = st.tol_infeas_rel = 1e-10
    st.max_iter = 400
    cones = [clarabel.ZeroConeT(len(e)), clarabel.NonnegativeConeT(len(h))]
    sol = clarabel.DefaultSolver(sp.triu(sp.csc_matrix(P)).tocsc(), q, Acl, bcl, cones, st)
    r = sol.solve()
    name = str(r.status)
    if "Infeasible" in name and "Almost" not in name:
        return Reference("infeasible", None, {}, np.nan, r.iterations)
    if name not in ("Solved", "AlmostSolved"):
        return Reference(name, None, {}, np.nan, r.iterations)
    x0 = np.asarray(r.x)
    x = _polish(sp.csc_matrix(P), q, Acl, bcl, len(e), x0, np.asarray(r.z))
    if name == "AlmostSolved" and x is x0:  # only a point the active-set KKT confirms
        return Reference(name, None, {}, np.nan, r.iterations)
    w = x[:nv]
    # the optimal slack given w is max(0, a'w - beta); the IPM's own s of a side with l1 = 0
    # sits at ~sqrt(tol) where the cost is flat (1/2 l2 s^2), so it is not used
    slack = {ss[j].index: max(float(ss[j].a @ w - ss[j].beta), 0.0) for j in soft}
    return Reference("ok", w, slack, objective(qp, w, slack, ss), r.iterations, r.solve_time)


def _polish(P, q, A, b, neq, x, z) -> np.ndarray:
    """The IPM's x refined on its active set: the (sparse) KKT system with the equalities and
    the inequalities whose multiplier is positive held as equalities. Kept only if it is
    feasible and no worse; an IPM stops 1e-12 from the optimum in the objective, which leaves
    flat directions (Hessian ~ hess_reg) less accurate than that."""
    A = sp.csr_matrix(A)
    G, h = A[neq:], b[neq:]
    # active: a positive multiplier, or the side met to 1e-9 (weakly active sides are held as
    # equalities too: they hold with equality at the optimum, and leaving them out lets the
    # polished point cross them)
    scale = max(1.0, np.max(np.abs(x)))
    near = G @ x - h > -1e-9 * scale
    act = np.flatnonzero(near | (z[neq:] > 1e-8 * max(1.0, np.max(np.abs(z[neq:]), initial=0.0))))
    Ae = sp.vstack([A[:neq], G[act]]).tocsc()
    be = np.concatenate([b[:neq], h[act]])
    # dense LU: SuperLU (spsolve) segfaulted on one of these KKT systems in CI; they are small
    K = sp.bmat([[sp.csc_matrix(P), Ae.T], [Ae, None]], format="csc").toarray()
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a singular K (dependent active rows): keep the IPM's
        try:
            xp = np.linalg.solve(K, np.concatenate([-q, be]))[: P.shape[0]]
        except np.linalg.LinAlgError:  # an exactly singular K
            return x
    if not np.all(np.isfinite(xp)):
        return x
    feasible = np.all(G @ xp - h <= 1e-10 * scale) and np.allclose(A[:neq] @ xp, b[:neq],
                                                                   atol=1e-10 * scale)  # fmt: skip
    f = lambda v: 0.5 * v @ (P @ v) + q @ v  # noqa: E731
    return xp if feasible and f(xp) <= f(x) + 1e-12 * max(1.0, abs(f(x))) else x


# ---- the comparison -----------------------------------------------------------------------------
@dataclass
class Comparison:
    """Outcome of :func:`compare`: statuses, the three relative differences, and whether
    riccati.c's point was certified optimal on its own (:func:`certified`) where it and the
    reference differ by more than :data:`TOL` (or Clarabel stopped AlmostSolved)."""

    status: int
    ref_status: str
    err_w: float
    err_obj: float
    err_slack: float
    certified: bool = False

    @property
    def agree(self) -> bool:
        if self.ref_status == "infeasible":
            return self.status == INFEASIBLE
        if self.status != OK:
            return False
        if self.ref_status != "ok":  # Clarabel undecided: the KKT certificate decides
            return self.certified
        return max(self.err_w, self.err_obj, self.err_slack) <= TOL or self.certified


def compare(qp: QP, res: Result, ref: Reference) -> Comparison:
    """riccati.c's ``res`` against ``ref``. Norms (relative to the reference, absolute near 0):
    err_w = |dw - w_ref|_inf / max(1, |w_ref|_inf), err_obj = |J - J_ref| / max(1, |J_ref|)
    with J riccati.c's own objective (info[4]), err_slack = |s - s_ref|_inf / max(1,
    |s_ref|_inf) over every soft side. Multipliers are not compared: with dependent active rows
    they are not unique. Where the points differ by more than TOL, riccati.c's counts as right
    only if it is a KKT point on its own and its objective is no higher than the reference's
    (to 1e-10): in directions as flat as the Levenberg term an IPM's point (polished or not)
    is the less accurate one, and the solution is not determined to 1e-7 by its objective."""
    from ..solvers.riccati_qp import solver_for

    if res.status != OK or ref.status not in ("ok", "AlmostSolved"):
        return Comparison(res.status, ref.status, np.nan, np.nan, np.nan)
    if ref.status != "ok":
        return Comparison(res.status, ref.status, np.nan, np.nan, np.nan,
                          certified(qp, solver_for(qp), res.dw))  # fmt: skip
    err_w = np.max(np.abs(res.dw - ref.w), initial=0.0) / max(1.0, np.max(np.abs(ref.w)))
    err_obj = abs(res.objective - ref.objective) / max(1.0, abs(ref.objective))
    keys = list(ref.slack)
    s_c = np.array([res.slack[j] for j in keys])
    s_r = np.array([ref.slack[j] for j in keys])
    err_s = np.max(np.abs(s_c - s_r), initial=0.0) / max(1.0, np.max(np.abs(s_r), initial=0.0))
    cert = False
    if max(err_w, err_obj, err_s) > TOL:
        no_worse = res.objective <= ref.objective + 1e-10 * max(1.0, abs(ref.objective))
        cert = no_worse and certified(qp, solver_for(qp), res.dw)
    return Comparison(res.status, ref.status, float(err_w), float(err_obj), float(err_s), cert)


# ---- random OCP-QPs (SYNTHETIC) ----------------------------------------------------------------
def _spd(rng, n: int, cond: float) -> np.ndarray:
    """Q diag(e) Q' with eigenvalues log-uniform over [1/cond, 1] (the extremes included)."""
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    e = 10.0 ** rng.uniform(-np.log10(cond), 0, n)
    e[0], e[-1] = 1.0, 1.0 / cond
    return (Q * e) @ Q.T


def _base(rng, N, nx, nu, qr, qc, cond) -> QP:
    nz = nx + nu
    A = 0.9 * np.eye(nx) + 0.3 * rng.standard_normal((N, nx, nx)) / np.sqrt(nx)
    H = np.array([_spd(rng, nz, cond) for _ in range(N)])
    inf = np.inf
    return QP(
        A=A, B=rng.standard_normal((N, nx, nu)), b=0.3 * rng.standard_normal((N, nx)), H=H,
        g=rng.standard_normal((N, nz)), HN=_spd(rng, nx, min(cond, 1e3)),
        gN=rng.standard_normal(nx), x0=rng.standard_normal(nx),
        xlo=np.full((N + 1, nx), -inf), xhi=np.full((N + 1, nx), inf),
        ulo=np.full((N, nu), -inf), uhi=np.full((N, nu), inf),
        C=rng.standard_normal((N + 1, qr, nz)), rlo=np.full((N + 1, qr), -inf),
        rhi=np.full((N + 1, qr), inf), rl1=np.full((N + 1, qr), inf),
        rl2=np.zeros((N + 1, qr)), Cc=rng.standard_normal((qc, N * nz + nx)),
        clo=np.full(qc, -inf), chi=np.full(qc, inf), cl1=np.full(qc, inf), cl2=np.zeros(qc),
    )  # fmt: skip


def _unconstrained(qp: QP) -> np.ndarray:
    """The minimiser under the dynamics alone (dense KKT)."""
    Hw, gw = hessian(qp)
    E, e = equalities(qp)
    n, m = Hw.shape[0], E.shape[0]
    K = np.block([[Hw, E.T], [E, np.zeros((m, m))]])
    return np.linalg.solve(K, np.concatenate([-gw, e]))[:n]


def _trajectory(qp: QP, U: np.ndarray) -> np.ndarray:
    """w of the inputs U flown through the dynamics from x0."""
    N, nx, nu, _, _ = qp.sizes
    nz = nx + nu
    w, x = np.zeros(qp.nw), qp.x0.copy()
    for k in range(N):
        w[k * nz : k * nz + nx], w[k * nz + nx : (k + 1) * nz] = x, U[k]
        x = qp.A[k] @ x + qp.B[k] @ U[k] + qp.b[k]
    w[N * nz :] = x
    return w


def _between(rng, vf: float, vu: float, t: float | None = None) -> tuple[float, float]:
    """(lo, hi) that vf satisfies and vu violates unless t = 1 (weakly active): a side at
    vf + t (vu - vf), the other side absent or beyond vf."""
    t = rng.uniform(0.0, 0.9) if t is None else t
    b, far = vf + t * (vu - vf), np.inf if rng.random() < 0.5 else abs(vu - vf) + 1.0
    return (vf - far, b) if vu > vf else (b, vf + far)


def _bounds(rng, qp: QP, wf, wu, frac: float, t=None) -> None:
    """State and input bounds on a fraction of the entries (see :func:`_between`)."""
    N, nx, nu, _, _ = qp.sizes
    nz = nx + nu
    for k in range(N + 1):
        for i in range(nx):
            if k and rng.random() < frac:
                j = k * nz + i
                qp.xlo[k, i], qp.xhi[k, i] = _between(rng, wf[j], wu[j], t)
        for i in range(nu if k < N else 0):
            if rng.random() < frac:
                j = k * nz + nx + i
                qp.ulo[k, i], qp.uhi[k, i] = _between(rng, wf[j], wu[j], t)


def _row_values(qp: QP, w) -> tuple[np.ndarray, np.ndarray]:
    N, nx, nu, qr, _ = qp.sizes
    nz = nx + nu
    z = np.concatenate([w, np.zeros(nu)]).reshape(N + 1, nz)
    V = np.einsum("krz,kz->kr", qp.C, z) if qr else np.zeros((N + 1, 0))
    return V, qp.Cc @ w


def _rows(rng, qp: QP, wf, wu, soft: str | None, t=None) -> None:
    """Stage and coupling rows between z_f and z_u (hard), or beyond z_f (soft: ``soft`` is
    "l1", "l2" or "both")."""
    N, nx, _, qr, qc = qp.sizes
    qp.C[N, :, nx:] = 0.0
    (Vf, cf), (Vu, cu) = _row_values(qp, wf), _row_values(qp, wu)

    def place(vf, vu):
        if soft is None:
            return _between(rng, vf, vu, t)
        return _between(rng, vf, vu, rng.uniform(-1.0, 0.5))  # past z_f: violated there

    def weights():
        a = 10.0 ** rng.uniform(-1, 3)
        return {"l1": (a, 0.0), "l2": (0.0, a), "both": (a, 10.0 ** rng.uniform(-1, 3))}[soft]

    for k in range(N + 1):
        for r in range(qr):
            if rng.random() < 0.7:
                qp.rlo[k, r], qp.rhi[k, r] = place(Vf[k, r], Vu[k, r])
                if soft is not None:
                    qp.rl1[k, r], qp.rl2[k, r] = weights()
    for c in range(qc):
        qp.clo[c], qp.chi[c] = place(cf[c], cu[c])
        if soft is not None:
            qp.cl1[c], qp.cl2[c] = weights()


def _degenerate(rng, qp: QP, wf) -> None:
    """Duplicated rows, rows equal to a bound, lo == hi on states, inputs and rows."""
    N, nx, nu, qr, _ = qp.sizes
    nz = nx + nu
    for k in range(N):
        i = int(rng.integers(nu))
        if rng.random() < 0.3:  # a fixed input
            qp.ulo[k, i] = qp.uhi[k, i] = wf[k * nz + nx + i]
        if qr >= 1 and rng.random() < 0.5:  # row 0 = a state bound, with the same value
            s = int(rng.integers(nx))
            qp.C[k, 0] = 0.0
            qp.C[k, 0, s] = 1.0
            qp.rlo[k, 0], qp.rhi[k, 0] = (qp.xlo[k, s], qp.xhi[k, s]) if k else (-1e9, 1e9)
            qp.rl1[k, 0], qp.rl2[k, 0] = np.inf, 0.0
        if qr >= 2 and rng.random() < 0.5:  # row 1 duplicates row 0
            qp.C[k, 1], qp.rlo[k, 1], qp.rhi[k, 1] = qp.C[k, 0], qp.rlo[k, 0], qp.rhi[k, 0]
            qp.rl1[k, 1], qp.rl2[k, 1] = qp.rl1[k, 0], qp.rl2[k, 0]
        if rng.random() < 0.2:  # an equality on a state
            s = int(rng.integers(nx))
            qp.xlo[k + 1, s] = qp.xhi[k + 1, s] = wf[(k + 1) * nz + s]


def _contradict(rng, qp: QP) -> None:
    """Hard rows that cannot all hold: two rows of one node on the same vector with crossing
    sides, or (no two rows) a state at node 1 beyond the reach of the bounded inputs."""
    N, nx, nu, qr, _ = qp.sizes
    k = int(rng.integers(N))
    if qr >= 2:
        qp.C[k, 1] = qp.C[k, 0]
        qp.rlo[k, 0], qp.rhi[k, 0], qp.rl1[k, 0] = 1.0, np.inf, np.inf
        qp.rlo[k, 1], qp.rhi[k, 1], qp.rl1[k, 1] = -np.inf, -1.0, np.inf
        return
    qp.ulo[0], qp.uhi[0] = -1.0, 1.0
    i = int(rng.integers(nx))
    reach = qp.A[0, i] @ qp.x0 + qp.b[0, i] + np.abs(qp.B[0, i]).sum()
    qp.xlo[1, i], qp.xhi[1, i] = reach + 1.0, np.inf


def random_qp(seed: int, family: str, sizes: tuple[int, int, int, int, int]) -> QP:
    """A random OCP-QP of ``family`` (:data:`FAMILIES`) and sizes (N, nx, nu, QR, QC),
    reproducible from ``seed``."""
    if family not in FAMILIES:
        raise ValueError(f"random_qp: family '{family}': expected one of {FAMILIES}")
    rng = np.random.default_rng(seed)
    cond = 10.0 ** rng.uniform(6, 8) if family == "illcond" else 10.0 ** rng.uniform(0, 2)
    qp = _base(rng, *sizes, cond)
    wu = _unconstrained(qp)
    N, nx, nu = sizes[:3]
    Uu = np.array([wu[k * (nx + nu) + nx : (k + 1) * (nx + nu)] for k in range(N)])
    wf = _trajectory(qp, 0.5 * Uu + 0.3 * rng.standard_normal(Uu.shape))
    many = family == "many_active"
    # state bounds on few entries: the dual holds at most EMS_NA_MAX active rows
    frac_x = min(0.5, (N + 4) / (N * nx + 1))
    _bounds(rng, qp, wf, wu, frac_x, 0.0 if many else None)
    soft = {"soft_l1": "l1", "soft_l2": "l2", "soft_both": "both"}.get(family)
    if family == "coupling":
        soft = "both" if rng.random() < 0.5 else None
    _rows(rng, qp, wf, wu, soft, 0.0 if many else (1.0 if rng.random() < 0.2 else None))
    if family == "degenerate":
        _degenerate(rng, qp, wf)
    if family == "infeasible":
        _contradict(rng, qp)
    return qp
