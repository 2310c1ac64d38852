"""The achievable optimum of a manoeuvre: the open-loop minimum-energy trajectory (issue 10, 4).

With perfect knowledge (nominal parameters, the manoeuvre's mean wind, the initial SOC) no
controller can fly the manoeuvre on less battery than the solution of

    min  E = integral V I dt                       (terminal energy [Wh], the pack's V and I)
    s.t. x_{k+1} = RK4(f, x_k, u_k)                (vehicle.model.dynamics: the full 16 states)
         x_0 = the manoeuvre's initial state at ``soc_pct``
         u_lo <= u_k <= u_hi,  p_z <= z_max        (input bounds, ground: constraints.yaml)
         |p_N - p_target| <= tolerance             (reached within the duration)
         |v_N| <= v_tol, |omega_N| <= w_tol, |vec(q_ref o conj q_N)| <= sin(att_tol / 2)
                                                   (at rest, upright at the reference attitude)

a multiple-shooting NLP over ``nodes`` intervals of ``duration / nodes`` (input held over each
interval, as a digital controller does), solved with IPOPT from several starts (hover held, a
straight-line guess, a caller's trajectory such as a closed-loop run). The energy of an interval is
the trapezoid of V I at its ends (the same rule as :func:`energympc.studies.measures.hover_use`, so
a hover manoeuvre gives the hover energy). The dynamics, current and voltage are
:func:`energympc.vehicle.model.get_model`'s functions; nothing is retyped here.

A local NLP solver gives a feasible trajectory of the model, so the result is *achievable* (an
upper bound on the true optimum); the convex relaxation of :mod:`energympc.studies.bound` gives the
lower bound.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import InputError
from ..vehicle import model as M
from ..vehicle.parameters import Params, load_constraints, load_params
from .measures import hover_use

#: a start whose plan has ||q_k| - 1| above this at some node is not feasible (see solve_optimum)
QUAT_NORM_TOL = 0.01


@dataclass
class OptimumProblem:
    """x0 (16,) [plant state], target [m, NED], q_ref (4,), duration [s], tolerance [m], wind."""

    x0: np.ndarray
    target_m: np.ndarray
    q_ref: np.ndarray
    duration_s: float
    tolerance_m: float = 0.1
    wind_mps: tuple = (0.0, 0.0, 0.0)


def problem_for_manoeuvre(man, params: Params, soc_pct: float | None = None) -> OptimumProblem:
    """The manoeuvre's start (at ``soc_pct``, default the parameters' initial SOC), target and
    final reference attitude, duration, tolerance and mean wind."""
    from ..simulation import initial_state

    x0 = np.asarray(man.x0(params), float)
    x0 = initial_state(params, x0[M.IP], x0[M.IQ], soc_pct=soc_pct)
    ref = man.reference()
    end = np.asarray(ref.states(man.duration_s), float).reshape(-1)
    wind = man.wind_model()
    wv = (0.0, 0.0, 0.0) if wind is None else tuple(float(v) for v in wind.mean_velocity_mps)
    return OptimumProblem(x0=x0, target_m=end[M.IP], q_ref=end[M.IQ],
                          duration_s=float(man.duration_s), tolerance_m=float(man.tolerance_m),
                          wind_mps=wv)  # fmt: skip


class OptimumNLP:
    """The NLP above for a fixed number of ``nodes`` and RK4 ``substeps`` (built once, reused
    for every start and every manoeuvre of the same duration grid)."""

    def __init__(self, nodes: int = 50, substeps: int = 2, *, max_iter: int = 400,
                 tol: float = 1e-7):  # fmt: skip
        if int(nodes) != nodes or nodes < 2:
            raise InputError("optimum: nodes expected an integer >= 2")
        self.N, self.S = int(nodes), int(substeps)
        mod = M.get_model()
        nx, nu, N = M.NX, M.NU, self.N
        X = ca.SX.sym("X", nx, N + 1)
        U = ca.SX.sym("U", nu, N)
        # parameters: p (NP), wind (3), h (1), x0 (nx), target (3), q_ref (4), tolerances (4)
        p = ca.SX.sym("p", M.NP)
        w = ca.SX.sym("w", 3)
        h = ca.SX.sym("h")
        x0 = ca.SX.sym("x0", nx)
        tgt = ca.SX.sym("tgt", 3)
        qr = ca.SX.sym("qr", 4)
        tols = ca.SX.sym("tols", 4)  # position [m], speed [m/s], rate [rad/s], sin(att/2)
        xs, us, ps, ws, hs = (ca.SX.sym(n, k) for n, k in
                              (("x", nx), ("u", nu), ("p", M.NP), ("w", 3), ("h", 1)))  # fmt: skip
        step = ca.Function("opt_step", [xs, us, ps, ws, hs],
                           [M.rk4(mod.f, xs, us, ps, ws, hs, self.S)])  # fmt: skip
        power = ca.Function("opt_power", [xs, us, ps],
                            [mod.voltage(xs, us, ps) * mod.current(xs, us, ps)])  # fmt: skip
        step_m = step.map(N)
        pw = power.map(N)
        xn = step_m(X[:, :N], U, ca.repmat(p, 1, N), ca.repmat(w, 1, N), ca.repmat(h, 1, N))
        p0 = pw(X[:, :N], U, ca.repmat(p, 1, N))
        p1 = pw(X[:, 1:], U, ca.repmat(p, 1, N))
        energy_j = ca.sum2(0.5 * h * (p0 + p1))
        xN = X[:, N]
        qe = M.quat_mul(qr, M.quat_conj(xN[M.IQ]))
        g = [
            ca.vec(xn - X[:, 1:]),  # defects (= 0)
            X[:, 0] - x0,  # initial state (= 0)
            ca.sumsqr(xN[M.IP] - tgt) - tols[0] ** 2,  # (<= 0) reached
            ca.sumsqr(xN[M.IV]) - tols[1] ** 2,  # at rest
            ca.sumsqr(xN[M.IW]) - tols[2] ** 2,
            ca.sumsqr(qe[1:4]) - tols[3] ** 2,  # upright, at the reference yaw
        ]
        self.n_eq = nx * (N + 1)
        self.z = ca.vertcat(ca.vec(X), ca.vec(U))
        self.P = ca.vertcat(p, w, h, x0, tgt, qr, tols)
        opts = {"expand": True, "print_time": False, "error_on_fail": False,
                "ipopt": {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": tol,
                          "acceptable_tol": 1e-5, "mu_strategy": "adaptive"}}  # fmt: skip
        # scaled objective (Wh x 100: O(1)) so IPOPT's tolerances mean something
        self.solver = ca.nlpsol("energympc_optimum", "ipopt",
                                {"x": self.z, "p": self.P, "f": energy_j / 36.0,
                                 "g": ca.vertcat(*g)}, opts)  # fmt: skip
        self.energy = ca.Function("opt_energy", [self.z, self.P], [energy_j])

    def unpack(self, z):
        z = np.asarray(z, float).ravel()
        nX = M.NX * (self.N + 1)
        return z[:nX].reshape(self.N + 1, M.NX), z[nX:].reshape(self.N, M.NU)

    def pack(self, X, U):
        return np.concatenate([np.asarray(X, float).ravel(), np.asarray(U, float).ravel()])


def _rollout(pv, x0, U, wind, h, substeps):
    """States from x0 under U with the model's RK4 (a dynamically consistent guess)."""
    mod = M.get_model()
    X = [np.asarray(x0, float)]
    for u in U:
        X.append(np.asarray(M.rk4(mod.f, X[-1], u, pv, np.asarray(wind), h, substeps)).ravel())
    return np.array(X)


def _guesses(nlp: OptimumNLP, prob: OptimumProblem, pv, h, extra, defaults: bool = True):
    """(name, X, U) starts: hover held at the start, a straight line (smoothstep) to the target
    at hover trim (unless not ``defaults``), and any caller trajectories resampled to the node
    grid."""
    N = nlp.N
    u_h = M.hover_trim(pv, prob.x0)
    X = np.tile(prob.x0, (N + 1, 1))
    U = np.tile(u_h, (N, 1))
    out = [("hover", X, U)]
    s = np.linspace(0.0, 1.0, N + 1)
    sm, dsm = 3 * s**2 - 2 * s**3, (6 * s - 6 * s**2) / prob.duration_s
    Xl = X.copy()
    d = prob.target_m - prob.x0[M.IP]
    Xl[:, M.IP] = prob.x0[M.IP] + sm[:, None] * d
    Xl[:, M.IV] = dsm[:, None] * d
    Xl[:, M.IQ] = prob.q_ref if np.linalg.norm(d) > 0 else prob.x0[M.IQ]
    Xl[0] = prob.x0
    out.append(("straight_line", Xl, U.copy()))
    if not defaults:
        out = []
    for name, t_s, X_run, U_run in extra:
        tn = np.arange(N + 1) * h
        Xr = np.column_stack([np.interp(tn, t_s, X_run[:, j]) for j in range(M.NX)])
        t_u = np.asarray(t_s, float)[: len(U_run)]  # inputs: one per interval (or per sample)
        Ur = np.column_stack([np.interp(tn[:N], t_u, U_run[:, j]) for j in range(M.NU)])
        Xr[0] = prob.x0
        out.append((name, _rollout(pv, prob.x0, Ur, prob.wind_mps, h, nlp.S), Ur))
        out.append((f"{name}_nodes", Xr, Ur))
    return out


def solve_optimum(prob: OptimumProblem, params: Params | None = None, *,
                  nlp: OptimumNLP | None = None, constraints=None, speed_tol_mps: float = 0.01,
                  rate_tol_radps: float = 0.02, attitude_tol_deg: float = 3.0,
                  starts=None, restarts: int = 1, default_starts: bool = True) -> dict:  # fmt: skip
    """Minimum terminal energy from every start; the best feasible one and what each start gave.

    ``starts``: extra (name, t_s (n,), X (n, 16), U (n, 4)) trajectories, e.g. a closed-loop run
    (``SimResult.df`` states and ``controls``) or the optimum at another SOC. A start that runs
    out of IPOPT iterations is continued ``restarts`` times from its last iterate (warm
    multipliers). ``default_starts=False`` tries the caller's starts only."""
    params = params or load_params()
    c = constraints if constraints is not None else load_constraints()
    nlp = nlp or OptimumNLP()
    T = float(prob.duration_s)
    if not (math.isfinite(T) and T > 0):
        raise InputError(f"optimum: duration expected a positive number of seconds, got {T}")
    pv = M.param_vector(params)
    h = T / nlp.N
    tols = [prob.tolerance_m, speed_tol_mps, rate_tol_radps,
            math.sin(math.radians(attitude_tol_deg) / 2)]  # fmt: skip
    P = np.concatenate([pv, prob.wind_mps, [h], prob.x0, prob.target_m, prob.q_ref, tols])
    big = 1e20
    lbx_x = np.full(M.NX, -big)
    ubx_x = np.full(M.NX, big)
    ubx_x[M.IP.start + 2] = c.z_max_m
    lbz = np.concatenate([np.tile(lbx_x, nlp.N + 1), np.tile(c.u_lower, nlp.N)])
    ubz = np.concatenate([np.tile(ubx_x, nlp.N + 1), np.tile(c.u_upper, nlp.N)])
    n_in = 4
    lbg = np.concatenate([np.zeros(nlp.n_eq), np.full(n_in, -big)])
    ubg = np.concatenate([np.zeros(nlp.n_eq), np.zeros(n_in)])
    results, best = [], None
    for name, X, U in _guesses(nlp, prob, pv, h, starts or (), default_starts):
        z0 = np.clip(nlp.pack(X, U), lbz, ubz)
        t0 = time.perf_counter()
        iters, warm = 0, {}
        for _ in range(1 + restarts):  # continue from the last iterate when out of iterations
            sol = nlp.solver(x0=z0, p=P, lbx=lbz, ubx=ubz, lbg=lbg, ubg=ubg, **warm)
            st = nlp.solver.stats()
            iters += int(st.get("iter_count", 0))
            z0 = np.asarray(sol["x"]).ravel()
            warm = {"lam_x0": sol["lam_x"], "lam_g0": sol["lam_g"]}
            if st.get("return_status") != "Maximum_Iterations_Exceeded":
                break
        z = np.asarray(sol["x"]).ravel()
        gval = np.asarray(sol["g"]).ravel()
        viol = max(float(np.max(np.abs(gval[: nlp.n_eq]))), float(np.max(gval[nlp.n_eq :])), 0.0)
        # RK4 does not keep |q| = 1 and a fast spin shrinks q (to 0.006 in a plan found on
        # relocate_2m): R(q) is then no rotation and the upright end constraint holds vacuously;
        # such a point satisfies the NLP but is not a flight of the vehicle
        q_err = float(np.max(np.abs(np.linalg.norm(nlp.unpack(z)[0][:, M.IQ], axis=1) - 1.0)))
        ok = bool(np.all(np.isfinite(z))) and viol < 1e-6 and q_err < QUAT_NORM_TOL
        e_wh = float(nlp.energy(z, P)) / 3600.0
        results.append({"start": name, "status": str(st.get("return_status")), "feasible": ok,
                        "energy_wh": e_wh, "iterations": iters,
                        "solve_s": time.perf_counter() - t0,
                        "max_violation": viol, "max_quat_norm_error": q_err})  # fmt: skip
        if ok and (best is None or e_wh < best[0]):
            best = (e_wh, name, z)
    hov = hover_use(params, T, prob.x0[M.ISOC])
    out = {"nodes": nlp.N, "dt_s": h, "soc_pct": float(prob.x0[M.ISOC]), "starts": results,
           "hover_energy_wh": hov["energy_wh"]}  # fmt: skip
    if best is None:
        out.update(energy_wh=None, best_start=None, energy_wh_above_hover=None,
                   reason="no start reached a feasible point (target out of reach in the "
                   "duration within the input bounds?)")  # fmt: skip
        return out
    X, U = nlp.unpack(best[2])
    mod = M.get_model()
    V = np.array([float(mod.voltage(X[k], U[min(k, nlp.N - 1)], pv)) for k in range(nlp.N + 1)])
    cur = np.array([float(mod.current(X[k], U[min(k, nlp.N - 1)], pv)) for k in range(nlp.N + 1)])
    out.update(
        energy_wh=best[0], best_start=best[1], energy_wh_above_hover=best[0] - hov["energy_wh"],
        final_position_error_m=float(np.linalg.norm(X[-1, M.IP] - prob.target_m)),
        min_cell_voltage_v=float(np.min(V)) / params.battery["cells"],
        peak_current_a=float(np.max(cur)), soc_final_pct=float(X[-1, M.ISOC]),
        t_s=np.arange(nlp.N + 1) * h, X=X, U=U,
    )  # fmt: skip
    return out


def optimum_for_manoeuvre(man, params: Params | None = None, soc_pct: float | None = None,
                          nodes: int = 50, **kw) -> dict:  # fmt: skip
    """:func:`solve_optimum` of a library manoeuvre at ``soc_pct``. Below a full pack, when no
    start reaches a feasible point (IPOPT runs out of iterations from the default starts at
    30 % SOC), the optimum of the full pack is solved and tried as a start as well."""
    params = params or load_params()
    nlp = kw.pop("nlp", None) or OptimumNLP(nodes)
    out = solve_optimum(problem_for_manoeuvre(man, params, soc_pct), params, nlp=nlp, **kw)
    if out["energy_wh"] is None and out["soc_pct"] < 100.0:
        full = optimum_for_manoeuvre(man, params, 100.0, nlp=nlp, **kw)
        if full["energy_wh"] is not None:
            tried = out["starts"]
            start = ("optimum_at_100pct", full["t_s"], full["X"], full["U"])
            kw["starts"] = [*kw.get("starts", ()), start]
            out = solve_optimum(problem_for_manoeuvre(man, params, soc_pct), params, nlp=nlp,
                                default_starts=False, **kw)  # fmt: skip
            out["starts"] = tried + out["starts"]
    return out


def summary(out: dict) -> dict:
    """The JSON-friendly part of a :func:`solve_optimum` result (no trajectories)."""
    return {k: v for k, v in out.items() if k not in ("t_s", "X", "U")}
