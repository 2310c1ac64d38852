"""The supervised controller's period in C99 (issue 20, Build 1): the kernels of
:mod:`.kernels` as C, the ``ems_controller`` entry point and its ctypes binding.

- The kernels: CasADi's generated C of :func:`.kernels.pre_function` and
  :func:`.kernels.post_function` for the sizes a supervisor is built for (the ring of recent
  commands, the delay prediction's sub-steps a piece, the plan's RC states and nodes), one file
  each (``ems_kernel_pre.c``, ``ems_kernel_post.c``: the source
  :class:`energympc.solvers.fastcall.FastFunction` compiles, so the same code), sizes and
  prototypes in ``energympc_kernels_dims.h`` (:func:`kernel_files`).
- ``ems_controller.c`` (API in ``energympc_controller.h``): one call a control period, composed
  of the NMPC (rti.c), the parts of :mod:`energympc.solvers` (supervisor_c, shaping_c, pid_c,
  delay_c, battery_c) and the kernels, as :class:`.supervisor.Supervisor` composes them.

:func:`build_library` links one shared library from translation units that are each part's
own (the NMPC's amalgamation with the solver library's flags, each supervisor part with the
parts' flags, each kernel with FastFunction's: every part computes what it computes alone,
bit for bit); ``energympc export-c`` writes the same files (:func:`project_files`).
"""

from __future__ import annotations

import ctypes
from dataclasses import fields
from functools import lru_cache
from pathlib import Path

from ..control.pid import PIDGains
from ..solvers import battery_c, delay_c, pid_c, shaping_c, supervisor_c
from ..solvers import library as _library
from ..solvers.fastcall import FLAGS as KERNEL_FLAGS
from ..vehicle import model as M
from .kernels_c import kernel_files

GAINS = tuple(f.name for f in fields(PIDGains))


def _controller_headers(ocp, kernels: dict[str, str]) -> dict[str, str]:
    """The headers ``ems_controller.c`` includes (name -> text)."""
    nmpc = _library.project_files(ocp)
    heads = {"energympc_dims.h": nmpc["energympc_dims.h"],
             "energympc_nmpc.h": nmpc["energympc_nmpc.h"]}  # fmt: skip
    for files in (supervisor_c.project_files(), shaping_c.project_files(),
                  pid_c.project_files(GAINS), delay_c.project_files(),
                  battery_c.project_files()):  # fmt: skip
        heads.update({k: v for k, v in files.items() if k.endswith(".h")})
    heads["energympc_kernels_dims.h"] = kernels["energympc_kernels_dims.h"]
    heads["energympc_controller.h"] = _library._static("energympc_controller.h")
    return heads


def project_files(ocp, pieces: int) -> dict[str, str]:
    """The controller's own files (name -> text): the kernels, ``energympc_controller.h`` and
    ``ems_controller.c`` (the parts' and the NMPC's are theirs)."""
    files = kernel_files(pieces, ocp.N + 1)
    files["energympc_controller.h"] = _library._static("energympc_controller.h")
    files["ems_controller.c"] = _library._static("ems_controller.c")
    return files


_BINDING_C = """
#include <stddef.h>
size_t ems_controller_binding_config_size(void) { return sizeof(ems_controller_config); }
size_t ems_controller_binding_info_size(void) { return sizeof(ems_controller_info); }
"""


def _groups(ocp, pieces: int) -> list[tuple[dict[str, str], tuple[str, ...]]]:
    own = project_files(ocp, pieces)
    groups = [(_library.project_files(ocp), _library.LIBRARY_FLAGS)]
    for files in (supervisor_c.project_files(), shaping_c.project_files(),
                  pid_c.project_files(GAINS), delay_c.project_files(),
                  battery_c.project_files()):  # fmt: skip
        groups.append((files, _library.PART_FLAGS))
    for key in ("pre", "post"):
        groups.append(({f"ems_kernel_{key}.c": own[f"ems_kernel_{key}.c"]}, KERNEL_FLAGS))
    ctrl = _controller_headers(ocp, own)
    ctrl["ems_controller.c"] = own["ems_controller.c"]
    ctrl["ems_controller_binding.c"] = _BINDING_C
    groups.append((ctrl, _library.PART_FLAGS))
    return groups


_BUILT: dict[tuple, Path] = {}


def build_library(ocp, pieces: int) -> Path:
    """Path of the cached shared library of the controller for ``ocp`` (built on first use)."""
    key = (ocp.structure, ocp.nx, pieces)
    so = _BUILT.get(key)
    if so is None or not so.exists():
        so = _BUILT[key] = _library.build_linked(_groups(ocp, pieces), f"ems_controller_N{ocp.N}",
                                                 "the C supervised controller")  # fmt: skip
    return so


_D, _I = ctypes.c_double, ctypes.c_int
_REF_FN = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(_D),
                           ctypes.POINTER(_D))  # fmt: skip


def _d(*names):
    return [(n, _D) for n in names]


def _i(*names):
    return [(n, _I) for n in names]


@lru_cache(maxsize=8)
def config_type(n_p: int, n_ref: int, nodes: int) -> type:
    """``ems_controller_config`` (energympc_controller.h), field for field, for EMS_NP = n_p
    runtime parameters, n_ref reference rows and plans of ``nodes`` nodes."""
    nu, a = M.NU, lambda n, k: (n, _D * k)
    return type("ControllerConfigC", (ctypes.Structure,), {"_fields_": [
        *_d("period_s", "deadline_ms", "compute_base_ms", "compute_per_sqp_iteration_ms",
            "compute_per_qp_iteration_ms", "compute_supervisor_ms", "compute_fallback_ms"),
        *_i("rearm_after"), *_d("blend_s"), *_i("delay_compensation", "preflight_init"),
        *_d("delay_s", "delay_max_step_s", "jump_position_m", "jump_velocity_mps",
            "jump_attitude_deg", "plan_consistency_m", "plan_max_tilt_deg", "bound_tol",
            "integral_gain_per_s", "integral_zone_m", "integral_max_m", "min_altitude_m",
            "land_hold_s", "land_descent_mps", "flare_m", "touchdown_m"),
        *_i("cells"), *_d("capacity_ah", "i_hover_a", "v_cutoff_cell_v", "v_margin_cell_v"),
        *_i("has_v_min", "has_reserve"), *_d("v_min_cell_v", "reserve_pct", "d_eff_hover"),
        a("p", M.NP), a("lo", nu), a("hi", nu), a("u_trim", nu), *_d("z_max_m"),
        a("nmpc_params", n_p), a("nmpc_lo", nu), a("nmpc_hi", nu), a("nmpc_u_init", nu),
        *_d("nmpc_z_max_m", "nmpc_energy_eps", "nmpc_soc_reserve_pct"),
        *_i("cold_iterations", "qp_max_iter", "realtime_cold"),
        *_d("sqp_tol", "qp_tol", "qp_reg", "cold_settle_m", "max_plan_age_s",
            "nmpc_v_min_cell_v", "nmpc_i_max_a", "battery_l1", "battery_l2"),
        a("ref_times_s", n_ref), a("node_times_s", nodes), a("pid_gains", len(GAINS)),
        *_d("pid_delay_s", "pid_period_s", "pid_max_step_s"), *_i("pid_predict_delay"),
        ("reference", _REF_FN), ("user", ctypes.c_void_p),
    ]})  # fmt: skip


class NmpcInfoC(ctypes.Structure):
    """``ems_info`` of energympc_nmpc.h."""

    _fields_ = [*_i("status", "qp_status", "cold_start", "iterations", "qp_iterations",
                    "plan_valid", "fly", "qp_dual_iterations", "factorizations"),
                *_d("prep_ms", "feedback_ms", "cost", "energy", "step", "t_plan", "plan_age_s",
                    "slack_v", "slack_i", "slack_e", "slack_r", "v_cell_plan")]  # fmt: skip


class InfoC(ctypes.Structure):
    """``ems_controller_info``."""

    _fields_ = [*_i("mode", "n_entered"), ("entered", _I * 2),
                *_i("estimate_faults", "primary_ran", "primary_faults", "nmpc_status"),
                ("nmpc", NmpcInfoC), *_d("t_hat"), *_i("plan"),
                *_d("nmpc_ms", "injected_ms", "step_ms", "latency_s"),
                *_i("deadline_miss", "fallback_ran", "pid_saturated"),
                *_d("pid_thrust_n", "pid_tilt_cmd_deg"), *_i("held_last_command", "landing_limit"),
                *_d("soc_predicted_pct", "v_cell_predicted_v"),
                *_i("clamp_note", "injected_failure"),
                *_d("z_ref_m"), ("offset_m", _D * 3)]  # fmt: skip


_LIBS: dict[str, ctypes.CDLL] = {}


def functions(ocp, pieces: int) -> ctypes.CDLL:
    """The controller's library with the argument and result types of its entry points
    (loaded once per process and path)."""
    so = str(build_library(ocp, pieces))
    lib = _LIBS.get(so)
    if lib is not None:
        return lib
    lib = _LIBS[so] = ctypes.CDLL(so)
    vp, d, i, sz = ctypes.c_void_p, ctypes.c_double, ctypes.c_int, ctypes.c_size_t
    sig = {
        "ems_controller_workspace_size": ([], sz),
        "ems_controller_init": ([vp, sz, vp], vp),
        "ems_controller_reset": ([vp, d, vp], None),
        "ems_controller_step": ([vp, d, vp, vp, vp], i),
        "ems_controller_inject_latency": ([vp, d], None),
        "ems_controller_set_v_min_cell_v": ([vp, d], None),
        "ems_controller_inject_failure": ([vp], None),
        "ems_controller_nmpc": ([vp], vp),
        "ems_controller_deadline_misses": ([vp], i),
        "ems_plan": ([vp], vp),
        "ems_set_clock": ([vp, vp], None),
        "ems_controller_binding_config_size": ([], sz),
        "ems_controller_binding_info_size": ([], sz),
    }
    for name, (args, res) in sig.items():
        getattr(lib, name).argtypes = args
        getattr(lib, name).restype = res
    return lib


REFERENCE_FN = _REF_FN
