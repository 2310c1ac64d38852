"""QPs harvested along closed-loop flights of the real OCP, posed as the QP that flies.

A flight with the embedded RTI (:class:`energympc.control.nmpc.NMPCController`, mode "rti") is
recorded step by step: the C loop's iterate w, its parameter vector P and the measured state.
:func:`pose` rebuilds, from the CasADi linearisation ``ems_lin`` at (w, P), exactly the QP that
``qp.c`` poses for ``riccati.c`` (ground state bound, voltage and current stage rows, SOC reserve,
energy coupling row; the Levenberg term ``hess_reg`` of the options is in H, where riccati.c
adds it). :func:`variants` derives the cases of issue 18 from each one: energy budgets of a
fraction of the unconstrained horizon energy (the energy row active), tight voltage and current
limits, and a ground limit in the plan's way.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from ..solvers.riccati_qp import OK, QP, solver_for
from ..vehicle import model as M

QR = 3  # energympc_riccati.h's EMS_QR: voltage, current, reserve (one coupling row: energy)


@dataclass
class Snapshot:
    """One RTI step of a flight: the iterate, parameters, state and the controller's config."""

    ocp: object
    cfg: object
    w: np.ndarray
    P: np.ndarray
    x0: np.ndarray
    label: str


class _Recorder:
    """A controller that records the C loop's iterate after each step of ``inner``."""

    def __init__(self, inner, every: int, label: str):
        self.inner, self.every, self.label, self.snaps, self.k = inner, every, label, [], 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self, *a, **kw):
        return self.inner.reset(*a, **kw)

    def step(self, t, x, reference):
        u, info = self.inner.step(t, x, reference)
        S = self.inner.solver
        if self.k % self.every == 0 and info.get("ok"):
            self.snaps.append(Snapshot(self.inner.ocp, self.inner.cfg, S.iterate.copy(),
                                       S.P.copy(), np.array(x[: self.inner.ocp.nx], float),
                                       f"{self.label}@{t:.2f}s"))  # fmt: skip
        self.k += 1
        return u, info


def fly(manoeuvre: str, *, params=None, soc_pct: float | None = None, duration_s: float = 1.0,
        every: int = 5, **cfg_changes) -> list[Snapshot]:  # fmt: skip
    """Snapshots of a flight of ``manoeuvre`` (first ``duration_s``), every ``every`` steps."""
    from ..control.nmpc import NMPCController
    from ..ocp import NMPCConfig
    from ..simulation import simulate
    from ..simulation.manoeuvres import get_manoeuvre
    from ..vehicle.parameters import load_constraints, load_params

    params = params or load_params()
    C = load_constraints()
    man = get_manoeuvre(manoeuvre)
    cfg = NMPCConfig.from_constraints(C, **cfg_changes)
    label = f"{manoeuvre}/soc{soc_pct if soc_pct is not None else 'file'}"
    rec = _Recorder(NMPCController(cfg, C, params=params), every, label)
    x0 = man.x0(params)
    if soc_pct is not None:
        x0[M.ISOC] = soc_pct
    simulate(rec, man.reference(), min(duration_s, man.duration_s), params, x0=x0,
             wind=man.wind_model())  # fmt: skip
    return rec.snaps


def _limit(v: float) -> bool:
    return bool(abs(v) < 1e8)


def pose(snap: Snapshot, *, eps=None, vmin=None, imax=None, zmax=None) -> tuple[QP, dict]:
    """The QP of qp.c at the snapshot (limits default to the config's), and the linearisation's
    scalars (E: energy used by the iterate, dE: its gradient over w)."""
    o, cfg, w = snap.ocp, snap.cfg, snap.w
    N, nx, nu = o.N, o.nx, M.NU
    nz = nx + nu
    lin = o.linearization_function()(w, snap.P)
    b, A, B, g, H, dE, gN, HN, E, _, V, dV, cur, dI = (np.asarray(v, float) for v in lin)
    V, cur = V.ravel(), cur.ravel()
    eps = cfg.energy_eps if eps is None else eps
    vmin = cfg.v_min_cell_v if vmin is None else vmin
    imax = cfg.i_max_a if imax is None else imax
    zmax = cfg.z_max_m if zmax is None else zmax
    reg = max(cfg.hess_reg, 1e-12)
    inf = np.inf
    U = np.array([w[k * nz + nx : (k + 1) * nz] for k in range(N)])
    lo, hi = np.asarray(cfg.u_lower, float), np.asarray(cfg.u_upper, float)
    qp = QP(
        A=np.array([A[:, nx * k : nx * (k + 1)] for k in range(N)]),
        B=np.array([B[:, nu * k : nu * (k + 1)] for k in range(N)]), b=b.T.copy(),
        H=np.array([H[:, nz * k : nz * (k + 1)] + reg * np.eye(nz) for k in range(N)]),
        g=g.T.copy(), HN=HN + reg * np.eye(nx), gN=gN.ravel(), x0=snap.x0 - w[:nx],
        xlo=np.full((N + 1, nx), -inf), xhi=np.full((N + 1, nx), inf),
        ulo=np.where(np.abs(lo) < 1e8, lo - U, -inf), uhi=np.where(np.abs(hi) < 1e8, hi - U, inf),
        C=np.zeros((N + 1, QR, nz)), rlo=np.full((N + 1, QR), -inf),
        rhi=np.full((N + 1, QR), inf), rl1=np.full((N + 1, QR), inf), rl2=np.zeros((N + 1, QR)),
        Cc=np.concatenate([dE.T.ravel(), np.zeros(nx)])[None, :], clo=np.array([-inf]),
        chi=np.array([eps - float(E.ravel()[0]) if _limit(eps) else inf]),
        cl1=np.array([cfg.slack_penalty]), cl2=np.zeros(1),
    )  # fmt: skip
    if _limit(zmax):
        qp.xhi[1:, M.IPD] = zmax - np.array([w[k * nz + M.IPD] for k in range(1, N + 1)])
    qp.C[:N, 0], qp.C[:N, 1] = dV.T, dI.T
    qp.rlo[:N, 0] = vmin - V if _limit(vmin) else -inf
    qp.rhi[:N, 1] = imax - cur if _limit(imax) else inf
    qp.rl1[:N, :2], qp.rl2[:N, :2] = cfg.battery_l1, cfg.battery_l2
    qp.C[N, 2, M.ISOC] = 1.0
    res = cfg.soc_reserve_pct
    qp.rlo[N, 2] = res - w[N * nz + M.ISOC] if _limit(res) else -inf
    qp.rl1[N, 2], qp.rl2[N, 2] = cfg.slack_penalty, 0.0
    lin_s = {"E": float(E.ravel()[0]), "V": V, "I": cur, "pd": w[M.IPD :: nz][: N + 1]}
    return qp, lin_s


def variants(snap: Snapshot, budgets=(0.3, 0.5, 0.7, 0.9)) -> list[tuple[str, QP]]:
    """The snapshot's QP as flown, under energy budgets of ``budgets`` x the unconstrained
    horizon energy (E + dE' dw of the QP without the energy row), with voltage and current
    limits through the plan's predicted range, and with a ground limit in the plan's way."""
    qp, s = pose(snap)
    out = [("flown", qp)]
    free, _ = pose(snap, eps=np.inf)
    r = solver_for(free).solve(free)
    if r.status == OK:
        e_unc = s["E"] + float(free.Cc[0] @ r.dw)
        for f in budgets:
            q = copy.deepcopy(free)
            q.chi[0] = f * e_unc - s["E"]
            out.append((f"energy{f:.1f}x", q))
    V, cur = s["V"], s["I"]
    out.append(("battery", pose(snap, vmin=float(np.quantile(V, 0.6)),
                                imax=float(np.quantile(cur, 0.4)))[0]))  # fmt: skip
    r = solver_for(qp).solve(qp)
    if r.status == OK:  # the bound through the predicted p_d, past the nodes x0 decides
        nz = qp.H.shape[1]
        pd = s["pd"] + r.dw[M.IPD :: nz][: len(s["pd"])]
        zmax = max(float(pd[1:4].max()), float(pd.max() - 0.5 * (pd.max() - pd.min())))
        out.append(("ground", pose(snap, zmax=zmax)[0]))
    return out
