"""The supervisor's decision logic in C99 (issue 20, Build 1) and its ctypes binding.

``ems_supervisor.c`` (API in ``energympc_supervisor.h``) holds the mode state machine that
:class:`energympc.supervisor.modes.ModeMachine` runs and the checks of the primary's step and
of successive plans (:class:`energympc.supervisor.checks.PrimaryCheck`, ``PlanCheck``);
``energympc export-c`` writes the same files into the C project (:func:`project_files`). The
library is built on demand with the solver library's flags (no FMA contraction: the numbers
are those of the documented order, bit for bit;
:data:`energympc.solvers.library.PART_FLAGS`), cached by a hash of its
source (:func:`energympc.solvers.codegen.compile_shared`).

Per-call cost: a ctypes call on preallocated buffers, the arguments converted by the function's
``argtypes`` (no numpy on the way).
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from pathlib import Path

from . import library as _library

#: the EMS_MODE_* codes of energympc_supervisor.h, in order
MODES = ("nmpc", "fallback", "landed")
NU = 4  # EMS_SUP_NU


def project_files() -> dict[str, str]:
    """The supervisor's C files (name -> text), in build order."""
    return {"energympc_supervisor.h": _library._static("energympc_supervisor.h"),
            "ems_supervisor.c": _library._static("ems_supervisor.c")}  # fmt: skip


@lru_cache(maxsize=1)
def build_library() -> Path:
    """Path of the cached shared library of the C supervisor logic."""
    return _library.build_part(project_files(), "ems_supervisor", "the supervisor's C logic")


class ModesC(ctypes.Structure):
    """``ems_modes`` (energympc_supervisor.h), field for field."""

    _fields_ = [
        ("rearm_after", ctypes.c_int),
        ("blend_s", ctypes.c_double),
        ("period_s", ctypes.c_double),
        ("bumpless_fallback", ctypes.c_int),
        ("mode", ctypes.c_int),
        ("healthy", ctypes.c_int),
        ("t_switch", ctypes.c_double),
        ("blending", ctypes.c_int),
        ("u_switch", ctypes.c_double * NU),
    ]


class PrimaryCheckC(ctypes.Structure):
    """``ems_primary_check``."""

    _fields_ = [
        ("deadline_ms", ctypes.c_double),
        ("lo_tol", ctypes.c_double * NU),
        ("hi_tol", ctypes.c_double * NU),
        ("z_max_m", ctypes.c_double),
        ("plan_max_tilt_deg", ctypes.c_double),
    ]


#: the EMS_FAULT_* bits of ems_check_primary, in order, with the supervisor's fault names
#: (the solver's carries the step's status: "solver:<status>")
FAULTS = ((1, "deadline_miss"), (2, "solver"), (4, "nonfinite_command"),
          (8, "bound_violation"), (16, "nonfinite_plan"), (32, "plan_out_of_envelope"))  # fmt: skip


def fault_names(bits: int, status: str) -> list[str]:
    """The supervisor's names of the EMS_FAULT_* ``bits`` (the solver's with the step's
    ``status``), in :data:`FAULTS` order."""
    return [f"solver:{status}" if name == "solver" else name for bit, name in FAULTS if bits & bit]


#: EMS_PLAN_*: no plan, a non-finite one, a finite one without nodes, a finite one
PLAN_NONE, PLAN_NONFINITE, PLAN_EMPTY, PLAN_FINITE = range(4)


@lru_cache(maxsize=1)
def functions() -> ctypes.CDLL:
    """The library with the argument and result types of its entry points set."""
    lib = ctypes.CDLL(str(build_library()))
    vp, i, d = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    lib.ems_modes_init.argtypes = [vp, i, d, d, i]
    lib.ems_modes_init.restype = None
    lib.ems_modes_reset.argtypes = [vp]
    lib.ems_modes_reset.restype = None
    lib.ems_modes_wants_plan.argtypes = [vp, i]
    lib.ems_modes_wants_plan.restype = i
    lib.ems_modes_update.argtypes = [vp, d, i, i, i, vp, vp]
    lib.ems_modes_update.restype = i
    lib.ems_modes_blend.argtypes = [vp, d, vp, vp]
    lib.ems_modes_blend.restype = i
    lib.ems_check_primary.argtypes = [vp, d, i, vp, i, d, d]
    lib.ems_check_primary.restype = i
    lib.ems_plan_consistent.argtypes = [vp, vp, i, vp, vp, i, d]
    lib.ems_plan_consistent.restype = i
    return lib
