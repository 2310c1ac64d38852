"""The simulator's closed loop run in C (``closed_loop.c``): plant + embedded RTI, one call per run.

:func:`simulate_compiled` takes the arguments of :func:`energympc.simulation.simulate` and
returns the same :class:`~energympc.simulation.SimResult`, for the plain embedded RTI controller
(:func:`supports`). Python prepares what the loop needs up front (the reference over every
horizon, the wind of every plant step from the same seeded sampler) and assembles the result;
the plant steps (the CasADi-generated RK4 step of the simulator's own plant function, the exact
input delay, ground contact) and the controller run in C. Same numbers as the Python loop
calling the same C controller (tested to 1e-9; bit-identical on x86-64 here).
"""

from __future__ import annotations

import ctypes
import math

import numpy as np
import pandas as pd

from ..errors import InputError
from ..solvers.embedded import STATUS, load_library
from ..vehicle import model as M

NCOL = M.NU + 13  # EMS_CL_NCOL


class _Case(ctypes.Structure):
    _fields_ = [(n, ctypes.c_void_p) for n in ("plant_params", "x0", "u_start", "u_lo", "u_hi",
                                               "wind", "xref")] + [
        ("dt", ctypes.c_double), ("delay_s", ctypes.c_double), ("n_steps", ctypes.c_int),
        ("ratio", ctypes.c_int)]  # fmt: skip


class _Record(ctypes.Structure):
    _fields_ = [(n, ctypes.c_void_p) for n in ("x", "u", "current", "voltage", "ground",
                                               "controls", "plans")] + [
        ("energy_j", ctypes.c_double), ("loss_j", ctypes.c_double),
        ("max_impact_mps", ctypes.c_double),
        ("n_controls", ctypes.c_int)]  # fmt: skip


def supports(controller) -> bool:
    """True for the embedded RTI NMPC (its step is the C loop's) without battery limits (the
    per-step throttle bound of :mod:`energympc.control.nmpc` is computed in Python)."""
    cfg = getattr(controller, "cfg", None)
    limited = cfg is not None and (math.isfinite(cfg.v_min_cell_v) or math.isfinite(cfg.i_max_a))
    return bool(getattr(controller, "_c_rti", False)) and not limited


def simulate_compiled(controller, reference, duration_s, params=None, *, x0=None,
                      plant_params=None, plant_rate_hz=200.0, control_rate_hz=50.0,
                      delay_s=None, wind=None, seed=0, u0=None, u_bounds=None,
                      position_tolerance_m=0.05):  # fmt: skip
    """:func:`energympc.simulation.simulate` with the loop in C (no ``measure`` hook)."""
    from . import Wind, assemble_result, control_row, prepare_run

    if not supports(controller):
        raise InputError("simulate_compiled: expected the embedded RTI NMPC controller")
    cfg = prepare_run(reference, duration_s, params, x0=x0, plant_params=plant_params,
                      plant_rate_hz=plant_rate_hz, control_rate_hz=control_rate_hz,
                      delay_s=delay_s, u0=u0, u_bounds=u_bounds)  # fmt: skip
    plant_params, ratio, n_steps, dt = cfg.plant_params, cfg.ratio, cfg.n_steps, cfg.dt
    lo, hi = np.ascontiguousarray(cfg.lo), np.ascontiguousarray(cfg.hi)
    pv_plant = np.ascontiguousarray(M.param_vector(plant_params))
    x, u_start = cfg.x0.copy(), np.ascontiguousarray(cfg.u_start)
    sampler = (wind or Wind()).sampler(dt, seed)
    winds = np.ascontiguousarray([sampler() for _ in range(n_steps + 1)], float)

    ctrl, ocp = controller, controller.ocp
    ctrl.reset(x.copy(), 0.0)
    ctrl.sync_c()
    n_ctrl = (n_steps + ratio - 1) // ratio
    t_ctrl = np.arange(n_ctrl) * ratio * dt
    rt = ocp.ref_times(ctrl.cfg.h)
    xref = reference.states((t_ctrl[:, None] + rt[None, :]).ravel())
    xref = np.ascontiguousarray(xref.reshape(n_ctrl, -1))
    x = np.ascontiguousarray(x)
    rec_x = np.zeros((n_steps + 1, M.NX))
    rec_u = np.zeros((n_steps + 1, M.NU))
    rec_i, rec_v = np.zeros(n_steps + 1), np.zeros(n_steps + 1)
    rec_g = np.zeros(n_steps + 1, dtype=np.int32)
    rows_c = np.zeros((n_ctrl, NCOL))
    plans = np.zeros((n_ctrl, ocp.nw))
    case = _Case(pv_plant.ctypes.data, x.ctypes.data, u_start.ctypes.data, lo.ctypes.data,
                 hi.ctypes.data, winds.ctypes.data, xref.ctypes.data, dt, cfg.delay_s, n_steps,
                 ratio)  # fmt: skip
    ptrs = [a.ctypes.data for a in (rec_x, rec_u, rec_i, rec_v, rec_g, rows_c, plans)]
    rec = _Record(*ptrs, 0.0, 0.0, 0.0, 0)
    lib = load_library(ocp)
    rows = lib.ems_closed_loop(ctrl.solver.mem, ctypes.byref(case), ctypes.byref(rec))
    if rows < 0:
        raise InputError("simulate_compiled: the C closed loop rejected the case")
    nc = rec.n_controls
    controls, steps = [], []
    nu = M.NU
    tn = ocp.node_times(ctrl.cfg.h)
    for j in range(nc):
        r = rows_c[j]
        code, cold = int(r[nu + 1]), int(r[nu + 10])
        ok = code == 0 or (code == 1 and cold == 1)
        status = "ok" if ok else STATUS.get(code, f"status_{code}")
        controls.append(control_row(
            r[0], r[1 : 1 + nu], status=status, solve_ms=r[nu + 5], wall_ms=r[nu + 5],
            iterations=int(r[nu + 2]), cost=r[nu + 4], sanitised=bool(r[nu + 8]),
            mode=ctrl.mode, latency_s=0.0))  # fmt: skip
        info = {"status": status, "ok": ok, "solver_status": STATUS.get(code, code),
                "iterations": int(r[nu + 2]), "qp_iterations": int(r[nu + 3]), "cost": r[nu + 4],
                "solve_ms": r[nu + 5], "prep_ms": r[nu + 6], "feedback_ms": r[nu + 7],
                "cold_start": bool(cold), "mode": ctrl.mode, "ocp_nx": ocp.nx,
                "solver": ctrl.solver_name}  # fmt: skip
        if ok:
            X, U = ocp.unpack(plans[j])
            info.update(predicted_x=ctrl.pad_plan_states(X), predicted_u=U, predicted_t=r[0] + tn,
                        plan_cost_terms=(float(r[nu + 11]), float(r[nu + 12])))  # fmt: skip
        steps.append(info)
    return assemble_result(rec_x[:rows], rec_u[:rows], rec_i[:rows], rec_v[:rows],
                           winds[:rows], rec_g[:rows].astype(bool), dt, reference,
                           pd.DataFrame(controls), steps, plant_params, rec.energy_j,
                           position_tolerance_m, rec.max_impact_mps, rec.loss_j)  # fmt: skip
