"""The real-time scheduling of a link process (``fly --priority``, ``sitl --priority``): a
flight computer runs its control loop at a fixed real-time priority, so that the other
processes of the host cannot preempt it mid-period. On Linux that is ``SCHED_FIFO`` at
``priority`` (1-99; it needs the privilege: root or CAP_SYS_NICE); 0 keeps the normal
scheduler. Set before the DDS participant exists, its threads inherit it.

The garbage collector's objects of the set-up (the controller, CasADi's functions) are frozen
out of the collections (:func:`gc.freeze`), so that a collection during the flight scans only
what the flight allocates.
"""

from __future__ import annotations

import gc
import os

from ..errors import InputError


def check_priority(priority) -> int:
    if isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= 99:
        raise InputError(f"--priority: expected an integer in [0, 99] (0: the normal "
                         f"scheduler), got {priority!r}")  # fmt: skip
    return priority


def set_priority(priority: int) -> str:
    """Run this process under SCHED_FIFO at ``priority`` (0: unchanged); returns what is in
    force ("SCHED_FIFO 20", "normal", or why not: the loop then runs on the normal scheduler)."""
    if check_priority(priority) == 0:
        return "normal"
    if not hasattr(os, "sched_setscheduler"):
        return "normal (no SCHED_FIFO on this system)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as e:
        return f"normal (SCHED_FIFO {priority} refused: {e.strerror})"
    return f"SCHED_FIFO {priority}"


def freeze_heap() -> None:
    """Move what exists now out of the garbage collector's generations (module docstring)."""
    gc.collect()
    gc.freeze()
