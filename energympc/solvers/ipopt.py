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
        """Solve from ``w_guess`` (nw, or IPOPT's full vector). Returns dict(w (IPOPT's full
        vector; the first nw entries are the OCP's w), status, ok, iterations, solve_ms,
        cost)."""
        lbw, ubw = self.ocp.variable_bounds(cfg, x0, slacks=True)
        lbg, ubg = self.ocp.constraint_bounds(cfg)
        nw = self.ocp.nw
        guess = np.zeros(len(lbw))
        w_guess = np.asarray(w_guess, dtype=float)
        guess[: min(len(lbw), len(w_guess))] = w_guess[: len(lbw)]
        guess[:nw] = np.clip(guess[:nw], lbw[:nw], ubw[:nw])
        if len(w_guess) < len(lbw):  # fill the lifted substep states from the nodes
            lifted = self.ocp.lifted_guess(guess[:nw])
            guess[nw + 2 : nw + 2 + lifted.size] = lifted
        t0 = time.perf_counter()
        sol = self.nlp(x0=guess, p=P, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
        ms = (time.perf_counter() - t0) * 1e3
        st = self.nlp.stats()
        w = np.array(sol["x"]).ravel()
        ok = bool(st.get("success")) and np.all(np.isfinite(w))
        # IPOPT relaxes bounds by ~1e-8, so the slacks can come out slightly negative and earn
        # a (tiny) negative penalty: report the cost with the penalty of the true slacks
        rho = float(P[self.ocp.layout.slices["rho"]][0])
        s = w[nw : nw + 2]
        cost = float(sol["f"]) - rho * float(np.sum(s)) + rho * float(np.sum(np.maximum(s, 0)))
        status = "ok" if ok else str(st.get("return_status", "failed")).lower()
        return dict(w=w, status=status, ok=ok, iterations=int(st.get("iter_count", -1)),
                    solve_ms=ms, cost=cost)  # fmt: skip
