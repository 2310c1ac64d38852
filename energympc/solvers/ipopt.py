"""Reference solver: IPOPT through CasADi's nlpsol (the report's "MOMI" path), for either
transcription. Cold start = the fixed initial guess each call; warm start = the shifted previous
primal solution (handled by the controller)."""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ..ocp import NMPCConfig


class IpoptSolver:
    name = "ipopt"

    def __init__(self, ocp, *, tol: float = 1e-8, max_iter: int = 200, linear_solver="mumps"):
        self.ocp = ocp
        W, P, J, g = ocp.nlp()
        opts = {
            "expand": True,
            "print_time": False,
            "error_on_fail": False,
            "ipopt": {"print_level": 0, "sb": "yes", "tol": tol, "max_iter": max_iter,
                      "linear_solver": linear_solver},
        }  # fmt: skip
        self.nlp = ca.nlpsol("ems_ipopt", "ipopt", {"x": W, "p": P, "f": J, "g": g}, opts)

    def solve(self, x0, P, cfg: NMPCConfig, w_guess) -> dict:
        """Solve from ``w_guess`` (nw, or nw + 2 with the slacks). Returns dict(w (nw), status,
        ok, iterations, solve_ms, cost)."""
        lbw, ubw = self.ocp.variable_bounds(cfg, x0, slacks=True)
        lbg, ubg = self.ocp.constraint_bounds(cfg)
        nw = self.ocp.nw
        guess = np.zeros(nw + 2)
        guess[: min(nw + 2, len(w_guess))] = np.asarray(w_guess)[: nw + 2]
        guess[:nw] = np.clip(guess[:nw], lbw[:nw], ubw[:nw])
        t0 = time.perf_counter()
        sol = self.nlp(x0=guess, p=P, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
        ms = (time.perf_counter() - t0) * 1e3
        st = self.nlp.stats()
        w = np.array(sol["x"]).ravel()
        ok = bool(st.get("success")) and np.all(np.isfinite(w))
        status = "ok" if ok else str(st.get("return_status", "failed")).lower()
        return dict(w=w, status=status, ok=ok, iterations=int(st.get("iter_count", -1)),
                    solve_ms=ms, cost=float(sol["f"]))  # fmt: skip
