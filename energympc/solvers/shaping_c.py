"""The supervisor's reference shaping in C99 (issue 20, Build 1) and its ctypes binding.

``ems_shaping.c`` (API in ``energympc_shaping.h``) holds the below-ground clamp, the reference
shift, the hold-and-land decision with its phases, knots and reference (PCHIP), the touchdown
test and the offset-free integrator that :class:`energympc.supervisor.shaping.ReferenceShaper`
(and its ``Clamped``, ``Shifted``, ``Landing``) run; ``energympc export-c`` writes the same
files into the C project (:func:`project_files`). Built with the solver library's flags
without SLP vectorisation (:data:`energympc.solvers.library.PART_FLAGS`), cached by a hash of
its source.

Per-call cost: a ctypes call on a preallocated structure, the arguments converted by the
function's ``argtypes`` (no numpy on the way).
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from pathlib import Path

from . import library as _library

NREF = 13  # EMS_SHAPE_NREF
NKNOT = 4  # EMS_LAND_NKNOT
#: ems_shaper_safe's bits EMS_SHAPE_LANDING and EMS_SHAPE_NOTE (EMS_SHAPE_CLAMPED = 2 is the
#: clamp state, which Clamped applies to every row itself)
LANDING, NOTE = 1, 4


def project_files() -> dict[str, str]:
    """The shaping's C files (name -> text), in build order."""
    return {"energympc_shaping.h": _library._static("energympc_shaping.h"),
            "ems_pymath.h": _library._static("ems_pymath.h"),
            "ems_shaping.c": _library._static("ems_shaping.c")}  # fmt: skip


@lru_cache(maxsize=1)
def build_library() -> Path:
    """Path of the cached shared library of the C reference shaping."""
    return _library.build_part(project_files(), "ems_shaping",
                               "the supervisor's C reference shaping")  # fmt: skip


class ShaperC(ctypes.Structure):
    """``ems_shaper`` (energympc_shaping.h), field for field."""

    _fields_ = [
        ("z_limit_m", ctypes.c_double),
        ("land_hold_s", ctypes.c_double),
        ("land_descent_mps", ctypes.c_double),
        ("flare_m", ctypes.c_double),
        ("touchdown_m", ctypes.c_double),
        ("integral_gain_per_s", ctypes.c_double),
        ("integral_max_m", ctypes.c_double),
        ("integral_zone_m", ctypes.c_double),
        ("period_s", ctypes.c_double),
        ("landing", ctypes.c_int),
        ("landing_end_s", ctypes.c_double),
        ("clamped", ctypes.c_int),
        ("offset_m", ctypes.c_double * 3),
        ("land_t_s", ctypes.c_double * NKNOT),
        ("land_p_m", ctypes.c_double * (3 * NKNOT)),
        ("land_yaw_rad", ctypes.c_double),
    ]


@lru_cache(maxsize=1)
def functions() -> ctypes.CDLL:
    """The library with the argument and result types of its entry points set."""
    lib = ctypes.CDLL(str(build_library()))
    vp, i, d = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    sig = {
        "ems_shaper_reset": ([vp], None),
        "ems_shaper_safe": ([vp, d], i),
        "ems_shape_clamp": ([d, vp, i], None),
        "ems_shape_shift": ([vp, vp, i], None),
        "ems_landing_phases": ([vp, d, vp], None),
        "ems_landing_time_s": ([vp, vp], d),
        "ems_shaper_start_landing": ([vp, d, vp], None),
        "ems_landing_states": ([vp, vp, i, vp], None),
        "ems_shaper_touched_down": ([vp, d, vp], i),
        "ems_shaper_integrating": ([vp], i),
        "ems_shaper_integrate": ([vp, vp, vp, i], i),
    }
    for name, (args, res) in sig.items():
        getattr(lib, name).argtypes = args
        getattr(lib, name).restype = res
    return lib
