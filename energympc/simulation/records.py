"""What a closed-loop run records: one row per plant step (:class:`PlantRecord`), one per
control step (:func:`control_row`), and the unexpected exceptions the controller caught
(:class:`ExceptionLog`). The compiled closed loop (:mod:`energympc.simulation.compiled`) fills
the same rows from C.
"""

from __future__ import annotations

import numpy as np

from ..vehicle.model import INPUT_NAMES, NU, NX


def control_row(t_s, u_cmd, *, status, solve_ms, wall_ms, iterations, cost, sanitised, mode,
                latency_s) -> dict:  # fmt: skip
    """One row of :attr:`SimResult.controls`: time [s], the command sent (``cmd_<input>``),
    the controller's ``status``, solve and wall time [ms], ``iterations``, ``cost``, whether the
    command was ``sanitised``, the ``mode`` and the release latency [s]."""
    return {
        "t_s": t_s,
        **{f"cmd_{n}": v for n, v in zip(INPUT_NAMES, u_cmd, strict=True)},
        "status": status,
        "solve_ms": solve_ms,
        "wall_ms": wall_ms,
        "iterations": iterations,
        "cost": cost,
        "sanitised": sanitised,
        "mode": mode,
        "latency_s": latency_s,
    }


class ExceptionLog:
    """Unexpected exceptions a controller caught and reported (``info["traceback"]``), one
    entry per distinct traceback: first time ``t_s`` [s], ``status``, ``count``, ``traceback``.

    Example::

        log = ExceptionLog()
        log.add(0.02, {"status": "fallback", "traceback": "Traceback ..."})
        log.entries()   # [{"t_s": 0.02, "status": "fallback", "count": 1, "traceback": ...}]
    """

    def __init__(self):
        self._by_traceback: dict = {}

    def add(self, t_s: float, info: dict) -> None:
        """Count ``info``'s traceback, if it has one."""
        if not info.get("traceback"):
            return
        tb = str(info["traceback"])
        rec = self._by_traceback.setdefault(
            tb, {"t_s": t_s, "status": str(info["status"]), "count": 0, "traceback": tb}
        )
        rec["count"] += 1

    def entries(self) -> list[dict]:
        """The entries in the order their tracebacks first appeared."""
        return list(self._by_traceback.values())


class PlantRecord:
    """Preallocated rows for ``n_steps + 1`` plant instants: state ``x``, applied input ``u``,
    current ``i`` [A], voltage ``v`` [V], wind ``w`` [m/s], ``ground`` contact flag.

    Example::

        rec = PlantRecord(1000)
        rec.put(0, x, u, wind, current_a, voltage_v)
        rec.truncate(1)   # keep row 0 only (a diverged run stops early)
    """

    def __init__(self, n_steps: int):
        n = n_steps + 1
        self.x = np.empty((n, NX))
        self.u = np.empty((n, NU))
        self.i = np.empty(n)
        self.v = np.empty(n)
        self.w = np.empty((n, 3))
        self.ground = np.zeros(n, bool)

    def put(self, k: int, x, u, w, current_a: float, voltage_v: float, ground: bool = False):
        """Row ``k``."""
        self.x[k], self.u[k], self.w[k] = x, u, w
        self.i[k], self.v[k] = current_a, voltage_v
        self.ground[k] = ground

    def truncate(self, n_rows: int) -> None:
        """Keep the first ``n_rows`` rows."""
        for name in ("x", "u", "i", "v", "w", "ground"):
            setattr(self, name, getattr(self, name)[:n_rows])
