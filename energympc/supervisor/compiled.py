"""The supervised controller flown by its C entry point (issue 20): :class:`CompiledSupervisor`
makes one ``ems_controller`` (:mod:`.controller_c`) from the same parameters, constraints and
:class:`.config.SupervisorConfig` as :class:`.supervisor.Supervisor`, and calls it once a
control period; the step's protocol, info keys, events and notes are the Supervisor's, so that
the simulator, the studies and the reports read it as they read the Python composition.

What it flies: the embedded RTI NMPC (``NMPCController(solver="embedded", mode="rti")``, its
tuning read when the controller is made; latency spikes around it,
:class:`energympc.simulation.faults.LatencySpikes`, are the C's latency injection) with the
cascaded PID as fallback, on the "model" deadline clock. The reference is the caller's,
sampled by the C through a callback at the times it needs (now, the NMPC's horizon from
t + d, the PID's t + d +- 20 ms).

Example::

    sup = build_compiled(params, constraints, build_nmpc(params, constraints))
    res = simulate(sup, man.reference(), man.duration_s, params, x0=man.x0(params))
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from ..control.pid import CascadedPID, PIDGains
from ..control.reference import Reference
from ..solvers import battery_c, supervisor_c
from ..solvers.library import STATUS
from ..vehicle.model import IDF, NU, NX, hover_trim, param_vector
from ..vehicle.parameters import Constraints, Params, load_constraints
from . import controller_c, kernels_c
from .checks import BatteryCheck, hover_draw, landing_note
from .config import (
    FALLBACK,
    LANDED,
    NMPC,
    V_MARGIN_CELL_V,
    Event,
    SupervisorConfig,
    fault_scheduled,
    spike_due,
)
from .shaping import landing_time_s

_MODES = supervisor_c.MODES


# the fault and margin wrappers the C flies, by the attributes they hold (the simulation layer,
# energympc.simulation.faults and .battery_estimate, is above this one)
_WRAPPERS = {"spikes": {"inner", "extra_ms", "every", "offset"},
             "failing": {"inner", "every", "t_start_s", "t_end_s"},
             "margin": {"inner", "observer", "v_min_base"}}  # fmt: skip


def unwrap(primary) -> tuple:
    """(the NMPC, the latency spikes around it (LatencySpikes: (extra_ms, every, offset)), the
    failing solver (FailingSolver: (every, t_start_s, t_end_s)), the voltage margin
    (VoltageMargin)), each None when absent: the wrappers the C flies, each at most once in any
    order (``energympc run``: failures outside spikes outside the margin). ValueError for
    anything else (another wrapper, a solver or step replaced on the instance, scales still to
    be taken)."""
    found = dict.fromkeys(_WRAPPERS)
    for _ in range(len(_WRAPPERS)):
        own = vars(primary)
        kind = next((k for k, keys in _WRAPPERS.items() if keys <= own.keys()), None)
        if kind is None or found[kind] is not None:
            break
        if kind == "spikes":
            found[kind] = (own["extra_ms"], own["every"], own["offset"])
        elif kind == "failing":
            found[kind] = (own["every"], own["t_start_s"], own["t_end_s"])
        else:
            found[kind] = primary
        primary = own["inner"]
    own = vars(primary)
    solver = own.get("solver")
    if not own.get("_c_rti", False) or "step" in own or "step" in vars(solver):
        raise ValueError("CompiledSupervisor: expected the embedded RTI NMPC as primary "
                         "(NMPCController(solver='embedded', mode='rti'))")  # fmt: skip
    if primary.cfg.scales_pending:
        raise ValueError("CompiledSupervisor: expected the NMPC's scales set (its tuning)")
    return primary, found["spikes"], found["failing"], found["margin"]


def _set(c, values: dict) -> None:
    """``values`` into the C config ``c`` (by field name: arrays entry by entry)."""
    for k, v in values.items():
        if isinstance(v, list | tuple | np.ndarray):
            getattr(c, k)[:] = [float(e) for e in v]
        else:
            setattr(c, k, v)


def _supervisor_values(cfg: SupervisorConfig, delay_s: float) -> dict:
    """The SupervisorConfig's numbers, by C config field."""
    out = {k: float(getattr(cfg, k)) for k in (
        "compute_base_ms", "compute_per_sqp_iteration_ms", "compute_per_qp_iteration_ms",
        "compute_supervisor_ms", "compute_fallback_ms", "blend_s", "delay_max_step_s",
        "jump_position_m", "jump_velocity_mps", "jump_attitude_deg", "plan_consistency_m",
        "plan_max_tilt_deg", "bound_tol", "integral_gain_per_s", "integral_zone_m",
        "integral_max_m", "min_altitude_m", "land_hold_s", "land_descent_mps", "flare_m",
        "touchdown_m")}  # fmt: skip
    out.update(period_s=cfg.control_period_s, deadline_ms=cfg.deadline_ms, delay_s=delay_s,
               rearm_after=math.ceil(cfg.rearm_after),  # whole counts (ModeMachine)
               delay_compensation=bool(cfg.delay_compensation),
               preflight_init=bool(cfg.preflight_init))  # fmt: skip
    return out


def _battery_values(params: Params, cfg: SupervisorConfig, u_trim: np.ndarray,
                   pv: np.ndarray) -> dict:  # fmt: skip
    """The battery check's numbers (BatteryCheck's ems_battery_init arguments)."""
    v_min, reserve = cfg.v_min_cell_v, cfg.battery_reserve_pct
    i_hover_a, d_eff_hover = hover_draw(params, u_trim, pv)
    return dict(
        cells=int(params.battery["cells"]),
        capacity_ah=float(params.battery["capacity_ah"]),
        i_hover_a=i_hover_a,
        v_cutoff_cell_v=float(params.battery["v_min_cell_v"]),
        v_margin_cell_v=V_MARGIN_CELL_V,
        has_v_min=v_min is not None,
        has_reserve=reserve is not None,
        v_min_cell_v=float(v_min or 0.0),
        reserve_pct=float(reserve or 0.0),
        d_eff_hover=float(d_eff_hover),
    )


def _nmpc_values(ncfg, ocp, pv: np.ndarray, cold_iterations: int, tol: float) -> dict:
    """The NMPC's settings (``RTISolver.configure``'s, in its order) and its time grids;
    ``cold_iterations``, ``tol``: its cold-start SQP's (NMPCController's rti_init_iterations,
    tol)."""
    L = ocp.layout
    return dict(
        nmpc_params=L.pack(ncfg, pv, np.zeros((L.n_ref, 13)), ncfg.h),
        nmpc_lo=ncfg.u_lower, nmpc_hi=ncfg.u_upper,
        nmpc_u_init=np.clip(hover_trim(pv), ncfg.u_lower, ncfg.u_upper),  # (its _hover_u)
        nmpc_z_max_m=ncfg.z_max_m, nmpc_energy_eps=ncfg.energy_eps,
        nmpc_soc_reserve_pct=ncfg.soc_reserve_pct, cold_iterations=cold_iterations,
        sqp_tol=tol, qp_max_iter=100, qp_tol=1e-9, qp_reg=max(ncfg.hess_reg, 1e-12),
        nmpc_v_min_cell_v=ncfg.v_min_cell_v, nmpc_i_max_a=ncfg.i_max_a,
        battery_l1=ncfg.battery_l1, battery_l2=ncfg.battery_l2,
        max_plan_age_s=ncfg.plan_age_limit_s, realtime_cold=int(ncfg.cold_start == "realtime"),
        cold_settle_m=ncfg.cold_settle_m, ref_times_s=ocp.ref_times(ncfg.h),
        node_times_s=ocp.node_times(ncfg.h),
    )  # fmt: skip


def _pid_values(gains: PIDGains, delay_s: float, predict_delay: bool, period_s: float,
                max_step_s: float) -> dict:  # fmt: skip
    """The PID's ems_pid_init arguments and its own delay line's sub-step."""
    return dict(pid_gains=gains.vector(), pid_delay_s=delay_s, pid_period_s=period_s,
                pid_max_step_s=max_step_s, pid_predict_delay=predict_delay)  # fmt: skip


def config_struct(params: Params, constraints: Constraints, cfg: SupervisorConfig, ncfg, ocp, *,
                  cold_iterations: int = 50, tol: float = 1e-6, gains: PIDGains | None = None,
                  pid_max_step_s: float = 0.01, nmpc_pv: np.ndarray | None = None):  # fmt: skip
    """The ``ems_controller_config`` (:func:`.controller_c.config_type`) of the supervised
    NMPC of tuning ``ncfg`` (OCP ``ocp``) under ``cfg`` with the cascaded PID of ``gains``
    (CascadedPID's defaults: the supervisor's delay, predicted when > 0); ``nmpc_pv``: the
    NMPC's model parameter vector (default the supervisor's, of ``params``); the reference
    hook not set. Computed, not compiled: what CompiledSupervisor flies and export-c ships."""
    lo, hi = np.asarray(constraints.u_lower, float), np.asarray(constraints.u_upper, float)
    pv = param_vector(params)
    u_trim = np.clip(hover_trim(pv), lo, hi)
    delay_s = params.input_delay_s if cfg.delay_s is None else float(cfg.delay_s)
    cc = controller_c.config_type(ocp.layout.size, len(ocp.ref_times(1.0)), ocp.N + 1)()
    _set(cc, _supervisor_values(cfg, delay_s) | _battery_values(params, cfg, u_trim, pv)
         | _nmpc_values(ncfg, ocp, pv if nmpc_pv is None else nmpc_pv, cold_iterations, tol)
         | _pid_values(gains or PIDGains(), delay_s, delay_s > 0, cfg.control_period_s,
                       pid_max_step_s))  # fmt: skip
    _set(cc, dict(p=pv, lo=lo, hi=hi, u_trim=u_trim, z_max_m=constraints.z_max_m))
    return cc


class CompiledSupervisor:
    """The supervised NMPC of :class:`.supervisor.Supervisor` as one C call a period (module
    docstring); usually built by :func:`build_compiled`. ``fallback``: the
    :class:`~energympc.control.pid.CascadedPID` whose gains, delay and rate the C's PID takes."""

    def __init__(self, primary, fallback: CascadedPID, params: Params,
                 constraints: Constraints | None = None,
                 config: SupervisorConfig | None = None):  # fmt: skip
        self.primary, self.fallback = primary, fallback
        self.nmpc, self._spikes, self._failing, self._margin = unwrap(primary)
        self.cfg = cfg = config or SupervisorConfig()
        if cfg.clock != "model":
            raise ValueError(f"SupervisorConfig.clock: expected 'model' for the C supervisor, "
                             f"got {cfg.clock!r}")  # fmt: skip
        c = constraints or load_constraints()
        self.lo, self.hi = np.asarray(c.u_lower, float), np.asarray(c.u_upper, float)
        self.pv = param_vector(params)
        self.u_trim = np.clip(fallback.u_trim, self.lo, self.hi)
        self.name = f"supervised {getattr(primary, 'name', 'nmpc')} (C)"
        self._delay_s = delay_s = (params.input_delay_s if cfg.delay_s is None
                                   else float(cfg.delay_s))  # fmt: skip
        self.battery = BatteryCheck(params, cfg, self.u_trim, self.pv, self.lo[IDF])
        ocp = self.nmpc.ocp
        pieces = kernels_c.per_piece(delay_s, cfg.delay_max_step_s)
        self.lib = lib = controller_c.functions(ocp, pieces)
        nmpc = self.nmpc
        self._c = cc = config_struct(params, c, cfg, nmpc.cfg, nmpc.ocp,
                                     cold_iterations=nmpc.rti_init_iterations, tol=nmpc.tol,
                                     gains=fallback.gains,
                                     pid_max_step_s=fallback._delay.max_step_s,
                                     nmpc_pv=nmpc.pv)  # fmt: skip
        # the PID's own delay, prediction and rate (CascadedPID's)
        _set(cc, _pid_values(fallback.gains, fallback.delay_s, fallback.predict_delay,
                             fallback.period_s, fallback._delay.max_step_s))  # fmt: skip
        if self._margin is not None:  # the run starts at the base limit (VoltageMargin.reset)
            _set(cc, {"nmpc_v_min_cell_v": self._margin.v_min_base})
        self._reference: Reference | None = None
        self._error: BaseException | None = None  # raised by the reference in the C's call
        self.trace: Trace | None = None  # record_trace(): the runs' inputs for a replay
        self._ref_fn = controller_c.REFERENCE_FN(self._sample)  # kept: the C holds its address
        cc.reference = self._ref_fn
        self._mem = ctypes.create_string_buffer(lib.ems_controller_workspace_size() + 8)
        base = ctypes.addressof(self._mem)
        self._ptr = lib.ems_controller_init(base + (-base) % 8, len(self._mem) - 8,
                                            ctypes.addressof(cc))  # fmt: skip
        if not self._ptr:
            raise ValueError("CompiledSupervisor: ems_controller_init refused the settings")
        self._nmpc_ptr = lib.ems_controller_nmpc(self._ptr)
        # the NMPC's timings (info prep_ms, feedback_ms) through its hook, as RTISolver's: the
        # C core reads no clock itself
        lib.ems_set_clock(self._nmpc_ptr, ctypes.cast(lib.ems_clock_monotonic_ms, ctypes.c_void_p))
        self._info = controller_c.InfoC()
        self._x, self._u = np.zeros(NX), np.zeros(NU)
        self._call = (lib.ems_controller_step, self._x.ctypes.data, self._u.ctypes.data,
                      ctypes.addressof(self._info))  # fmt: skip
        self._new_run()

    # ----------------------------------------------------------------------------------------
    def _sample(self, _user, n: int, times, rows) -> None:
        """The reference hook: ``n`` rows of the reference at ``times`` into ``rows``."""
        out = np.ctypeslib.as_array(rows, (n, 13))
        try:
            t = np.ctypeslib.as_array(times, (n,)).copy()
            out[...] = self._reference.states(t)[:, :13]
        except BaseException as e:  # noqa: BLE001 (re-raised by step: a bug stops the run)
            out[...] = np.nan
            self._error = self._error or e
            return
        if self.trace is not None:
            self.trace.calls.append((t, out.copy()))

    def _new_run(self) -> None:
        self.events_: list[Event] = []
        self._notes: list[dict] = []
        self._k, self._first, self._pending = 0, True, False
        self._v_set = (
            self.nmpc.cfg.v_min_cell_v if self._margin is None else self._margin.v_min_base
        )
        self._v_next = None
        self._mode = 0

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        x0 = np.ascontiguousarray(x0, float)
        self._new_run()
        keep = x0.shape == (NX,)
        if self.trace is not None:
            self.trace = Trace(bytes(self._c), t0, x0 if keep else None)
        self.lib.ems_controller_reset(self._ptr, float(t0), x0.ctypes.data if keep else None)

    @property
    def mode(self) -> str:
        return _MODES[self._mode]

    @property
    def deadline_misses(self) -> int:
        return int(self.lib.ems_controller_deadline_misses(self._ptr))

    @property
    def v_min_cell_v(self) -> float:
        """Loaded cell voltage [V] below which the vehicle holds and lands."""
        return self.battery.v_min_cell_v

    def events(self, t_now: float | None = None) -> list[dict]:
        """Fallback periods: start, reason, duration (as :meth:`.Supervisor.events`)."""
        return [e.as_dict(t_now) for e in sorted(self.events_, key=lambda e: e.t_s)]

    def notes(self) -> list[dict]:
        """Reference events: clamped below-ground references, battery-reserve landing."""
        return list(self._notes)

    def landing_time_s(self, x: np.ndarray) -> float:
        """Duration [s] of a hold-and-land from state ``x``."""
        return landing_time_s(x, self.cfg)

    # ----------------------------------------------------------------------------------------
    def step(self, t: float, x_meas: np.ndarray, reference: Reference):
        x = np.asarray(x_meas, float).reshape(-1)
        self._x[:] = x if x.shape == (NX,) else np.nan
        extra, fail = self._inject(float(t))
        v_min = self._voltage_margin() if self._margin is not None else None
        self._reference = reference
        if self.trace is not None:
            self.trace.calls = []
        fn, px, pu, pi = self._call
        w0 = time.perf_counter()
        self._mode = fn(self._ptr, float(t), px, pu, pi)
        wall_ms = (time.perf_counter() - w0) * 1e3
        if self._error is not None:  # the reference raised inside the C call: as in Python
            error, self._error = self._error, None
            raise error
        if self.trace is not None:
            self.trace.period(t, self._x, extra, fail, v_min, self._u, self._info)
        faults = self._faults()
        self._record(t, faults)
        if self._info.primary_ran:
            self._k, self._pending = self._k + 1, False
            if self._v_next is not None:
                self._v_set, self._v_next = self._v_next, None
        return self._u.copy(), self._info_dict(t, faults, wall_ms)

    def _inject(self, t: float) -> tuple[float, bool]:
        """(latency [ms], failure) the fault wrappers inject into this period's primary step,
        on their schedules over the primary's calls (k counts them: the pre-flight solve is the
        first, what they do to it not part of a period; a period without a finite estimate
        makes none). LatencySpikes: every ``every``-th from ``offset`` is ``extra_ms`` late
        (injected until the C's primary step takes it). FailingSolver: the ``every``-th calls
        and those for times (the NMPC's, t + d) in [t_start_s, t_end_s) fail (this period's
        step only: the next is scheduled again)."""
        if self._first and self.cfg.preflight_init and np.isfinite(self._x).all():
            self._k += 1  # the pre-flight solve
        self._first, k, extra, fail = False, self._k, 0.0, False
        if self._spikes is not None:
            ms, every, offset = self._spikes
            if not self._pending and spike_due(k, every, offset):
                self.lib.ems_controller_inject_latency(self._ptr, ms)
                self._pending, extra = True, ms
        if self._failing is not None:
            every, t0, t1 = self._failing
            t_hat = t + self._delay_s if self.cfg.delay_compensation else t
            fail = fault_scheduled(k, t_hat, every, t0, t1)
            if fail:
                self.lib.ems_controller_inject_failure(self._ptr)
        return extra, fail

    def _voltage_margin(self) -> float | None:
        """VoltageMargin's limit: the base + the observer's margin, set again (for the NMPC's
        next step) when it moved by more than 0.1 mV from the one in force."""
        base = self._margin.v_min_base
        target = base + self._margin.observer.margin_v
        if math.isfinite(base) and abs(target - self._v_set) > 1e-4:
            self.lib.ems_controller_set_v_min_cell_v(self._ptr, target)
            self._v_next = target
            return target
        return None

    def record_trace(self) -> None:
        """Record the next run's inputs and outputs (:class:`Trace`, in ``trace`` from the
        reset on) for ``replay_controller.c``."""
        self.trace = Trace(bytes(self._c), 0.0, None)

    def _faults(self) -> list[str]:
        """The period's faults by name, in the Supervisor's order (the estimate's first)."""
        ci = self._info
        out = []
        if ci.estimate_faults & 1:
            out.append("nonfinite_state")
        if ci.estimate_faults & 2:
            out.append("state_jump")
        return out + supervisor_c.fault_names(ci.primary_faults, self._nmpc_status())

    def _nmpc_status(self) -> str:
        ci = self._info
        if not ci.primary_ran:
            return "skipped"
        if ci.injected_failure:
            return "injected_solver_failure"
        return "ok" if ci.nmpc.fly else STATUS.get(ci.nmpc_status, f"status_{ci.nmpc_status}")

    def _record(self, t: float, faults: list[str]) -> None:
        """The mode periods (ModeMachine's record) and the reference notes of this period."""
        ci = self._info
        for k in range(ci.n_entered):
            mode = _MODES[ci.entered[k]]
            if self.events_ and self.events_[-1].end_s is None:
                self.events_[-1].end_s = t
            if mode != NMPC:
                self.events_.append(Event(t, ",".join(faults) if mode == FALLBACK else
                                          "touchdown", mode))  # fmt: skip
        if ci.clamp_note:
            self._notes.append({"t_s": t, "event": "reference_below_ground_clamped",
                                "z_ref_m": ci.z_ref_m})  # fmt: skip
        if ci.landing_limit:
            if ci.landing_limit == battery_c.SOC_RESERVE:
                note = landing_note(t, "soc_reserve", ci.soc_predicted_pct)
            else:
                note = landing_note(t, "v_min_cell", ci.soc_predicted_pct, ci.v_cell_predicted_v,
                                    self.v_min_cell_v)  # fmt: skip
            self._notes.append(note)

    def _info_dict(self, t: float, faults: list[str], wall_ms: float) -> dict:
        """The step's info, with the keys of :meth:`.Supervisor._info`."""
        ci, mode = self._info, _MODES[self._info.mode]
        ni = ci.nmpc
        if mode in (NMPC, LANDED):
            status = "ok"
        else:
            status = f"fallback:{','.join(faults) or 'rearming'}"
        if ci.held_last_command:
            status += ";held_last_command"
        ran = bool(ci.primary_ran)
        solve_ms = ni.prep_ms + ni.feedback_ms if ran else 0.0  # the NMPC's step (its hook)
        info = {
            "status": status, "ok": status == "ok", "mode": mode, "faults": ",".join(faults),
            "solve_ms": solve_ms if ran else math.nan, "nmpc_ms": ci.nmpc_ms,
            "step_ms": ci.step_ms, "supervisor_ms": wall_ms - solve_ms, "latency_s": ci.latency_s,
            "deadline_miss": bool(ci.deadline_miss), "injected_latency_ms": ci.injected_ms,
            "ref_offset_m": np.array(ci.offset_m[:]), "nmpc_status": self._nmpc_status(),
            "iterations": ni.iterations if ran else np.nan, "cost": ni.cost if ran else np.nan,
        }  # fmt: skip
        ncfg = self.nmpc.cfg
        if ran and (math.isfinite(ncfg.v_min_cell_v) or math.isfinite(ncfg.i_max_a)):
            info.update(battery_slack_v=ni.slack_v, battery_slack_a=ni.slack_i,
                        v_cell_plan_min=ni.v_cell_plan)  # fmt: skip
        if ran and self._margin is not None:  # VoltageMargin's report
            base = self._margin.v_min_base
            info["voltage_margin_v"] = self._v_set - base if math.isfinite(base) else 0.0
        if ci.plan:
            X, _ = self.nmpc._plan_views(self._plan())
            info["predicted_x"] = X
            info["predicted_t"] = ci.t_hat + self.nmpc.ocp.node_times(ncfg.h)
        if ci.fallback_ran:
            info["fallback_status"] = "ok"
        return info

    def _plan(self) -> np.ndarray:
        """The C NMPC's stored plan (a view)."""
        ptr = self.lib.ems_plan(self._nmpc_ptr)
        nw = self.nmpc.ocp.nw
        return np.ctypeslib.as_array(ctypes.cast(ptr, ctypes.POINTER(ctypes.c_double)), (nw,))


class Trace:
    """A run of the C entry point as ``replay_controller.c`` reads it: the config's bytes, and
    (doubles) t0, x0, then per period t, x_meas, the latency injected, whether a failure was,
    the cell-voltage limit set, the reference requests (times and the rows served) and what it
    answered (u, latency_s, mode)."""

    def __init__(self, config: bytes, t0: float, x0: np.ndarray | None):
        self.config = config
        self.values = [float(t0), float(x0 is not None), *(np.zeros(NX) if x0 is None else x0)]
        self.rows: list[list[float]] = []
        self.calls: list = []

    def period(self, t, x, extra_ms, fail, v_min, u, info) -> None:
        row = [float(t), *x.tolist(), float(extra_ms), float(fail), float(v_min is not None),
               0.0 if v_min is None else float(v_min), float(len(self.calls))]  # fmt: skip
        for times, rows in self.calls:
            row += [float(len(times)), *times.tolist(), *rows.ravel().tolist()]
        self.rows.append(row + [*u.tolist(), info.latency_s, float(info.mode)])

    def write(self, config_path, trace_path) -> None:
        """The config's bytes and the trace's doubles (native byte order) to the two paths."""
        Path(config_path).write_bytes(self.config)
        flat = [*self.values, float(len(self.rows))] + [v for r in self.rows for v in r]
        Path(trace_path).write_bytes(np.asarray(flat, float).tobytes())


def build_compiled(params: Params, constraints: Constraints, primary, *,
                   control_rate_hz: float = 50.0, delay_s: float | None = None,
                   config: SupervisorConfig | None = None) -> CompiledSupervisor:  # fmt: skip
    """:func:`.build.build_supervised`'s controller, flown by the C entry point."""
    delay_s = params.input_delay_s if delay_s is None else delay_s
    fallback = CascadedPID(params, constraints, delay_s=delay_s, control_rate_hz=control_rate_hz)
    cfg = dataclasses.replace(config or SupervisorConfig(), control_period_s=1.0 / control_rate_hz,
                              delay_s=delay_s)  # fmt: skip
    return CompiledSupervisor(primary, fallback, params, constraints, cfg)
