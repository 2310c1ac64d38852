"""Multiple shooting with RK4: the transcription the embedded RTI solver and IPOPT share."""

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


class MultipleShootingOCP:
    """Multiple shooting with RK4 (``rk4_substeps`` per interval), decision vector
    w = [x_0, u_0, x_1, u_1, ..., x_N] (stage-wise, as a Riccati solver wants it). The IPOPT
    NLP appends the two slacks [s_eps, s_res]."""

    transcription = "multiple_shooting"

    def __init__(self, cfg: NMPCConfig):
        cfg.validate()
        self.N = int(cfg.nodes)
        self.substeps = int(cfg.rk4_substeps)
        self.n_rc, self.nx = int(cfg.battery_rc_states), cfg.nx
        self.nz = self.nx + NU
        self.layout = ParamLayout(self.N + 1)
        self.nw = (self.N + 1) * self.nx + self.N * NU
        self.structure = (self.transcription, self.N, self.substeps, self.nx)
        self._build()

    # indexing ------------------------------------------------------------------------------
    def ref_times(self, h: float) -> np.ndarray:
        return np.arange(self.N + 1) * h

    def node_times(self, h: float) -> np.ndarray:
        return np.arange(self.N + 1) * h

    def ix(self, k: int) -> slice:
        return slice(k * self.nz, k * self.nz + self.nx)

    def iu(self, k: int) -> slice:
        return slice(k * self.nz + self.nx, (k + 1) * self.nz)

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(X (N+1, nx), U (N, 4)) from a decision vector."""
        w = np.asarray(w, dtype=float).ravel()[: self.nw]
        body = w[: self.N * self.nz].reshape(self.N, self.nz)
        X = np.vstack([body[:, : self.nx], w[self.N * self.nz :][None, :]])
        return X, body[:, self.nx :].copy()

    def pack_w(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        return np.concatenate([np.hstack([X[: self.N], U]).ravel(), X[self.N]])

    def initial_guess(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x0 held over the horizon and ``u`` on every interval."""
        X = np.tile(np.asarray(x0, dtype=float), (self.N + 1, 1))
        U = np.tile(np.asarray(u, dtype=float), (self.N, 1))
        return self.pack_w(X, U)

    # symbolic functions ----------------------------------------------------------------------
    def _build(self):
        P, s, x, u, xref, l_track, rate = _stage_symbols(self.layout, self.nx)
        h = s["h"]
        track = s["w_track"] / s["track_scale"]
        wen = s["w_energy"] / s["energy_scale"]
        energy = h * rate
        l_stage = track * h * l_track + wen * energy
        z = ca.vertcat(x, u)
        # Gauss-Newton Hessian. The tracking part is exactly quadratic in (x, u) (q_err is linear
        # in q), so its Hessian is exact and PSD. The energy part contributes the diagonal of
        # its u-Hessian clipped at 0: the fitted current is convex in dF on [0, 1], and the
        # clip keeps a user fit that is not from making the QP non-convex; SOC cross terms are
        # dropped (the voltage moves < 0.1 % over a horizon).
        H_track = ca.hessian(track * h * l_track, z)[0]
        H_en = ca.diag(ca.fmax(ca.diag(ca.hessian(wen * energy, u)[0]), 0))
        H = H_track + ca.diagcat(ca.SX(self.nx, self.nx), H_en)
        cost = ca.Function(
            "ems_cost",
            [x, u, xref, P],
            [l_stage, ca.gradient(l_stage, z), H, energy, ca.gradient(energy, z), h * l_track],
            {"cse": True},
        )
        dyn = self._dynamics_linearization(P, s)
        Xm, Um, Rm, Pm = (ca.MX.sym(n, v.shape[0]) for n, v in
                          (("x", x), ("u", u), ("xref", xref), ("P", P)))  # fmt: skip
        self.f_stage = ca.Function(
            "ems_stage",
            [Xm, Um, Rm, Pm],
            [*dyn(Xm, Um, Pm), *cost(Xm, Um, Rm, Pm)],
            ["x", "u", "xref", "P"],
            ["xn", "A", "B", "l", "g", "H", "E", "dE", "l_track"],
        )
        # the two outputs the horizon's cost terms need, without the dynamics' Jacobians (a
        # map over f_stage would evaluate them: a generated function computes every output)
        cost_only = cost(Xm, Um, Rm, Pm)
        self.f_stage_cost = ca.Function("ems_stage_cost", [Xm, Um, Rm, Pm],
                                        [cost_only[3], cost_only[5]])  # fmt: skip

        l_term = s["mayer"] * l_nc(x, xref, s["Q"])
        self.f_term = ca.Function(
            "ems_term",
            [x, xref, P],
            [track * l_term, ca.gradient(track * l_term, x), ca.hessian(track * l_term, x)[0],
             l_term],
            ["x", "xref", "P"],
            ["l", "g", "H", "l_track"],
        )  # fmt: skip

    def _dynamics_linearization(self, P, s) -> ca.Function:
        """(x, u, P) -> (x_next, A, B) of the interval: ``substeps`` RK4 steps of the model, each
        with its own Jacobians, chained (A = A_S ... A_1, B = sum_j A_S..A_{j+1} B_j). The same
        numbers as differentiating the whole interval, but the generated C holds one substep's
        derivative code instead of S times it: the compile time grows superlinearly with the
        size of one function, and the battery makes the model several times larger.

        A substep's Jacobian is its forward sensitivity: RK4 applied to the variational
        equation S' = f_x S + [0 f_u], S(0) = [I 0] (for an explicit Runge-Kutta step this is
        exactly the derivative of the step), with the model's Jacobian at each stage. Its
        state entries are the plain RK4 step's operations, bit for bit. It is 27 % fewer
        operations than differentiating the substep's expression (11.0k vs 15.1k here), and the
        chain keeps the substep Jacobian's sparsity (A_S ... A_1 has the nonzeros of A_1: half
        the operations of a dense product).

        The pack voltage of each RK4 stage is a Newton iteration (energympc.battery.propulsion).
        The substep's Jacobians hold its iterate before the last step fixed (``v_hat``, one per
        stage, substituted afterwards): the implicit-function derivative dV = -g_z / g_V dz, to
        the residual of that iterate (below 1e-8 relative, tested), instead of the derivative
        of every step of the iteration. The values are the model's bit for bit."""
        nx, nz = self.nx, self.nz
        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u", NU)
        v_hat = ca.SX.sym("v_hat", 4)  # RK4: four stages
        y, vh = ca.SX.sym("y", nx), ca.SX.sym("vh")
        fy = M.dynamics(y, u, s["p"], s["wind"], vh)
        model = ca.Function("ems_model_jac", [y, u, P, vh],
                            [fy, ca.jacobian(fy, y), ca.jacobian(fy, u)])  # fmt: skip
        stages = []  # the state at which each stage evaluates the dynamics

        def f(Y, uu, *_):  # (state, vec(S)) -> (f, vec(f_x S + [0 f_u])); p, w are in P
            stages.append(Y[:nx])
            k, fx, fu = model(Y[:nx], uu, P, v_hat[len(stages) - 1])
            dk = ca.mtimes(fx, ca.reshape(Y[nx:], nx, nz)) + ca.horzcat(ca.SX(nx, nx), fu)
            return ca.vertcat(k, ca.vec(ca.densify(dk)))

        S0 = ca.densify(ca.horzcat(ca.SX.eye(nx), ca.SX(nx, NU)))
        X1 = M.rk4(f, ca.vertcat(x, ca.vec(S0)), u, s["p"], s["wind"], s["h"] / self.substeps, 1)
        S1 = ca.reshape(X1[nx:], nx, nz)
        x1, A, B = X1[:nx], ca.sparsify(S1[:, :nx]), ca.sparsify(S1[:, nx:])
        v = []  # stage i's iterate, through the stages before it
        for i, yi in enumerate(stages):
            vi = M.voltage_before_last_step(yi, u, s["p"])
            v.append(ca.substitute(vi, v_hat[:i], ca.vertcat(*v)) if i else vi)
        x1, A, B = ca.substitute([x1, A, B], [v_hat], [ca.vertcat(*v)])
        sub = ca.Function("ems_rk4_substep", [x, u, P], [x1, A, B], {"cse": True})
        # the chain rule as straight-line code over the nonzeros (CasADi's generic sparse product
        # in MX costs twice as much); the product of substep Jacobians keeps their sparsity
        Aj, Bj = ca.SX.sym("Aj", sub.sparsity_out(1)), ca.SX.sym("Bj", sub.sparsity_out(2))
        Ac, Bc = ca.SX.sym("A", sub.sparsity_out(1)), ca.SX.sym("B", sub.sparsity_out(2))
        An, Bn = ca.mtimes(Aj, Ac), ca.mtimes(Aj, Bc) + Bj
        if An.sparsity() != Ac.sparsity() or Bn.sparsity() != Bc.sparsity():  # a model whose
            Ac, Bc = ca.SX.sym("A", nx, nx), ca.SX.sym("B", nx, NU)  # products fill in: dense
            An, Bn = ca.mtimes(Aj, Ac), ca.mtimes(Aj, Bc) + Bj
        chain = ca.Function("ems_chain", [Aj, Bj, Ac, Bc], [An, Bn])
        Xm, Um, Pm = ca.MX.sym("x", nx), ca.MX.sym("u", NU), ca.MX.sym("P", P.shape[0])
        xk, A, B = sub(Xm, Um, Pm)
        if chain.sparsity_in(2).is_dense():
            A, B = ca.densify(A), ca.densify(B)
        for _ in range(self.substeps - 1):
            xk, Aj, Bj = sub(xk, Um, Pm)
            A, B = chain(Aj, Bj, A, B)
        return ca.Function("ems_dyn", [Xm, Um, Pm], [xk, ca.densify(A), ca.densify(B)])

    def _split(self, W, P):
        N = self.N
        body = ca.reshape(W[: N * self.nz], self.nz, N)
        Xref = ca.reshape(P[self.layout.slices["xref"]], NREF, N + 1)
        return body[: self.nx, :], body[self.nx :, :], W[N * self.nz : N * self.nz + self.nx], Xref

    def _mapped(self, W, P):
        X, U, xN, Xref = self._split(W, P)
        out = _per_stage(self.f_stage, self.N, X, U, Xref[:, : self.N], P)
        term = self.f_term(xN, Xref[:, self.N], P)
        return X, U, xN, out, term

    def nlp(self):
        """(w_ip, P, J, g) for nlpsol: w_ip = [w, s_eps, s_res, lifted substep states]; g =
        [defects, E - s_eps, soc_N + s_res]. The RK4 substeps of each interval are lifted
        (their intermediate states are variables tied by equality constraints): the same
        optimum as the un-lifted NLP, with derivatives 4x shallower, which is what keeps
        IPOPT's exact Hessian affordable."""
        N, S = self.N, self.substeps
        n_lift = N * (S - 1) * self.nx
        W = ca.SX.sym("w", self.nw + 2 + n_lift)
        P = ca.SX.sym("P", self.layout.size)
        s = self.layout.sym(P)
        Ps, ss, x, u, xref, l_track, rate = _stage_symbols(self.layout, self.nx)
        one = ca.Function(
            "rk4_one", [x, u, Ps], [M.rk4(M.dynamics, x, u, ss["p"], ss["wind"], ss["h"] / S, 1)]
        )
        lag = ca.Function("lag", [x, u, xref, Ps], [l_track, rate])
        track = s["w_track"] / s["track_scale"]
        wen = s["w_energy"] / s["energy_scale"]
        Xref = ca.reshape(P[self.layout.slices["xref"]], NREF, N + 1)
        J, E, g = 0, 0, []
        lift = self.nw + 2
        for k in range(N):
            xk, uk = W[self.ix(k)], W[self.iu(k)]
            lk, rk = lag(xk, uk, Xref[:, k], P)
            J += track * s["h"] * lk
            E += s["h"] * rk
            y = xk
            for j in range(S - 1):
                o = lift + (k * (S - 1) + j) * self.nx
                yj = W[o : o + self.nx]
                g.append(one(y, uk, P) - yj)
                y = yj
            g.append(one(y, uk, P) - W[self.ix(k + 1)])
        xN = W[self.ix(N)]
        s_eps, s_res = W[self.nw], W[self.nw + 1]
        J += track * s["mayer"] * l_nc(xN, Xref[:, N], s["Q"]) + wen * E
        J += s["rho"] * (s_eps + s_res)
        g.append(ca.vertcat(E - s_eps, xN[M.ISOC] + s_res))
        return W, P, J, ca.vertcat(*g)

    def lifted_guess(self, w: np.ndarray) -> np.ndarray:
        """Substep states for IPOPT's lifted NLP, linearly between the nodes of ``w``."""
        X, _ = self.unpack(w)
        S = self.substeps
        rows = [X[k] + (j + 1) / S * (X[k + 1] - X[k]) for k in range(self.N) for j in range(S - 1)]
        return np.concatenate(rows) if rows else np.zeros(0)

    def constraint_bounds(self, cfg: NMPCConfig) -> tuple[np.ndarray, np.ndarray]:
        n = self.N * self.substeps * self.nx
        eps, res = soft_constraint_bounds(cfg)
        return (np.concatenate([np.zeros(n), [-BIG, res]]),
                np.concatenate([np.zeros(n), [eps, BIG]]))  # fmt: skip

    def variable_bounds(self, cfg: NMPCConfig, x0: np.ndarray | None, slacks: bool = False):
        """(lbw, ubw): x_0 = x0, u bounds, z <= z_max on nodes 1..N (slacks >= 0 appended)."""
        lbx = np.full(self.nx, -BIG)
        ubx = np.full(self.nx, BIG)
        ubx[M.IP.start + 2] = cfg.z_max_m
        lbw = np.concatenate([np.tile(np.concatenate([lbx, cfg.u_lower]), self.N), lbx])
        ubw = np.concatenate([np.tile(np.concatenate([ubx, cfg.u_upper]), self.N), ubx])
        if x0 is not None:
            lbw[: self.nx] = ubw[: self.nx] = x0
        if slacks:  # IPOPT's vector: slacks, then the lifted substep states (free)
            n_lift = self.N * (self.substeps - 1) * self.nx
            lbw = np.concatenate([lbw, [0.0, 0.0], np.full(n_lift, -BIG)])
            ubw = np.concatenate([ubw, [BIG, BIG], np.full(n_lift, BIG)])
        return lbw, ubw

    def linearization_function(self) -> ca.Function:
        """``ems_lin``: (w, P) -> dense data of the Gauss-Newton QP at w (nz = nx + 4): defects
        b (nx x N), A (nx x nx N), B (nx x 4N), stage gradients g (nz x N) and Hessians H
        (nz x nz N), energy gradients dE (nz x N), terminal gN (nx), HN (nx x nx), E_tot, cost
        J (without the soft-constraint penalty). Layout = what riccati.c reads."""
        W = ca.MX.sym("w", self.nw)
        P = ca.MX.sym("P", self.layout.size)
        X, U, xN, st, term = self._mapped(W, P)
        xn, A, B, l, g, H, E, dE, _ = st
        b = xn - ca.horzcat(X[:, 1:], xN)
        V, dV, cur, dI = _per_stage(self._pack_map(), self.N, X, U, P)
        outs = [b, A, B, g, H, dE, term[1], term[2], ca.sum2(E), ca.sum2(l) + term[0],
                V, dV, cur, dI]  # fmt: skip
        return ca.Function("ems_lin", [W, P], [ca.densify(o) for o in outs], ["w", "P"],
                           ["b", "A", "B", "g", "H", "dE", "gN", "HN", "E", "J",
                            "V", "dV", "I", "dI"])  # fmt: skip

    def _pack_map(self) -> ca.Function:
        """(x, u, P) -> loaded cell voltage V [V] and pack current I [A] at a node under its
        input, with their gradients over z_k = (x_k, u_k) (:func:`_per_stage` maps it over the
        nodes 0..N-1): the pack output of the one model, which the QP's battery rows linearise
        (the limits on the predicted states)."""
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", NU)
        Ps = ca.SX.sym("P", self.layout.size)
        p = Ps[self.layout.slices["p"]]
        z = ca.vertcat(x, u)
        v_cell = M.terminal_voltage_v(x, u, p) / M.battery_symbols(p)["cells_series"]
        cur = M.current_a(x, u, p)
        f = ca.Function("ems_pack", [x, u, Ps],
                        [v_cell, ca.gradient(v_cell, z), cur, ca.gradient(cur, z)])  # fmt: skip
        return f

    def cost_terms_function(self) -> ca.Function:
        """(w, P) -> (J_track, J_energy): tracking cost sum h l + mayer l_nc (unweighted) and the
        energy used over the horizon in the selected measure."""
        W = ca.MX.sym("w", self.nw)
        P = ca.MX.sym("P", self.layout.size)
        X, U, xN, Xref = self._split(W, P)
        E, l_track = self.f_stage_cost.map(self.N, "serial")(X, U, Xref[:, : self.N], P)
        term = self.f_term(xN, Xref[:, self.N], P)
        return ca.Function("ems_cost_terms", [W, P], [ca.sum2(l_track) + term[3], ca.sum2(E)])


def _per_stage(f: ca.Function, n: int, *args):
    """f's outputs over n stages, horizontally concatenated (what ``f.map(n)`` returns): one
    call per stage on column k of each matrix argument; a column vector argument (P) is read
    by every call in place, where a map takes a repmat of n copies of it first."""
    calls = [f(*[a if a.shape[1] == 1 else a[:, k] for a in args]) for k in range(n)]
    return [ca.horzcat(*[c[i] for c in calls]) for i in range(f.n_out())]


# --------------------------------------------------------------------------------------------
