"""The tracking + energy OCP of the NMPC (report eq. 14-19) and its two transcriptions.

Cost (report eq. 14/16 with the hover offset ``u_s`` of 3.1), per node k::

    l_nc(x)  = e' diag(Q) e,  e = [v_ref - v, w_ref - w, p_ref - p, q_ref o conj(q) - (1,0,0,0)]
    l(x, u)  = l_nc(x) + (u - u_s)' diag(R) (u - u_s)
    J_track  = sum_k h l(x_k, u_k) + mayer_factor l_nc(x_N)
    J        = w_track J_track / track_scale + w_energy J_energy / energy_scale
               + rho (s_eps + s_res)

``J_energy = sum_k E_k`` is the energy used over the horizon in the selected measure (SOC drop [%],
charge [mAh], energy at the terminals [Wh] or internal losses [Wh]), ``E_k = h * rate(x_k, u_k)``
(left-point: the pack state moves little over one interval). The epsilon-constraint
``J_energy <= eps`` and the battery reserve ``soc_N >= reserve`` are soft: slacks ``s >= 0`` with an
exact L1 penalty ``rho`` (the embedded QP caps their multipliers at rho, which is the same thing),
so the problem is always feasible and the constraints hold exactly whenever they can.

Constraints (eq. 15): input bounds on every interval, ``z <= z_max`` on nodes 1..N, x_0 = measured.
The dynamics are :func:`energympc.model.dynamics` and nothing else.

Everything numeric (weights, bounds, horizon length, references, model parameters, wind, energy
options) is a runtime parameter: only the number of nodes, RK4 substeps, transcription and
collocation degree fix the structure. ``NMPCConfig.tuning`` holds what changes rarely (the report's
update_config_params), the reference is passed per call (update_tuning_params in the report's
naming is the other way round; we follow what the values are, not the names).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import model as M
from .battery import thevenin
from .errors import InputError
from .parameters import Constraints, load_constraints

NX, NU = M.NX, M.NU  # the plant's state count; an OCP's own is ``ocp.nx`` (battery_rc_states)
NZ = NX + NU
NREF = 13
ENERGY_MEASURES = ("soc_pct", "charge_mah", "energy_wh", "loss_wh")
TRANSCRIPTIONS = ("multiple_shooting", "radau")
BIG = 1e8  # stands for +inf in bounds that the QP solver sees


@dataclass
class NMPCConfig:
    """Tuning and structure of the NMPC. Structural fields (changing them rebuilds the solver):
    ``nodes``, ``rk4_substeps``, ``transcription``, ``radau_degree``, ``battery_rc_states``. All
    others are runtime.

    ``battery_rc_states``: RC voltages in the OCP's state, ``nx = 14 + battery_rc_states``; the
    default is the plant's full battery state (16). 0 is the report's 14-state OCP (13 rigid
    body + SOC, terminal voltage OCV - I R0): the model of :func:`energympc.model.get_model`
    with ``n_rc = 0``, which is the full model with the RC voltages held at 0."""

    horizon_s: float = 2.0
    nodes: int = 25
    rk4_substeps: int = 4
    transcription: str = "multiple_shooting"
    radau_degree: int = 4
    battery_rc_states: int = M.MAX_RC
    Q: tuple = (1, 1, 1, 1, 1, 1, 10, 10, 10, 10, 10, 10, 10)
    R: tuple = (1, 1, 1, 1)
    mayer_factor: float = 10.0
    u_s: tuple = (0.0, 0.0, 0.5, 0.0)
    u_lower: tuple = (-1.0, -1.0, 0.0, -1.0)
    u_upper: tuple = (1.0, 1.0, 1.0, 1.0)
    z_max_m: float = 0.0
    wind_mps: tuple = (0.0, 0.0, 0.0)
    # energy hooks (issue 5); the defaults make them inactive
    w_track: float = 1.0
    w_energy: float = 0.0
    energy_measure: str = "energy_wh"  # terminal energy integral V I dt (issue 10)
    track_scale: float = 1.0
    energy_scale: float = 1.0
    # energy used over the horizon <= eps (selected measure). In closed loop a plan can meet it
    # by dipping thrust at the horizon end; `energympc pareto` caps u_upper[2] instead.
    energy_eps: float = math.inf
    soc_reserve_pct: float = -math.inf  # SOC at the end of the horizon >= reserve
    slack_penalty: float = 1e4  # exact L1 penalty rho of the soft constraints
    # battery limits (issue 10), applied by the controller as a throttle bound recomputed every
    # step (energympc.nmpc): loaded cell voltage >= v_min_cell_v [V], pack current <= i_max_a [A]
    v_min_cell_v: float = -math.inf
    i_max_a: float = math.inf
    hess_reg: float = 1e-8  # Levenberg term added to the QP Hessian (keeps the Riccati PD)
    extra: dict = field(default_factory=dict)

    STRUCTURAL = ("nodes", "rk4_substeps", "transcription", "radau_degree", "battery_rc_states")

    @classmethod
    def from_constraints(cls, constraints: Constraints | None = None, **overrides) -> NMPCConfig:
        """Config from ``constraints.yaml`` (bounds + ``nmpc`` tuning), then ``overrides``."""
        c = constraints if constraints is not None else load_constraints()
        n = c.nmpc
        q = n["Q"]
        cfg = cls(
            horizon_s=n["horizon_s"],
            nodes=n["nodes"],
            rk4_substeps=n["rk4_substeps"],
            Q=tuple(q["v"] + q["w"] + q["p"] + q["q"]),
            R=tuple(n["R"]),
            mayer_factor=n["mayer_factor"],
            u_s=tuple(n["u_s"]),
            u_lower=tuple(c.u_lower),
            u_upper=tuple(c.u_upper),
            z_max_m=c.z_max_m,
        )
        return cfg.replace(**overrides)

    def replace(self, **changes) -> NMPCConfig:
        bad = [k for k in changes if k not in {f.name for f in dataclasses.fields(self)}]
        if bad:
            raise InputError(f"NMPCConfig: unknown key '{bad[0]}'")
        out = dataclasses.replace(self, **changes)
        out.validate()
        return out

    def validate(self) -> None:
        def vec(name, n):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise InputError(f"NMPCConfig: key '{name}': expected {n} finite numbers")
            return v

        if not (self.horizon_s > 0 and math.isfinite(self.horizon_s)):
            raise InputError("NMPCConfig: key 'horizon_s': expected a positive number")
        if int(self.nodes) != self.nodes or self.nodes < 2:
            raise InputError("NMPCConfig: key 'nodes': expected an integer >= 2")
        if int(self.rk4_substeps) != self.rk4_substeps or self.rk4_substeps < 1:
            raise InputError("NMPCConfig: key 'rk4_substeps': expected an integer >= 1")
        if self.transcription not in TRANSCRIPTIONS:
            raise InputError(f"NMPCConfig: key 'transcription': expected one of {TRANSCRIPTIONS}")
        if self.radau_degree not in (1, 2, 3, 4, 5, 6, 7, 8, 9):
            raise InputError("NMPCConfig: key 'radau_degree': expected an integer in [1, 9]")
        n_rc = self.battery_rc_states
        if (
            isinstance(n_rc, bool)
            or not isinstance(n_rc, numbers.Integral)
            or not (0 <= n_rc <= M.MAX_RC)
        ):
            raise InputError(
                f"NMPCConfig: key 'battery_rc_states': expected an integer in [0, {M.MAX_RC}]"
            )
        if self.energy_measure not in ENERGY_MEASURES:
            raise InputError(f"NMPCConfig: key 'energy_measure': expected one of {ENERGY_MEASURES}")
        if np.any(vec("Q", 13) < 0) or np.any(vec("R", 4) < 0):
            raise InputError("NMPCConfig: keys 'Q', 'R': expected non-negative weights")
        lo, hi = vec("u_lower", 4), vec("u_upper", 4)
        vec("u_s", 4), vec("wind_mps", 3)
        if np.any(lo > hi):
            raise InputError("NMPCConfig: keys 'u_lower', 'u_upper': expected lower <= upper")
        for k in ("mayer_factor", "w_track", "w_energy", "slack_penalty", "hess_reg"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"NMPCConfig: key '{k}': expected a finite number >= 0")
        for k in ("track_scale", "energy_scale"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"NMPCConfig: key '{k}': expected a positive number")
        if math.isnan(self.energy_eps) or math.isnan(self.soc_reserve_pct):
            raise InputError("NMPCConfig: keys 'energy_eps', 'soc_reserve_pct': not a number")
        if math.isnan(self.v_min_cell_v) or self.v_min_cell_v >= 5.0:
            raise InputError("NMPCConfig: key 'v_min_cell_v': expected a cell voltage < 5 V")
        if not self.i_max_a > 0:
            raise InputError("NMPCConfig: key 'i_max_a': expected a positive current [A]")
        if not math.isfinite(self.z_max_m):
            raise InputError("NMPCConfig: key 'z_max_m': expected a finite number")

    @property
    def h(self) -> float:
        return self.horizon_s / self.nodes

    @property
    def nx(self) -> int:
        """States of the OCP: 14 + battery_rc_states."""
        return M.NX_BASE + int(self.battery_rc_states)


# --------------------------------------------------------------------------------------------
class ParamLayout:
    """Named slices of the runtime parameter vector shared by every solver of one structure."""

    def __init__(self, n_ref: int):
        self.n_ref = n_ref
        sizes = [
            ("h", 1), ("xref", n_ref * NREF), ("Q", 13), ("R", 4), ("mayer", 1), ("u_s", 4),
            ("p", M.NP), ("wind", 3), ("w_track", 1), ("w_energy", 1),
            ("measure", len(ENERGY_MEASURES)), ("track_scale", 1), ("energy_scale", 1),
            ("rho", 1), ("reg", 1),
        ]  # fmt: skip
        self.slices, i = {}, 0
        for name, n in sizes:
            self.slices[name] = slice(i, i + n)
            i += n
        self.size = i

    def pack(self, cfg: NMPCConfig, pv: np.ndarray, x_ref: np.ndarray, h: float) -> np.ndarray:
        """Numeric parameter vector from a config, model parameters ``pv`` and ``x_ref``."""
        x_ref = np.asarray(x_ref, dtype=float)
        if x_ref.shape != (self.n_ref, NREF):
            raise InputError(
                f"reference: expected x_ref of shape ({self.n_ref}, 13), got {x_ref.shape}"
            )
        out = np.empty(self.size)
        s = self.slices
        out[s["h"]] = h
        out[s["xref"]] = x_ref.ravel()  # row-major: node after node
        out[s["Q"]] = cfg.Q
        out[s["R"]] = cfg.R
        out[s["mayer"]] = cfg.mayer_factor
        out[s["u_s"]] = cfg.u_s
        out[s["p"]] = pv
        out[s["wind"]] = cfg.wind_mps
        out[s["w_track"]] = cfg.w_track
        out[s["w_energy"]] = cfg.w_energy
        out[s["measure"]] = [float(cfg.energy_measure == m) for m in ENERGY_MEASURES]
        out[s["track_scale"]] = cfg.track_scale
        out[s["energy_scale"]] = cfg.energy_scale
        out[s["rho"]] = cfg.slack_penalty
        out[s["reg"]] = cfg.hess_reg
        return out

    def sym(self, P):
        """Dict of symbolic pieces of parameter vector ``P`` (SX or MX)."""
        return {k: P[s] for k, s in self.slices.items()}


# --------------------------------------------------------------------------------------------
# Symbolic building blocks
def tracking_error(x, xref):
    """Residual e of eq. 17-19 (13,): velocity, rate, position differences and q_err."""
    q_err = M.quat_mul(xref[9:13], M.quat_conj(x[M.IQ])) - ca.vertcat(1, 0, 0, 0)
    return ca.vertcat(xref[0:9] - x[0:9], q_err)


def l_nc(x, xref, Q):
    """Non-control cost e' diag(Q) e (eq. 16 without the input term)."""
    e = tracking_error(x, xref)
    return ca.dot(Q * e, e)


def energy_rate(x, u, p, measure):
    """Energy rate per second in the selected measure (one-hot ``measure`` over
    :data:`ENERGY_MEASURES`: SOC drop [%], charge [mAh], energy at the terminals [Wh], internal
    losses [Wh]), from the model's pack operating point."""
    V, cur, _, _ = M.operating_point(x, u, p)
    soc, v_rc = M.battery_state(x)
    bs = M.battery_symbols(p)
    soc_drop = -thevenin.soc_rate_pct_per_s(cur, bs)  # %/s
    mah = cur / 3.6  # mAh/s
    wh = V * cur / 3600.0  # Wh/s
    loss = thevenin.loss_power_w(soc, v_rc, cur, bs) / 3600.0  # Wh/s
    return measure[0] * soc_drop + measure[1] * mah + measure[2] * wh + measure[3] * loss


def _stage_symbols(layout, nx: int = NX):
    P = ca.SX.sym("P", layout.size)
    s = layout.sym(P)
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", NU)
    xref = ca.SX.sym("xref", NREF)
    du = u - s["u_s"]
    l_track = l_nc(x, xref, s["Q"]) + ca.dot(s["R"] * du, du)  # l(x, u) of eq. 16
    rate = energy_rate(x, u, s["p"], s["measure"])
    return P, s, x, u, xref, l_track, rate


def soft_constraint_bounds(cfg: NMPCConfig) -> tuple[float, float]:
    """(eps, reserve) with +-inf replaced by the solver's BIG."""
    eps = cfg.energy_eps if math.isfinite(cfg.energy_eps) else BIG
    res = cfg.soc_reserve_pct if math.isfinite(cfg.soc_reserve_pct) else -BIG
    return min(eps, BIG), max(res, -BIG)


# --------------------------------------------------------------------------------------------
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

        The pack voltage of each RK4 stage is a Newton iteration (energympc.battery.propulsion).
        The substep's Jacobians hold its iterate before the last step fixed (``v_hat``, one per
        stage, substituted afterwards): the implicit-function derivative dV = -g_z / g_V dz, to
        the residual of that iterate (below 1e-8 relative, tested), instead of the derivative
        of every step of the iteration. The values are the model's bit for bit; the substep's
        C runs 30 % faster (3.4 vs 4.9 us here)."""
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", NU)
        v_hat = ca.SX.sym("v_hat", 4)  # RK4: four stages
        stages = []  # the state at which each stage evaluates the dynamics

        def f(y, uu, pp, ww):
            stages.append(y)
            return M.dynamics(y, uu, pp, ww, v_hat[len(stages) - 1])

        x1 = M.rk4(f, x, u, s["p"], s["wind"], s["h"] / self.substeps, 1)
        A, B = ca.jacobian(x1, x), ca.jacobian(x1, u)
        v = []  # stage i's iterate, through the stages before it
        for i, y in enumerate(stages):
            vi = M.voltage_before_last_step(y, u, s["p"])
            v.append(ca.substitute(vi, v_hat[:i], ca.vertcat(*v)) if i else vi)
        x1, A, B = ca.substitute([x1, A, B], [v_hat], [ca.vertcat(*v)])
        sub = ca.Function("ems_rk4_substep", [x, u, P], [x1, A, B], {"cse": True})
        # the chain rule as straight-line code over the substep Jacobian's nonzeros (CasADi's
        # generic sparse product in MX costs twice as much)
        Aj, Bj = ca.SX.sym("Aj", sub.sparsity_out(1)), ca.SX.sym("Bj", sub.sparsity_out(2))
        Ac, Bc = ca.SX.sym("A", self.nx, self.nx), ca.SX.sym("B", self.nx, NU)
        chain = ca.Function("ems_chain", [Aj, Bj, Ac, Bc],
                            [ca.mtimes(Aj, Ac), ca.mtimes(Aj, Bc) + Bj])  # fmt: skip
        Xm, Um, Pm = ca.MX.sym("x", self.nx), ca.MX.sym("u", NU), ca.MX.sym("P", P.shape[0])
        xk, A, B = sub(Xm, Um, Pm)
        A, B = ca.densify(A), ca.densify(B)
        for _ in range(self.substeps - 1):
            xk, Aj, Bj = sub(xk, Um, Pm)
            A, B = chain(Aj, Bj, A, B)
        return ca.Function("ems_dyn", [Xm, Um, Pm], [xk, A, B])

    def _split(self, W, P):
        N = self.N
        body = ca.reshape(W[: N * self.nz], self.nz, N)
        Xref = ca.reshape(P[self.layout.slices["xref"]], NREF, N + 1)
        return body[: self.nx, :], body[self.nx :, :], W[N * self.nz : N * self.nz + self.nx], Xref

    def _mapped(self, W, P):
        X, U, xN, Xref = self._split(W, P)
        out = self.f_stage.map(self.N, "serial")(X, U, Xref[:, : self.N], P)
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
        outs = [b, A, B, g, H, dE, term[1], term[2], ca.sum2(E), ca.sum2(l) + term[0]]
        return ca.Function("ems_lin", [W, P], [ca.densify(o) for o in outs], ["w", "P"],
                           ["b", "A", "B", "g", "H", "dE", "gN", "HN", "E", "J"])  # fmt: skip

    def cost_terms_function(self) -> ca.Function:
        """(w, P) -> (J_track, J_energy): tracking cost sum h l + mayer l_nc (unweighted) and the
        energy used over the horizon in the selected measure."""
        W = ca.MX.sym("w", self.nw)
        P = ca.MX.sym("P", self.layout.size)
        _, _, _, st, term = self._mapped(W, P)
        return ca.Function("ems_cost_terms", [W, P], [ca.sum2(st[8]) + term[3], ca.sum2(st[6])])


# --------------------------------------------------------------------------------------------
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


def build_ocp(cfg: NMPCConfig):
    """The transcription object selected by ``cfg.transcription``."""
    return RadauOCP(cfg) if cfg.transcription == "radau" else MultipleShootingOCP(cfg)
