"""The supervisor's mode state machine (report 5.2: when the MPC is deactivated, for how long,
and how it is reactivated).

::

    nmpc --(any fault this period)--> fallback --(rearm_after healthy, consistent
     ^                                   |        shadow solves in a row)--> nmpc
     +-----------------------------------+
    nmpc | fallback --(landing ran to its end, on the ground)--> landed   (final)

A fault in fallback restarts the re-arm count (hysteresis: one good solve does not re-arm).
Every switch closes the open event and opens one for the new mode (except ``nmpc``); the command
is blended from the last one sent over ``blend_s``, unless the fallback takes over bumplessly by
itself (a PID with ``handover``). The machine holds no controller: its inputs are the period's
faults, whether the shadow plan is consistent, and whether the vehicle touched down.

The transitions, the re-arm count and the blend are ``ems_supervisor.c``
(:mod:`energympc.solvers.supervisor_c`), the code the exported C project flies; this class
keeps the record of the mode periods (:class:`.config.Event`, with the faults' names).
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable

import numpy as np

from ..solvers import supervisor_c
from .config import FALLBACK, LANDED, NMPC, Event, SupervisorConfig

_MODES = supervisor_c.MODES
assert _MODES == (NMPC, FALLBACK, LANDED)


class ModeMachine:
    """Mode (``nmpc``, ``fallback``, ``landed``), re-arm count, blend and mode events.

    Example::

        m = ModeMachine(SupervisorConfig(rearm_after=3))
        m.update(0.0, ["deadline_miss"], lambda: True, False, u_last)   # -> ["fallback"]
        m.mode, m.events[0].reason                                      # fallback, deadline_miss
    """

    def __init__(self, cfg: SupervisorConfig, bumpless_fallback: bool = False):
        self.cfg = cfg
        # the fallback initialises itself from the last command (no blend needed into it)
        self.bumpless_fallback = bumpless_fallback
        self._lib = lib = supervisor_c.functions()
        self._m = supervisor_c.ModesC()
        self._mp = ctypes.addressof(self._m)
        # the call's buffers: u_last / u in, the blend out, the modes entered
        self._u_in = np.zeros(supervisor_c.NU)
        self._u_out = np.zeros(supervisor_c.NU)
        self._entered = (ctypes.c_int * 2)()
        self._ptrs = (self._u_in.ctypes.data, self._u_out.ctypes.data,
                      ctypes.addressof(self._entered))  # fmt: skip
        self._update, self._blend = lib.ems_modes_update, lib.ems_modes_blend
        self.reset()

    def reset(self) -> None:
        cfg = self.cfg
        # healthy >= rearm_after on whole counts: the same as against ceil(rearm_after)
        self._lib.ems_modes_init(self._mp, math.ceil(cfg.rearm_after), cfg.blend_s,
                                 cfg.control_period_s, self.bumpless_fallback)  # fmt: skip
        self.events: list[Event] = []

    @property
    def mode(self) -> str:
        return _MODES[self._m.mode]

    @property
    def healthy(self) -> int:
        """Consecutive healthy, consistent shadow solves in fallback."""
        return self._m.healthy

    @property
    def t_switch(self) -> float:
        return self._m.t_switch

    @property
    def u_switch(self) -> np.ndarray | None:
        """The command blended from after a switch (None: no blend under way)."""
        return np.array(self._m.u_switch[:]) if self._m.blending else None

    def update(
        self,
        t: float,
        faults: list[str],
        plan_consistent: Callable[[], bool],
        touched_down: bool,
        u_last: np.ndarray,
    ) -> list[str]:
        """One period's transitions from this period's ``faults``; ``plan_consistent()`` (asked
        only in fallback without faults) says the shadow plan agrees with the previous one;
        ``u_last`` is the last command sent. Returns the modes entered, in order."""
        n_faults, down = len(faults), bool(touched_down)
        self._u_in[:] = u_last
        u_p, _, e_p = self._ptrs
        n = self._update(self._mp, t, n_faults, -1, down, u_p, e_p)
        if n < 0:  # in fallback without faults: the shadow plan's consistency decides
            n = self._update(self._mp, t, n_faults, bool(plan_consistent()), down, u_p, e_p)
        entered = [_MODES[self._entered[k]] for k in range(n)]
        for mode in entered:  # the record: close the open period, open one for the new mode
            if self.events and self.events[-1].end_s is None:
                self.events[-1].end_s = t
            if mode != NMPC:
                self.events.append(Event(t, ",".join(faults) if mode == FALLBACK else
                                         "touchdown", mode))  # fmt: skip
        return entered

    def blend(self, t: float, u: np.ndarray) -> np.ndarray:
        """``a u_switch + (1 - a) u``, ``a`` falling linearly from 1 at the switch to 0 after
        ``blend_s`` (one period of it already elapsed at the switch); ``u`` itself when no blend
        is under way (or ``u`` is not one command)."""
        if not self._m.blending or np.shape(u) != (supervisor_c.NU,):
            return u
        u_p, o_p, _ = self._ptrs
        self._u_in[:] = u
        if self._blend(self._mp, t, u_p, o_p):
            return self._u_out.copy()
        return u
