"""The supervisor: the NMPC when it is healthy, the cascaded PID when it is not (report 5.2, 6).

It composes the parts of this package, each testable alone: the checks (:mod:`.checks`), the
mode state machine (:mod:`.modes`) and the reference shaping (:mod:`.shaping`); see the package
docstring for what happens every control period.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from ..control.delay import DelayCompensator
from ..control.pid import CascadedPID
from ..control.reference import Reference
from ..errors import FLIGHT_ERRORS, exception_record
from ..solvers import battery_c
from ..vehicle.model import IDF, NX, hover_trim
from ..vehicle.model import param_vector as _param_vector
from ..vehicle.parameters import Constraints, Params, load_constraints
from .checks import BatteryCheck, EstimateCheck, PlanCheck, PrimaryCheck, landing_note
from .compiled import CompiledSupervisor, unwrap
from .config import (
    CLOCK_CHOICES,
    CLOCKS,
    FALLBACK,
    LANDED,
    NMPC,
    PRIMARY_KEYS,
    Event,
    SupervisorConfig,
)
from .kernels import PlanNumbers, StepKernels
from .modes import ModeMachine
from .shaping import ReferenceShaper, landing_time_s


def _check_cost_model(cfg: SupervisorConfig) -> None:
    """The cost model's constants [ms] are finite and >= 0."""
    for k in ("compute_base_ms", "compute_per_sqp_iteration_ms", "compute_per_qp_iteration_ms",
              "compute_supervisor_ms", "compute_fallback_ms"):  # fmt: skip
        v = getattr(cfg, k)
        if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise ValueError(f"SupervisorConfig.{k}: expected a finite time >= 0 [ms], got {v!r}")


def _finite(a: np.ndarray) -> bool:
    """Every entry of the 1-D ``a`` is finite (np.isfinite(a).all() in a sixth of its time on
    the few entries of a state or a command)."""
    return all(map(math.isfinite, a.tolist()))


@dataclass(slots=True)
class _Primary:
    """One period's step of the primary controller: its command and info, faults, time on the
    deadline clock (modelled or measured, + injected latency) [ms], its own wall time [s] (not
    the supervisor's work), and the checks' numbers of its plan (:class:`.kernels.PlanNumbers`,
    None without)."""

    u: np.ndarray | None = None
    info: dict = field(default_factory=dict)
    faults: list = field(default_factory=list)
    elapsed_ms: float = 0.0
    injected_ms: float = 0.0
    wall_s: float = 0.0
    plan: PlanNumbers | None = None


class Supervisor:
    """Controller wrapping ``primary`` (NMPC) and ``fallback`` (PID); see the package docstring.
    Usually built by :func:`~energympc.supervisor.build.build_supervised`. ``info["status"]`` of a
    step says what happened ("ok", or "fallback:<faults>" while the PID flies);
    ``info["supervisor_ms"]`` is the wall time [ms] of the supervisor's own work that step
    (checks, delay prediction, shaping, mode logic; not the primary's or the fallback's step);
    :meth:`events` lists the fallback periods (start [s], reason, duration [s]) and unexpected
    exceptions (with traceback). The numeric work of a period runs in two compiled calls
    (:mod:`.kernels`); ``compiled=False`` calls the same CasADi functions instead (slower).

    What flies: when the primary is the embedded RTI NMPC (latency spikes, failing solves and
    the battery estimate's voltage margin around it allowed) and the fallback the cascaded
    PID, on the "model" clock, each run is flown by the C entry point ``ems_controller_step``
    (:class:`.compiled.CompiledSupervisor`: the same flight, bit for bit); any other primary,
    clock or fault wrapper, or ``c_entry=False``, flies this Python composition of the same C
    parts (``c_entry=True``: the C entry point or an error).

    The deadline clock: by default (``config.clock == "model"``) a step's computation time is
    modelled from its own work (:meth:`SupervisorConfig.modelled_primary_ms`), so a flight does
    not depend on the host; "wall" / "cpu" measure it on the host; ``clock`` (a callable
    returning seconds) replaces the measurement, for exact tests of the timing logic.

    Example::

        sup = build_supervised(params, constraints, build_nmpc(params, constraints))
        res = simulate(sup, man.reference(), man.duration_s, params, x0=man.x0(params))
        sup.events(), sup.deadline_misses
    """

    def __init__(
        self,
        primary,
        fallback,
        params: Params,
        constraints: Constraints | None = None,
        config: SupervisorConfig | None = None,
        clock=None,
        compiled: bool | None = None,
        c_entry: bool | None = None,
    ):
        self.primary, self.fallback = primary, fallback
        self.params, self.c_entry = params, c_entry
        self._c = None  # the C entry point flying this run (see reset), or None
        self.cfg = cfg = config or SupervisorConfig()
        self.constraints = c = constraints or load_constraints()
        self.lo, self.hi = np.asarray(c.u_lower, float), np.asarray(c.u_upper, float)
        self.z_max_m = c.z_max_m
        self.pv = _param_vector(params)
        self.u_trim = np.clip(hover_trim(self.pv), self.lo, self.hi)
        self.comp = DelayCompensator(params, cfg.delay_s, cfg.delay_max_step_s)
        self.name = f"supervised {getattr(primary, 'name', 'nmpc')}"
        if cfg.clock not in CLOCK_CHOICES:
            raise ValueError(f"SupervisorConfig.clock: expected one of {', '.join(CLOCK_CHOICES)}"
                             f", got {cfg.clock!r}")  # fmt: skip
        _check_cost_model(cfg)
        # seconds; injectable so that tests of the timing logic are exact. None: the model.
        self.clock = clock or (None if cfg.clock == "model" else CLOCKS[cfg.clock])
        # the parts
        self.estimate = EstimateCheck(cfg, self.comp.propagate)
        self.check_primary = PrimaryCheck(cfg, self.lo, self.hi, self.z_max_m)
        self.plans = PlanCheck(cfg.plan_consistency_m)
        self.battery = BatteryCheck(params, cfg, self.u_trim, self.pv, self.lo[IDF])
        self.kernels = StepKernels(cfg, self.comp, self.battery, self.lo, self.hi, compiled)
        self.modes = ModeMachine(cfg, callable(getattr(fallback, "handover", None)))
        self.shaper = ReferenceShaper(cfg)
        self._restore: dict = {}  # primary tuning changed during a run, restored by reset()
        self._new_run()

    def _new_run(self) -> None:
        self.modes.reset()
        self.shaper.reset()
        self.plans.reset()
        self.estimate.reset()
        self._deadline_misses = 0
        self._initialised = False
        self._exceptions: dict = {}  # (where, traceback) -> Event

    # ----------------------------------------------------------------------------------------
    def _c_entry_point(self):
        """The C entry point that flies the run (:class:`.compiled.CompiledSupervisor`, built
        from the primary's tuning now), or None when this composition flies it."""
        if self.c_entry is False or self.clock is not None or not self.kernels.pre.compiled:
            return None
        if type(self.fallback) is not CascadedPID or "step" in vars(self.fallback):
            return None  # (a PID of another kind, or one whose step was replaced)
        try:
            unwrap(self.primary)
            return CompiledSupervisor(self.primary, self.fallback, self.params,
                                      self.constraints, self.cfg)  # fmt: skip
        except (ValueError, RuntimeError):  # not a primary the C flies, or no compiler
            if self.c_entry:
                raise
            return None

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        self._reset_python(x0, t0)
        self._c = self._c_entry_point()
        if self._c is not None:
            self._c.reset(x0, t0)

    def _reset_python(self, x0: np.ndarray, t0: float) -> None:
        if self._restore:
            self.primary.update_tuning(**self._restore)
            self._restore = {}
        self._new_run()
        self.estimate.reset(t0, x0)
        self.comp.reset(self.u_trim)
        self.battery.prepare()  # compiled (or loaded from the cache) before the flight
        self.primary.reset(np.asarray(x0, float), t0)
        self.fallback.reset(np.asarray(x0, float), t0)

    @property
    def mode(self) -> str:
        return self.modes.mode if self._c is None else self._c.mode

    @property
    def deadline_misses(self) -> int:
        return self._deadline_misses if self._c is None else self._c.deadline_misses

    @property
    def flies_c(self) -> bool:
        """The run is flown by the C entry point (:meth:`reset` decided)."""
        return self._c is not None

    @property
    def v_min_cell_v(self) -> float:
        """Loaded cell voltage [V] below which the vehicle holds and lands."""
        return self.battery.v_min_cell_v

    def events(self, t_now: float | None = None) -> list[dict]:
        """Fallback periods: start, reason, duration (open ones measured up to ``t_now``); and
        the unexpected exceptions of controller steps (mode ``"exception"``, with traceback)."""
        if self._c is not None:
            return self._c.events(t_now)
        evs = self.modes.events + list(self._exceptions.values())
        return [e.as_dict(t_now) for e in sorted(evs, key=lambda e: e.t_s)]

    def notes(self) -> list[dict]:
        """Reference events: clamped below-ground references, battery-reserve landing."""
        return list(self.shaper.notes) if self._c is None else self._c.notes()

    def landing_time_s(self, x: np.ndarray) -> float:
        """Duration [s] of a hold-and-land from state ``x``."""
        return landing_time_s(x, self.cfg)

    def predicted_cell_voltage(self, x: np.ndarray, info: dict) -> float:
        """Lowest predicted loaded cell voltage [V] (:meth:`.checks.BatteryCheck.cell_voltage_v`
        under the last command sent)."""
        return self.battery.cell_voltage_v(x, info, self.comp.history.last)

    # ----------------------------------------------------------------------------------------
    def step(self, t: float, x_meas: np.ndarray, reference: Reference):
        if self._c is not None:
            return self._c.step(t, x_meas, reference)
        if self.cfg.preflight_init and not self._initialised:
            self._preflight(t, x_meas, reference)
        own0 = time.perf_counter()
        wall0 = self.clock() if self.clock is not None else 0.0
        x, est_faults, x_hat, x_next = self._estimate(t, x_meas)
        ref = self.shaper.safe(t, reference)
        if "nonfinite_state" not in est_faults:  # no primary step without a finite estimate
            p = self._solve_primary(t, x, x_hat, ref)
            ref = self._battery_limits(t, x, p.info, p.plan) or ref
        else:
            p = _Primary()
        faults = est_faults + p.faults

        u_last = self.comp.history.last  # copied by whatever keeps it (a mode switch)
        entered = self.modes.update(t, faults, lambda: self.plans.consistent(p.info),
                                    self.shaper.touched_down(t, x), u_last)  # fmt: skip
        if FALLBACK in entered:
            self._hand_over(t, x, ref, u_last.copy())

        u, status, info_f, fallback_s = self._command(t, x, ref, p.u, faults)
        if self.clock is None:  # the model: the supervisor's work, the primary's, the PID's
            fallback_ran = self.modes.mode not in (NMPC, LANDED)
            step_ms = (self.cfg.compute_supervisor_ms + p.elapsed_ms
                       + (self.cfg.compute_fallback_ms if fallback_ran else 0.0))  # fmt: skip
        else:
            step_ms = (self.clock() - wall0) * 1e3 + p.injected_ms
        latency_ms = self._release_ms(step_ms, p)
        self.comp.record(t, u, latency_ms * 1e-3)

        if self.modes.mode == NMPC and not faults:
            self.shaper.integrate(t, x, ref)
        self.estimate.accept(t, x, est_faults, x_next)
        self.plans.remember(p.info, None if p.plan is None else p.plan.plan_finite)
        own_ms = (time.perf_counter() - own0 - p.wall_s - fallback_s) * 1e3
        return u, self._info(status, faults, p, info_f, step_ms, latency_ms, own_ms)

    # ----------------------------------------------------------------------------------------
    def _preflight(self, t: float, x_meas: np.ndarray, reference: Reference) -> None:
        """Pre-flight initialisation (see :class:`SupervisorConfig`): one untimed solve, not
        part of a control period."""
        x0 = np.asarray(x_meas, float)
        if x0.shape == (NX,) and np.all(np.isfinite(x0)):
            ref0 = self.shaper.safe(t, reference)
            t_hat, x_hat = (self.comp.predict(t, x0, t + self.cfg.control_period_s)
                            if self.cfg.delay_compensation else (t, x0))  # fmt: skip
            _, info, _ = self._primary_step(t_hat, x_hat, ref0, t)
            self.kernels.plan(x0, info, self.comp.history.last)  # builds the call for its plan
        self._initialised = True

    def _estimate(self, t: float, x_meas) -> tuple[np.ndarray, list[str], np.ndarray | None,
                                                   tuple | None]:  # fmt: skip
        """(state to control from, faults of the estimate, x_hat(t + d) or None, (t + T, the
        state there on the way to x_hat) or None): for a finite estimate the jump check and the
        delay prediction in one compiled call (the delay prediction is cut at the next period's
        time T later: the next jump check compares with the state there)."""
        x_meas = np.asarray(x_meas, float)
        if x_meas.shape != (NX,) or not _finite(x_meas):
            return (*self.estimate.check(t, x_meas), None, None)
        t_next = t + self.cfg.control_period_s
        t_hat = t + self.comp.delay_s if self.cfg.delay_compensation else None
        jump, x_hat, x_next = self.kernels.predict(t, x_meas, self.estimate.start(t), t_hat,
                                                   t_next)  # fmt: skip
        nxt = None if x_next is None else (t_next, x_next)
        return (*self.estimate.check(t, x_meas, jump), x_hat, nxt)

    def _solve_primary(self, t: float, x: np.ndarray, x_hat, ref: Reference) -> _Primary:
        """The primary's step from the delay-compensated state ``x_hat`` (predicted here when
        None), timed on the deadline clock, and its faults."""
        if not self.cfg.delay_compensation:
            t_hat, x_hat = t, x
        elif x_hat is None:
            t_hat, x_hat = self.comp.predict(t, x, t + self.cfg.control_period_s)
        else:
            t_hat = t + self.comp.delay_s
        ref_n = self.shaper.for_primary(ref)
        own = time.perf_counter()
        w0 = self.clock() if self.clock is not None else 0.0
        u, info, exc_faults = self._primary_step(t_hat, x_hat, ref_n, t)
        injected = float(info.get("injected_latency_ms", 0.0))
        if self.clock is None:
            elapsed_ms = self.cfg.modelled_primary_ms(info) + injected
        else:
            elapsed_ms = (self.clock() - w0) * 1e3 + injected
        wall_s = time.perf_counter() - own
        landing = self.shaper.landing is not None  # (the battery check decides nothing then)
        plan = self.kernels.plan(x, info, self.comp.history.last, u, landing)
        faults = exc_faults  # the step raised: nothing else to check
        if u is not None:
            faults = exc_faults + self.check_primary(u, info, elapsed_ms, plan)
        if "deadline_miss" in faults:
            self._deadline_misses += 1
        return _Primary(u, info, faults, elapsed_ms, injected, wall_s, plan)

    def _battery_limits(self, t: float, x: np.ndarray, info: dict,
                        plan: PlanNumbers | None = None) -> Reference | None:  # fmt: skip
        """Start hold-and-land when the predicted SOC crosses the reserve or the predicted cell
        voltage the trigger (``plan``'s when computed already; the decision is
        ``ems_battery_limits``, :meth:`.checks.BatteryCheck.limit`); returns the landing
        reference when one started now."""
        if plan is not None:  # decided with the plan's numbers (kernels.StepKernels.plan)
            limit, soc_pred, v_pred = plan.limit, plan.soc_predicted_pct, plan.v_cell_min_v
        else:  # the general path's voltages, computed only when the decision needs them
            later = partial(self.predicted_cell_voltage, x, info)
            landing = self.shaper.landing is not None
            limit, soc_pred, v_pred = self.battery.limit(landing, x, info, later)
        if limit == battery_c.SOC_RESERVE:
            return self._start_landing(t, x, soc_pred)
        if limit == battery_c.V_MIN_CELL:
            return self._start_landing(t, x, soc_pred, "v_min_cell", v_pred)
        return None

    def _start_landing(self, t: float, x: np.ndarray, soc_pred: float, limit: str = "soc_reserve",
                       v_cell_pred: float | None = None) -> Reference:  # fmt: skip
        # The reserve triggered the landing; the landing itself must be allowed to use it (an
        # NMPC held to a terminal SOC it can no longer reach fights the descent).
        cfg_p = getattr(self.primary, "cfg", None)
        update = getattr(self.primary, "update_tuning", None)
        reserve = getattr(cfg_p, "soc_reserve_pct", None)
        if callable(update) and reserve is not None and math.isfinite(reserve):
            update(soc_reserve_pct=-math.inf)
            self._restore["soc_reserve_pct"] = reserve
        note = landing_note(t, limit, soc_pred, v_cell_pred, self.v_min_cell_v)
        return self.shaper.start_landing(t, x, note)

    def _hand_over(self, t: float, x: np.ndarray, ref: Reference, u_last: np.ndarray) -> None:
        """The PID takes over bumplessly by itself (integrator initialised from the last
        command, residual faded out) when it can; else it starts afresh (and is blended in)."""
        handover = getattr(self.fallback, "handover", None)
        if callable(handover):
            handover(u_last, x.copy(), t, ref)
        else:
            self.fallback.reset(x.copy(), t)

    def _command(self, t, x, ref, u_p, faults) -> tuple[np.ndarray, str, dict, float]:
        """The command of the mode flown, blended after a switch, always finite and within
        bounds; its status; the fallback's info; the fallback step's wall time [s]."""
        info_f, fallback_s = {}, 0.0
        if self.modes.mode == NMPC:
            u = np.asarray(u_p, float)
            status = "ok"
        elif self.modes.mode == LANDED:
            u = self.u_trim.copy()
            u[IDF] = self.lo[IDF]  # motors to idle on the ground
            status = "ok"  # landed and idle, as intended
        else:
            w = time.perf_counter()
            u, info_f = self._fallback_step(t, x, ref)
            u = self._within_battery_limits(x, u)
            fallback_s = time.perf_counter() - w
            # the fallback flew this period: say so, and why (this period's faults, or still
            # waiting for the NMPC to prove healthy before re-arming)
            status = f"fallback:{','.join(faults) or 'rearming'}"
            if str(info_f.get("status", "ok")) != "ok":
                status += f";fallback_status:{info_f['status']}"
        u = self.modes.blend(t, u)
        if u.shape != self.lo.shape or not _finite(u):
            u = self.comp.history.last.copy()
            status += ";held_last_command"
            if not np.isfinite(u).all():
                u = self.u_trim.copy()
        # np.clip for a finite u (min/max: a third of np.clip's time on 4 entries)
        return np.minimum(np.maximum(u, self.lo), self.hi), status, info_f, fallback_s

    def _within_battery_limits(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The fallback's throttle held to the primary's battery limits (``v_min_cell_v``,
        ``i_max_a`` of its config): the same throttle cap as the NMPC's
        (energympc.control.nmpc), at the present estimate
        (:meth:`.checks.BatteryCheck.within_limits`). The PID knows nothing of the pack:
        without this a fallback late in a discharge could pull the cell voltage below the
        cut-off the NMPC was keeping."""
        cfg = getattr(self.primary, "cfg", None)
        return self.battery.within_limits(x, u, getattr(cfg, "v_min_cell_v", -math.inf),
                                          getattr(cfg, "i_max_a", math.inf))  # fmt: skip

    def _release_ms(self, step_ms: float, p: _Primary) -> float:
        """Release time [ms] of the command: an on-time NMPC command when it is ready; a late
        one is dropped at the deadline and the fallback's command goes out then."""
        cfg = self.cfg
        if "deadline_miss" in p.faults:
            latency_ms = cfg.deadline_ms + max(step_ms - p.elapsed_ms, 0.0)
        else:
            latency_ms = step_ms
        return min(latency_ms, cfg.control_period_s * 1e3)

    def _info(self, status, faults, p: _Primary, info_f, step_ms, latency_ms, own_ms) -> dict:
        info_p = p.info
        info = {
            "status": status,
            "ok": status == "ok",
            "mode": self.modes.mode,
            "faults": ",".join(faults),
            "solve_ms": float(info_p.get("solve_ms", p.elapsed_ms)) if info_p else math.nan,
            "nmpc_ms": p.elapsed_ms,
            "step_ms": step_ms,  # the whole step on the deadline clock (+ injected latency)
            "supervisor_ms": own_ms,  # wall time of the supervisor's own work
            "latency_s": latency_ms * 1e-3,
            "deadline_miss": "deadline_miss" in p.faults,
            "injected_latency_ms": p.injected_ms,
            "ref_offset_m": self.shaper.offset.copy(),
            "nmpc_status": str(info_p.get("status", "skipped")) if info_p else "skipped",
            "iterations": info_p.get("iterations", np.nan),
            "cost": info_p.get("cost", np.nan),
        }
        for k in PRIMARY_KEYS:  # the NMPC's own report, passed through
            if k in info_p:
                info[k] = info_p[k]
        if "predicted_x" in info_p:
            info["predicted_x"] = info_p["predicted_x"]
            info["predicted_t"] = info_p.get("predicted_t")
        if info_f:
            info["fallback_status"] = str(info_f.get("status", "ok"))
        tb = info_p.get("traceback") or info_f.get("traceback")
        if tb:
            info["traceback"] = tb
        return info

    # ----------------------------------------------------------------------------------------
    def _record_exception(self, t: float, where: str, exc: Exception | None, tb: str) -> str:
        """Keep the traceback of an unexpected exception (raised by a controller step, or caught
        and reported by it in ``info["traceback"]``) as an event; returns the fault name."""
        name = exc.__class__.__name__ if exc is not None else tb.strip().splitlines()[-1]
        name = name.split(":")[0]
        reason = f"exception:{where}:{name}"
        ev = self._exceptions.get((where, tb))
        if ev is None:
            self._exceptions[(where, tb)] = Event(t, reason, "exception", t, detail=tb)
        else:
            ev.count += 1
        return reason

    def _primary_step(self, t_hat, x_hat, ref, t):
        """The primary's step; a numerical failure it raises (``errors.FLIGHT_ERRORS``) becomes
        a failed step (the fallback flies) recorded with its traceback, never a crash of the
        control loop; any other exception is a bug and stops the run."""
        try:
            u, info = self.primary.step(t_hat, x_hat, ref)
        except FLIGHT_ERRORS as e:  # a bug (TypeError, KeyError, ...) stops the run instead
            tb = exception_record(e)  # re-raised under ENERGYMPC_STRICT
            reason = self._record_exception(t, "primary", e, tb)
            return None, {"status": reason, "ok": False, "traceback": tb}, [reason]
        info = dict(info or {})
        extra = []
        if info.get("traceback"):  # caught (and flown through) inside the primary itself
            extra.append(self._record_exception(t, "primary", None, str(info["traceback"])))
        return u, info, extra

    def _fallback_step(self, t, x, ref) -> tuple[np.ndarray, dict]:
        """The fallback's step; a numerical failure it raises is recorded, its command replaced."""
        try:
            u, info_f = self.fallback.step(t, x, ref)
            info_f = dict(info_f or {})
        except FLIGHT_ERRORS as e:  # as for the primary: numerical failures only
            tb = exception_record(e)  # re-raised under ENERGYMPC_STRICT
            reason = self._record_exception(t, "fallback", e, tb)
            u, info_f = np.full(self.lo.shape, np.nan), {"status": reason, "traceback": tb}
        return np.asarray(u, float), info_f
