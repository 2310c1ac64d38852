"""Embedded real-time Gauss-Newton SQP (multiple shooting) with a structure-exploiting QP.

One compiled shared library holds the CasADi-generated linearisation ``ems_lin`` (dynamics
Jacobians, cost gradients and Gauss-Newton Hessians of all N intervals in one call, fixed dense
layout) and the QP that flies, ``riccati.c`` (Riccati recursion; primal-dual active set on the
input bounds, an exact dual active set on the rows: ground, cell voltage and pack current at every
node, SOC reserve, energy over the horizon; ``qp.c`` poses them): time O(N). Each SQP
iteration is two calls from Python: ``prepare`` (linearise at the current guess, independent of
the measured state) and ``feedback`` (the QP with x_0 = measured state). RTI = one iteration per
control step; converged = iterate until the step is below ``tol``.

Why not CasADi's hpipm plugin: its BLASFEO build costs ~0.22 ms per interior-point iteration at
N = 25, nx = 14 on this class of CPU and an IPM needs ~10 of them; the active-set Riccati needs one
to three factorisations per RTI step because the active set carries over from the previous step.
"""

from __future__ import annotations

import ctypes
import math
import time
from pathlib import Path

import numpy as np

from ..ocp import NU, MultipleShootingOCP, NMPCConfig
from . import codegen
from . import library as _library

STATUS = _library.STATUS  # the C status codes of energympc_nmpc.h, by name
# sizes and indices of energympc_qp.h (EMS_QP_NOPT, EMS_QP_NINFO, EMS_QI_*)
QP_NOPT, QP_NINFO = 11, 13
QI_ITER, QI_LAM_E, QI_LAM_DYN, QI_SLACK_V, QI_SLACK_I = 0, 2, 4, 7, 8
# rti.c's stalled(): a full step below STALL_STEPS tol that changes the merit by at most
# STALL_MERIT relative has converged at the rounding level (the same numbers as the C's)
STALL_STEPS, STALL_MERIT = 100.0, 1e-9


def _stalled(step: float, tol: float, phi0: float, phi1: float) -> bool:
    return step <= STALL_STEPS * tol and abs(phi1 - phi0) <= STALL_MERIT * max(abs(phi0), 1.0)


def n_candidates(ocp: MultipleShootingOCP) -> int:
    """EMS_NG of energympc_qp.h: the QP's row multipliers (asked of the compiled library)."""
    lib = ctypes.CDLL(str(_library.build_library(ocp)))
    return int(lib.emsqp_n_duals())


_DP = ctypes.POINTER(ctypes.c_double)
_IP = ctypes.POINTER(ctypes.c_int)


def solver_source(ocp: MultipleShootingOCP) -> str:
    """The complete C translation unit: generated model functions, QP, RTI loop, closed loop
    (the amalgamation of what ``energympc export-c`` writes)."""
    return _library.library_source(ocp)


def export_c(directory: str | Path, cfg: NMPCConfig | None = None) -> list[Path]:
    """Write the embedded solver as one C file (``energympc_nmpc.c``: model functions, QP, RTI
    loop) and ``ems_lin.c/.h`` alone to ``directory`` (``bench --emit-c``; the full project
    with a header, a Makefile and an example is ``energympc export-c``)."""
    from ..io.atomic import write_text

    cfg = cfg or NMPCConfig.from_constraints()
    ocp = MultipleShootingOCP(cfg)
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    target = d / "energympc_nmpc.c"
    write_text(target, solver_source(ocp))
    return [target, *codegen.export_c([ocp.linearization_function()], d, "ems_lin")]


class CompiledSQP:
    """ctypes wrapper of the compiled library for one OCP structure."""

    def __init__(self, ocp: MultipleShootingOCP):
        self.ocp = ocp
        lib = ctypes.CDLL(str(_library.build_library(ocp)))
        lib.emsqp_create.restype = ctypes.c_void_p
        lib.emsqp_free.argtypes = [ctypes.c_void_p]
        lib.emsqp_linearize.argtypes = [ctypes.c_void_p, _DP, _DP, _DP]
        lib.emsqp_penalty.argtypes = [ctypes.c_void_p, _DP, _DP]
        lib.emsqp_penalty.restype = ctypes.c_double
        lib.emsqp_solve.argtypes = [ctypes.c_void_p, _DP, _DP, _DP, _DP, _DP, _IP, _DP, _DP, _DP]
        lib.emsqp_costates.argtypes = [ctypes.c_void_p, _DP]
        lib.emsqp_shift_duals.argtypes = [_DP, ctypes.c_int]
        lib.emsqp_add_hessian.argtypes = [ctypes.c_void_p, _DP]
        self.lib = lib
        self.mem = ctypes.c_void_p(lib.emsqp_create())
        if not self.mem:
            raise RuntimeError("energympc: could not allocate the embedded solver memory")
        N = ocp.N
        # persistent buffers: Python writes into them, C reads/writes through fixed pointers
        self.w = np.zeros(ocp.nw)
        self.P = np.zeros(ocp.layout.size)
        self.x0 = np.zeros(ocp.nx)
        self.ulo = np.zeros(NU)
        self.uhi = np.zeros(NU)
        self.opt = np.zeros(QP_NOPT)
        self.act = np.zeros(N * NU, dtype=np.int32)
        self.lam = np.zeros(n_candidates(ocp))
        self.dw = np.zeros(ocp.nw)
        self.info = np.zeros(QP_NINFO)
        self.out = np.zeros(3)
        p = {k: getattr(self, k).ctypes.data_as(_DP) for k in
             ("w", "P", "x0", "ulo", "uhi", "opt", "lam", "dw", "info", "out")}  # fmt: skip
        self._prep_args = (self.mem, p["w"], p["P"], p["out"])
        self._pen_args = (self.mem, p["w"], p["opt"])
        self._fb_args = (self.mem, p["w"], p["x0"], p["ulo"], p["uhi"], p["opt"],
                         self.act.ctypes.data_as(_IP), p["lam"], p["dw"], p["info"])  # fmt: skip

    def __del__(self):
        try:
            self.lib.emsqp_free(self.mem)
        except AttributeError:  # __init__ stopped before the library or the memory existed
            pass

    def set_options(self, cfg: NMPCConfig, max_qp_iter: int = 100, tol: float = 1e-9):
        """The QP's options (EMS_QO_* of energympc_qp.h) from ``cfg``; infinite limits go as
        they are (the C reads |value| >= NO_LIMIT as none)."""
        self.ulo[:] = cfg.u_lower
        self.uhi[:] = cfg.u_upper
        self.opt[:] = [cfg.z_max_m, cfg.energy_eps, cfg.soc_reserve_pct, cfg.slack_penalty,
                       max_qp_iter, tol, max(cfg.hess_reg, 1e-12), cfg.v_min_cell_v, cfg.i_max_a,
                       cfg.battery_l1, cfg.battery_l2]  # fmt: skip

    def penalty(self) -> float:
        """The soft rows' penalty at the prepared point under the options (qp.c's, which the C
        SQP's merit function uses)."""
        return float(self.lib.emsqp_penalty(*self._pen_args))

    def prepare(self) -> int:
        """Linearise at self.w with self.P; self.out = [J, energy used, ||defects||_1]."""
        return self.lib.emsqp_linearize(*self._prep_args)

    def feedback(self) -> int:
        """QP at the prepared linearisation with x_0 = self.x0; step in self.dw."""
        return self.lib.emsqp_solve(*self._fb_args)

    def shift_duals(self, lam: np.ndarray, s: int) -> None:
        """The row multipliers ``lam`` moved ``s`` nodes earlier in place (riccati.c's)."""
        assert lam.dtype == np.float64 and lam.flags.c_contiguous and lam.size == self.lam.size
        self.lib.emsqp_shift_duals(lam.ctypes.data_as(_DP), int(s))

    def costates(self) -> np.ndarray:
        """Dynamics multipliers of the last QP, (nx, N): column k = lambda_{k+1}."""
        nx = self.ocp.nx
        out = np.zeros(nx * self.ocp.N)
        self.lib.emsqp_costates(self.mem, out.ctypes.data_as(_DP))
        return out.reshape(self.ocp.N, nx).T

    def add_hessian(self, H: np.ndarray) -> None:
        """Add (nz, nz N) stage-Hessian terms to the prepared linearisation."""
        buf = np.ascontiguousarray(np.asarray(H, dtype=float).T).ravel()  # blocks, col-major
        self.lib.emsqp_add_hessian(self.mem, buf.ctypes.data_as(_DP))


class EmbeddedSolver:
    """Gauss-Newton SQP on the compiled library: ``solve`` runs RTI (one iteration) or
    converged SQP; warm start = the primal guess, the input active set and the multipliers."""

    name = "sqp-rti/riccati-pdas"

    def __init__(self, ocp: MultipleShootingOCP):
        self.ocp = ocp
        self.lib = CompiledSQP(ocp)
        self._hdyn = None

    def _dynamics_curvature(self, P) -> np.ndarray:
        """sum_i lambda_{k+1,i} d2F_i/dz2 at the prepared point for every interval (nz, nz N):
        in-memory CasADi (only the converged mode's last iterations use it)."""
        if self._hdyn is None:
            import casadi as ca

            from ..ocp.stage import _stage_symbols
            from ..vehicle import model as M

            Ps, s, x, u, _, _, rate = _stage_symbols(self.ocp.layout, self.ocp.nx)
            lam = ca.SX.sym("lam", self.ocp.nx)
            lam_e = ca.SX.sym("lam_e")  # multiplier of the energy epsilon-constraint
            xn = M.rk4(M.dynamics, x, u, s["p"], s["wind"], s["h"], self.ocp.substeps)
            H = ca.hessian(ca.dot(lam, xn) + lam_e * s["h"] * rate, ca.vertcat(x, u))[0]
            self._hdyn = ca.Function("ems_hdyn", [x, u, lam, lam_e, Ps], [H]).map(self.ocp.N)
        X, U = self.ocp.unpack(self.lib.w)
        lam_e = float(self.lib.info[QI_LAM_E])
        return np.array(self._hdyn(X[:-1].T, U.T, self.lib.costates(), lam_e, P))

    def solve(self, x0, P, cfg, w, act=None, lam=None, *, max_iter=1, tol=1e-8, exact=True):
        """SQP from guess ``w``: ``max_iter == 1`` is one real-time iteration (full Gauss-Newton
        step). Otherwise iterate with a backtracking line search on the L1 merit function
        J + sigma ||defects||_1 + soft-constraint penalty until the full step is below ``tol``;
        once the step is below 3e-2 the curvature of the dynamics and of the energy constraint
        (exact Hessian) is added, because Gauss-Newton alone contracts slowly (or not at all) on
        this problem, whose dynamics multipliers are large (|lambda| ~ 30 at the benchmark's
        optimum). If the exact-Hessian QP cannot be factorised (not convex) the iteration
        falls back to Gauss-Newton.
        Returns dict(w, status, ok, iterations, qp_iterations, prep_ms, feedback_ms, cost,
        energy, act, lam, step)."""
        L = self.lib
        L.set_options(cfg)
        if act is not None:
            L.act[:] = act
        if lam is not None:
            L.lam[:] = lam
        np.copyto(L.P, P)
        np.copyto(L.x0, x0)
        np.copyto(L.w, w)
        prep_ms = fb_ms = 0.0
        status, it, qp_it, step, sigma, use_exact = "max_iter", 0, 0, np.inf, 1.0, exact
        exact = False
        t0 = time.perf_counter()
        bad = L.prepare() != 0
        prep_ms += (time.perf_counter() - t0) * 1e3
        for it in range(1, max_iter + 1):  # noqa: B007 (it is reported)
            if bad:
                status = "nonfinite"
                break
            t0 = time.perf_counter()
            act_saved = L.act.copy()
            flag = L.feedback()
            if flag == 4 and exact:  # exact Hessian not convex here: Gauss-Newton step
                exact = False
                L.act[:] = act_saved
                L.prepare()
                flag = L.feedback()
            fb_ms += (time.perf_counter() - t0) * 1e3
            qp_it += int(L.info[QI_ITER])
            if flag:
                status = STATUS.get(flag, "qp_failed")
                break
            if max_iter == 1:  # real-time iteration: full step, no globalisation
                L.w += L.dw
                step = float(np.max(np.abs(L.dw)))
                status = "ok"
                break
            step = float(np.max(np.abs(L.dw)))
            if step < tol:
                L.w += L.dw
                L.prepare()
                status = "ok"
                break
            sigma = max(sigma, 1.5 * float(L.info[QI_LAM_DYN]))
            w0, dw = L.w.copy(), L.dw.copy()
            phi0 = self._merit(cfg, w0, sigma)
            t0 = time.perf_counter()
            alpha, accepted, phi1 = 1.0, False, math.nan
            for ls in range(16):
                np.copyto(L.w, w0 + alpha * dw)
                bad = L.prepare() != 0
                phi = math.nan if bad else self._merit(cfg, L.w, sigma)
                phi1 = phi if ls == 0 else phi1
                # non-increase of the merit (a relative Armijo margin stalls near the optimum,
                # where the decrease per step is at the rounding level)
                if not bad and phi <= phi0 + 1e-13 * abs(phi0):
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted:  # as rti.c: back to the last accepted iterate
                np.copyto(L.w, w0)
                bad = L.prepare() != 0
                # converged at the rounding level (rti.c stalled), or a failed line search
                status = "ok" if _stalled(step, tol, phi0, phi1) else "line_search"
                break
            exact = use_exact and step < 3e-2
            if exact and not bad:
                L.add_hessian(self._dynamics_curvature(P))
            prep_ms += (time.perf_counter() - t0) * 1e3
        ok = status == "ok" and bool(np.all(np.isfinite(L.w)))
        if not ok and status == "ok":
            status = "nonfinite"
        return dict(
            w=L.w.copy(), status=status, ok=ok, iterations=it, qp_iterations=qp_it,
            prep_ms=prep_ms, feedback_ms=fb_ms, cost=float(L.out[0]), energy=float(L.out[1]),
            act=L.act.copy(), lam=L.lam.copy(), step=step,
            slack_v=float(L.info[QI_SLACK_V]), slack_i=float(L.info[QI_SLACK_I]),
        )  # fmt: skip

    def _merit(self, cfg, w, sigma):
        L = self.lib
        return float(L.out[0] + sigma * L.out[2] + L.penalty())

    def evaluate(self, P, w) -> tuple[float, float]:
        """(J without penalty, energy used) at w."""
        L = self.lib
        np.copyto(L.P, P)
        np.copyto(L.w, w)
        L.prepare()
        return float(L.out[0]), float(L.out[1])


# --------------------------------------------------------------------------------------------
class EmsInfo(ctypes.Structure):
    """``ems_info`` of energympc_nmpc.h."""

    _fields_ = [(n, ctypes.c_int) for n in ("status", "qp_status", "cold_start", "iterations",
                                             "qp_iterations", "plan_valid", "fly",
                                             "qp_dual_iterations", "factorizations")] + [
        (n, ctypes.c_double) for n in ("prep_ms", "feedback_ms", "cost", "energy", "step",
                                       "t_plan", "plan_age_s", "slack_v", "slack_i", "slack_e",
                                       "slack_r", "v_cell_plan")]  # fmt: skip


_LIBS: dict[str, ctypes.CDLL] = {}


def load_library(ocp: MultipleShootingOCP) -> ctypes.CDLL:
    """The compiled RTI library of ``ocp`` (loaded once per process and path)."""
    so = str(_library.build_library(ocp))
    lib = _LIBS.get(so)
    if lib is None:
        lib = ctypes.CDLL(so)
        vp, d, i = ctypes.c_void_p, ctypes.c_double, ctypes.c_int
        sig = {
            "ems_create": ([], vp), "ems_free": ([vp], None), "ems_reset": ([vp], None),
            "ems_set_params": ([vp, vp], i), "ems_set_input_bounds": ([vp, vp, vp], i),
            "ems_set_limits": ([vp, d, d, d], i), "ems_set_initial_input": ([vp, vp], i),
            "ems_set_options": ([vp, i, d], i), "ems_set_qp_options": ([vp, i, d, d], i),
            "ems_set_state": ([vp, vp], i), "ems_set_reference": ([vp, vp], i),
            "ems_prepare": ([vp, d], i), "ems_feedback": ([vp], i), "ems_step": ([vp, d], i),
            "ems_step_measured": ([vp, d, vp, vp], i), "ems_plan": ([vp], vp),
            "ems_iterate": ([vp], vp), "ems_workspace_size": ([], ctypes.c_size_t),
            "ems_init": ([vp, ctypes.c_size_t], vp), "ems_plan_cost_terms": ([vp, vp], i),
            "ems_set_param_block": ([vp, i, i, vp], i),
            "ems_u0": ([vp], vp), "ems_last_info": ([vp], vp), "ems_params": ([vp], vp),
            "ems_closed_loop": ([vp, vp, vp], i),
            "ems_set_battery_limits": ([vp, d, d, d, d], i),
            "ems_set_max_plan_age": ([vp, d], i), "ems_set_clock": ([vp, vp], None),
            "ems_set_realtime_cold": ([vp, i, d], i),
        }  # fmt: skip
        for name, (args, res) in sig.items():
            f = getattr(lib, name)
            f.argtypes, f.restype = args, res
        _LIBS[so] = lib
    return lib


class RTISolver:
    """The C RTI loop of ``rti.c`` (energympc_nmpc.h) behind ctypes: one call per control step
    (:meth:`step`); the plan, u0 and the info are read in place (no copy, no call)."""

    name = "sqp-rti/riccati-pdas"

    def __init__(self, ocp: MultipleShootingOCP):
        self.ocp = ocp
        self.lib = load_library(ocp)
        self.mem = self.lib.ems_create()
        if not self.mem:
            raise RuntimeError("energympc: could not allocate the embedded NMPC workspace")
        # the core makes no system call: its timings come through the hook (ems_platform.c)
        self.lib.ems_set_clock(self.mem, ctypes.cast(self.lib.ems_clock_monotonic_ms,
                                                     ctypes.c_void_p))  # fmt: skip
        self._x = np.zeros(ocp.nx)
        self._xref = np.zeros(ocp.layout.slices["xref"].stop - ocp.layout.slices["xref"].start)
        self._px, self._pxref = self._x.ctypes.data, self._xref.ctypes.data
        as_array = np.ctypeslib.as_array
        self.plan = as_array(ctypes.cast(self.lib.ems_plan(self.mem), _DP), (ocp.nw,))
        self.iterate = as_array(ctypes.cast(self.lib.ems_iterate(self.mem), _DP), (ocp.nw,))
        self.u0 = as_array(ctypes.cast(self.lib.ems_u0(self.mem), _DP), (NU,))
        self.P = as_array(ctypes.cast(self.lib.ems_params(self.mem), _DP), (ocp.layout.size,))
        self.info = EmsInfo.from_address(self.lib.ems_last_info(self.mem))
        self._step = self.lib.ems_step_measured

    def __del__(self):
        try:
            self.lib.ems_free(self.mem)
        except AttributeError:  # __init__ stopped before the library or the memory existed
            pass

    def _check(self, status: int, what: str) -> None:
        if status:
            raise ValueError(f"energympc: C setter {what} rejected its input ({STATUS[status]})")

    def configure(self, cfg: NMPCConfig, pv: np.ndarray, u_init: np.ndarray, *,
                  cold_iterations: int = 50, tol: float = 1e-6, max_qp_iter: int = 100,
                  qp_tol: float = 1e-9) -> None:  # fmt: skip
        """All runtime settings (weights, bounds, model, energy options): ParamLayout.pack with
        a zero reference (set per step), input bounds, limits, cold-start and QP options."""
        L, lib, m = self.ocp.layout, self.lib, self.mem
        P = np.ascontiguousarray(L.pack(cfg, pv, np.zeros((L.n_ref, 13)), cfg.h))
        P[L.slices["xref"]] = self._xref  # keep the last reference
        self._check(lib.ems_set_params(m, P.ctypes.data), "ems_set_params")
        lo = np.ascontiguousarray(cfg.u_lower, float)
        hi = np.ascontiguousarray(cfg.u_upper, float)
        self._check(lib.ems_set_input_bounds(m, lo.ctypes.data, hi.ctypes.data), "bounds")
        self._check(lib.ems_set_limits(m, cfg.z_max_m, cfg.energy_eps, cfg.soc_reserve_pct),
                    "ems_set_limits")  # fmt: skip
        u = np.ascontiguousarray(u_init, float)
        self._check(lib.ems_set_initial_input(m, u.ctypes.data), "ems_set_initial_input")
        self._check(lib.ems_set_options(m, int(cold_iterations), float(tol)), "ems_set_options")
        self._check(lib.ems_set_qp_options(m, int(max_qp_iter), float(qp_tol),
                                           max(cfg.hess_reg, 1e-12)), "qp options")  # fmt: skip
        self.set_battery_limits(cfg)
        self._check(lib.ems_set_max_plan_age(m, cfg.plan_age_limit_s), "ems_set_max_plan_age")
        realtime = int(cfg.cold_start == "realtime")
        self._check(lib.ems_set_realtime_cold(m, realtime, cfg.cold_settle_m), "realtime cold")

    def set_battery_limits(self, cfg: NMPCConfig) -> None:
        """The QP's cell-voltage and current rows alone (what a per-step margin changes)."""
        self._check(
            self.lib.ems_set_battery_limits(
                self.mem, cfg.v_min_cell_v, cfg.i_max_a, cfg.battery_l1, cfg.battery_l2
            ),
            "ems_set_battery_limits",
        )

    def reset(self) -> None:
        self.lib.ems_reset(self.mem)

    def step(self, t: float, x: np.ndarray, xref: np.ndarray | None) -> int:
        """One control step in C: state (the OCP's nx entries; a longer plant state gives its
        first nx), reference ((N+1) x 13, or None: keep), RTI step."""
        self._x[:] = x[: self._x.size]
        if xref is None:
            return self._step(self.mem, t, self._px, None)
        self._xref[:] = xref.ravel()
        return self._step(self.mem, t, self._px, self._pxref)
