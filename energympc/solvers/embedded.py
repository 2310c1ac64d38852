"""Embedded real-time Gauss-Newton SQP (multiple shooting) with a structure-exploiting QP.

One compiled shared library holds the CasADi-generated linearisation ``ems_lin`` (dynamics
Jacobians, cost gradients and Gauss-Newton Hessians of all N intervals in one call, fixed dense
layout) and the Riccati QP solver of ``riccati.c`` (primal-dual active set on the input boxes,
dual Schur complement for the ground, energy and reserve constraints): time O(N). Each SQP
iteration is two calls from Python: ``prepare`` (linearise at the current guess, independent of
the measured state) and ``feedback`` (the QP with x_0 = measured state). RTI = one iteration per
control step; converged = iterate until the step is below ``tol``.

Why not CasADi's hpipm plugin: its BLASFEO build costs ~0.22 ms per interior-point iteration at
N = 25, nx = 14 on this class of CPU and an IPM needs ~10 of them; the active-set Riccati needs one
to three factorisations per RTI step because the active set carries over from the previous step.
"""

from __future__ import annotations

import ctypes
import time
from importlib import resources
from pathlib import Path

import numpy as np

from .. import codegen
from ..ocp import BIG, NU, NX, MultipleShootingOCP, NMPCConfig, soft_constraint_bounds

STATUS = {0: "ok", 1: "max_iter", 2: "qp_failed", 3: "nonfinite", 4: "qp_failed"}
_DP = ctypes.POINTER(ctypes.c_double)
_IP = ctypes.POINTER(ctypes.c_int)


def _riccati_source() -> str:
    return (resources.files("energympc") / "solvers" / "riccati.c").read_text()


def solver_source(ocp: MultipleShootingOCP) -> str:
    """The complete C translation unit: generated linearisation + the Riccati QP solver."""
    lin = codegen.c_source([ocp.linearization_function()], "ems_lin")
    sizes = f"#define EMS_N {ocp.N}\n#define EMS_NX {NX}\n#define EMS_NU {NU}\n"
    return lin + "\n/* ---- energympc Riccati QP ---- */\n" + sizes + _riccati_source()


def export_c(directory: str | Path, cfg: NMPCConfig | None = None) -> list[Path]:
    """Write the embedded solver's C sources (``energympc_nmpc.c`` = linearisation + QP solver,
    self-contained, and ``ems_lin.c/.h`` alone) to ``directory`` for on-board builds."""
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

    def __init__(self, ocp: MultipleShootingOCP, flags=codegen.DEFAULT_FLAGS):
        self.ocp = ocp
        so = codegen.compile_shared(solver_source(ocp), f"ems_sqp_N{ocp.N}", flags)
        if so is None:
            raise RuntimeError("energympc: the embedded solver needs a C compiler (gcc)")
        lib = ctypes.CDLL(str(so))
        lib.ems_create.restype = ctypes.c_void_p
        lib.ems_free.argtypes = [ctypes.c_void_p]
        lib.ems_prepare.argtypes = [ctypes.c_void_p, _DP, _DP, _DP]
        lib.ems_feedback.argtypes = [ctypes.c_void_p, _DP, _DP, _DP, _DP, _DP, _IP, _DP, _DP, _DP]
        lib.ems_costates.argtypes = [ctypes.c_void_p, _DP]
        lib.ems_add_hessian.argtypes = [ctypes.c_void_p, _DP]
        self.lib = lib
        self.mem = ctypes.c_void_p(lib.ems_create())
        if not self.mem:
            raise RuntimeError("energympc: could not allocate the embedded solver memory")
        N = ocp.N
        # persistent buffers: Python writes into them, C reads/writes through fixed pointers
        self.w = np.zeros(ocp.nw)
        self.P = np.zeros(ocp.layout.size)
        self.x0 = np.zeros(NX)
        self.ulo = np.zeros(NU)
        self.uhi = np.zeros(NU)
        self.opt = np.zeros(7)
        self.act = np.zeros(N * NU, dtype=np.int32)
        self.lam = np.zeros(N + 2)
        self.dw = np.zeros(ocp.nw)
        self.info = np.zeros(6)
        self.out = np.zeros(3)
        p = {k: getattr(self, k).ctypes.data_as(_DP) for k in
             ("w", "P", "x0", "ulo", "uhi", "opt", "lam", "dw", "info", "out")}  # fmt: skip
        self._prep_args = (self.mem, p["w"], p["P"], p["out"])
        self._fb_args = (self.mem, p["w"], p["x0"], p["ulo"], p["uhi"], p["opt"],
                         self.act.ctypes.data_as(_IP), p["lam"], p["dw"], p["info"])  # fmt: skip

    def __del__(self):
        try:
            self.lib.ems_free(self.mem)
        except Exception:
            pass

    def set_options(self, cfg: NMPCConfig, max_qp_iter: int = 100, tol: float = 1e-9):
        eps, res = soft_constraint_bounds(cfg)
        self.ulo[:] = cfg.u_lower
        self.uhi[:] = cfg.u_upper
        self.opt[:] = [cfg.z_max_m, eps if eps < BIG else 1e300, res if res > -BIG else -1e300,
                       cfg.slack_penalty, max_qp_iter, tol, max(cfg.hess_reg, 1e-12)]  # fmt: skip

    def prepare(self) -> int:
        """Linearise at self.w with self.P; self.out = [J, energy used, ||defects||_1]."""
        return self.lib.ems_prepare(*self._prep_args)

    def feedback(self) -> int:
        """QP at the prepared linearisation with x_0 = self.x0; step in self.dw."""
        return self.lib.ems_feedback(*self._fb_args)

    def costates(self) -> np.ndarray:
        """Dynamics multipliers of the last QP, (14, N): column k = lambda_{k+1}."""
        out = np.zeros(NX * self.ocp.N)
        self.lib.ems_costates(self.mem, out.ctypes.data_as(_DP))
        return out.reshape(self.ocp.N, NX).T

    def add_hessian(self, H: np.ndarray) -> None:
        """Add (18, 18 N) stage-Hessian terms to the prepared linearisation."""
        buf = np.ascontiguousarray(np.asarray(H, dtype=float).T).ravel()  # blocks, col-major
        self.lib.ems_add_hessian(self.mem, buf.ctypes.data_as(_DP))


class EmbeddedSolver:
    """Gauss-Newton SQP on the compiled library: ``solve`` runs RTI (one iteration) or
    converged SQP; warm start = the primal guess, the input active set and the multipliers."""

    name = "sqp-rti/riccati-pdas"

    def __init__(self, ocp: MultipleShootingOCP):
        self.ocp = ocp
        self.lib = CompiledSQP(ocp)
        self._hdyn = None

    def penalty(self, cfg: NMPCConfig, w: np.ndarray, energy: float) -> float:
        """Exact-penalty value of the soft constraints at w (what the slacks cost in IPOPT)."""
        eps, res = soft_constraint_bounds(cfg)
        soc_n = w[self.ocp.ix(self.ocp.N)][13]
        return cfg.slack_penalty * (max(0.0, energy - eps) + max(0.0, res - soc_n))

    def _dynamics_curvature(self, P) -> np.ndarray:
        """sum_i lambda_{k+1,i} d2F_i/dz2 at the prepared point for every interval (18, 18N):
        in-memory CasADi (only the converged mode's last iterations use it)."""
        if self._hdyn is None:
            import casadi as ca

            from .. import model as M
            from ..ocp import _stage_symbols

            Ps, s, x, u, _, _, rate = _stage_symbols(self.ocp.layout)
            lam = ca.SX.sym("lam", NX)
            lam_e = ca.SX.sym("lam_e")  # multiplier of the energy epsilon-constraint
            xn = M.rk4(M.dynamics, x, u, s["p"], s["wind"], s["h"], self.ocp.substeps)
            H = ca.hessian(ca.dot(lam, xn) + lam_e * s["h"] * rate, ca.vertcat(x, u))[0]
            self._hdyn = ca.Function("ems_hdyn", [x, u, lam, lam_e, Ps], [H]).map(self.ocp.N)
        X, U = self.ocp.unpack(self.lib.w)
        lam_e = float(self.lib.lam[self.ocp.N])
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
            if flag == 2 and exact:  # exact Hessian not convex here: Gauss-Newton step
                exact = False
                L.act[:] = act_saved
                L.prepare()
                flag = L.feedback()
            fb_ms += (time.perf_counter() - t0) * 1e3
            qp_it += int(L.info[0])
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
            sigma = max(sigma, 1.5 * float(L.info[4]))
            w0, dw = L.w.copy(), L.dw.copy()
            phi0 = self._merit(cfg, w0, sigma)
            t0 = time.perf_counter()
            alpha = 1.0
            for _ in range(16):
                np.copyto(L.w, w0 + alpha * dw)
                bad = L.prepare() != 0
                # non-increase of the merit (a relative Armijo margin stalls near the optimum,
                # where the decrease per step is at the rounding level)
                if not bad and self._merit(cfg, L.w, sigma) <= phi0 + 1e-13 * abs(phi0):
                    break
                alpha *= 0.5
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
        )  # fmt: skip

    def _merit(self, cfg, w, sigma):
        L = self.lib
        return float(L.out[0] + sigma * L.out[2] + self.penalty(cfg, w, float(L.out[1])))

    def evaluate(self, P, w) -> tuple[float, float]:
        """(J without penalty, energy used) at w."""
        L = self.lib
        np.copyto(L.P, P)
        np.copyto(L.w, w)
        L.prepare()
        return float(L.out[0]), float(L.out[1])
