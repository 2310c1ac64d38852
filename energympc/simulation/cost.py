"""Study metrics on a simulated run: the OCP's tracking cost evaluated along the plant trajectory
(report eq. 14-19), the same for every controller. Here, below the studies and the benchmarks,
so that both use one definition."""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ..control.reference import Reference
from ..ocp import NREF, NMPCConfig, l_nc
from ..vehicle import model as M

__all__ = ["closed_loop_cost", "stage_cost_numeric"]


@lru_cache(maxsize=8)
def _stage_cost_map(n: int) -> ca.Function:
    """l(x, u) and l_nc(x) of the OCP (eq. 16-19, :func:`energympc.ocp.l_nc`) mapped over n rows."""
    x, u = ca.SX.sym("x", M.NX), ca.SX.sym("u", M.NU)
    xref, Q = ca.SX.sym("xref", NREF), ca.SX.sym("Q", NREF)
    R, u_s = ca.SX.sym("R", M.NU), ca.SX.sym("u_s", M.NU)
    lnc = l_nc(x, xref, Q)
    du = u - u_s
    f = ca.Function("stage_cost", [x, u, xref, Q, R, u_s], [lnc + ca.dot(R * du, du), lnc])
    return f.map(n)


def stage_cost_numeric(x, u, x_ref, cfg: NMPCConfig):
    """l(x, u) = l_nc(x) + (u - u_s)' diag(R) (u - u_s) and l_nc(x) of eq. 16-19, vectorised over
    rows of x (n, NX), u (n, 4), x_ref (n, 13); the OCP's own symbolic cost, evaluated
    numerically."""
    x, u, x_ref = np.atleast_2d(x), np.atleast_2d(u), np.atleast_2d(x_ref)
    f = _stage_cost_map(x.shape[0])
    l, lnc = f(x[:, : M.NX].T, u.T, x_ref.T, np.asarray(cfg.Q, float), np.asarray(cfg.R, float),
               np.asarray(cfg.u_s, float))  # fmt: skip
    return np.asarray(l).ravel(), np.asarray(lnc).ravel()


def closed_loop_cost(df, reference: Reference, cfg: NMPCConfig) -> float:
    """Closed-loop cost of a simulated run, the same for every controller: the OCP's cost along
    the plant trajectory, sum_i dt_i l(x_i, u_i) over the plant samples (inputs as applied) plus
    mayer_factor * l_nc(x_end)."""
    t = df["t_s"].to_numpy()
    x = df[list(M.STATE_NAMES)].to_numpy()
    u = df[list(M.INPUT_NAMES)].to_numpy()
    l, lnc = stage_cost_numeric(x, u, reference.states(t), cfg)
    dt = np.diff(t)
    return float(np.sum(dt * l[:-1]) + cfg.mayer_factor * lnc[-1])
