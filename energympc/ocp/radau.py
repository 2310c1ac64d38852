"""Radau IIA collocation: the IPOPT reference's other transcription."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..vehicle import model as M
from .config import (
    BIG,
    NREF,
    NU,
    NMPCConfig,
    soft_constraint_bounds,
)
from .stage import ParamLayout, _stage_symbols, l_nc


class RadauOCP:
    """Radau IIA collocation: N segments of degree D, controls constant per segment. Decision
    vector per segment k: [x_k, x_k1..x_kD, u_k], then x_N, then the slacks [s_eps, s_res].
    Solved with IPOPT (the report's MORI); x_kD is the segment end."""

    transcription = "radau"

    def __init__(self, cfg: NMPCConfig):
        cfg.validate()
        self.N = int(cfg.nodes)
        self.D = int(cfg.radau_degree)
        self.n_rc, self.nx = int(cfg.battery_rc_states), cfg.nx
        self.tau = np.array(ca.collocation_points(self.D, "radau"))
        self.layout = ParamLayout(self.N * self.D + 1)
        self.seg = (self.D + 1) * self.nx + NU
        self.nw = self.N * self.seg + self.nx
        self.structure = (self.transcription, self.N, self.D, self.nx)
        self._coefficients()

    def _coefficients(self):
        """Lagrange basis on [0, tau_1..tau_D]: C[r, j] = dL_r/dtau(tau_j), weights B[r]."""
        pts = np.concatenate([[0.0], self.tau])
        D = self.D
        self.C = np.zeros((D + 1, D + 1))
        self.B = np.zeros(D + 1)
        for r in range(D + 1):
            coeff = np.array([1.0])
            for m in range(D + 1):
                if m != r:
                    coeff = np.convolve(coeff, [1.0, -pts[m]]) / (pts[r] - pts[m])
            dp = np.polyder(coeff)
            for j in range(D + 1):
                self.C[r, j] = np.polyval(dp, pts[j])
            self.B[r] = np.polyval(np.polyint(coeff), 1.0)

    def ref_times(self, h: float) -> np.ndarray:
        """Times of x_ref rows: per segment its start and first D-1 collocation points (the
        D-th is the next start), then the horizon end: N*D + 1 rows."""
        pts = np.concatenate([[0.0], self.tau[:-1]])
        return np.array([(k + tj) * h for k in range(self.N) for tj in pts] + [self.N * h])

    def node_times(self, h: float) -> np.ndarray:
        return np.arange(self.N + 1) * h

    def ix(self, k):
        return slice(k * self.seg, k * self.seg + self.nx)

    def iu(self, k):
        o = k * self.seg + (self.D + 1) * self.nx
        return slice(o, o + NU)

    def unpack(self, w):
        w = np.asarray(w, dtype=float).ravel()
        X = np.array([w[self.ix(k)] for k in range(self.N + 1)])
        U = np.array([w[self.iu(k)] for k in range(self.N)])
        return X, U

    def lifted_guess(self, w):
        return np.zeros(0)

    def initial_guess(self, x0, u):
        seg = np.concatenate([np.tile(x0, self.D + 1), u])
        return np.concatenate([np.tile(seg, self.N), x0])

    def nlp(self):
        L = self.layout
        W = ca.MX.sym("w", self.nw + 2)
        P = ca.MX.sym("P", L.size)
        s = L.sym(P)
        Ps, ss, x, u, xref, l_track, rate = _stage_symbols(L, self.nx)
        f_rhs = ca.Function("rhs", [x, u, Ps], [M.dynamics(x, u, ss["p"], ss["wind"])])
        f_l = ca.Function("lag", [x, u, xref, Ps], [l_track, rate])
        h = s["h"]
        track = s["w_track"] / s["track_scale"]
        wen = s["w_energy"] / s["energy_scale"]
        Xref = ca.reshape(P[L.slices["xref"]], NREF, L.n_ref)
        J, E, g = 0, 0, []
        for k in range(self.N):
            o = k * self.seg
            xs = [W[o + j * self.nx : o + (j + 1) * self.nx] for j in range(self.D + 1)]
            uk = W[self.iu(k)]
            for j in range(1, self.D + 1):
                xp = sum(self.C[r, j] * xs[r] for r in range(self.D + 1))
                g.append(h * f_rhs(xs[j], uk, P) - xp)
                lj, rj = f_l(xs[j], uk, Xref[:, k * self.D + j], P)
                J += track * self.B[j] * h * lj
                E += self.B[j] * h * rj
            g.append(xs[self.D] - W[self.ix(k + 1)])
        xN = W[self.ix(self.N)]
        s_eps, s_res = W[self.nw], W[self.nw + 1]
        J += track * s["mayer"] * l_nc(xN, Xref[:, L.n_ref - 1], s["Q"])
        J += wen * E + s["rho"] * (s_eps + s_res)
        g.append(ca.vertcat(E - s_eps, xN[M.ISOC] + s_res))
        return W, P, J, ca.vertcat(*g)

    def constraint_bounds(self, cfg):
        n = self.N * (self.D + 1) * self.nx
        eps, res = soft_constraint_bounds(cfg)
        return (np.concatenate([np.zeros(n), [-BIG, res]]),
                np.concatenate([np.zeros(n), [eps, BIG]]))  # fmt: skip

    def variable_bounds(self, cfg, x0, slacks: bool = True):
        lbx = np.full(self.nx, -BIG)
        ubx = np.full(self.nx, BIG)
        ubx[M.IP.start + 2] = cfg.z_max_m
        seg_lb = np.concatenate([np.tile(lbx, self.D + 1), cfg.u_lower])
        seg_ub = np.concatenate([np.tile(ubx, self.D + 1), cfg.u_upper])
        lbw = np.concatenate([np.tile(seg_lb, self.N), lbx, [0.0, 0.0]])
        ubw = np.concatenate([np.tile(seg_ub, self.N), ubx, [BIG, BIG]])
        if x0 is not None:
            lbw[: self.nx] = ubw[: self.nx] = x0
        return lbw, ubw
