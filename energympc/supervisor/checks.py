"""The supervisor's checks, each usable alone (report 5.2, 6):

- :class:`EstimateCheck`: the state estimate is finite and consistent with the model's
  one-period prediction from the previous estimate under the inputs actually sent (a jump
  means a broken estimate); a non-finite one is replaced by dead reckoning;
- :class:`PrimaryCheck`: the primary's step met the deadline, reported success, and gave a
  finite command within the input bounds and a finite plan inside the envelope;
- :class:`PlanCheck`: successive plans agree where they overlap (re-arm only a converged solver);
- :class:`BatteryCheck`: the SOC one horizon ahead and the lowest loaded cell voltage [V] of the
  plan, of the present state and of a landing started one horizon from now (the model's
  voltage, evaluated through compiled CasADi functions).
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable
from functools import lru_cache

import casadi as ca
import numpy as np

from ..battery import propulsion
from ..solvers import battery_c, delay_c, supervisor_c
from ..solvers.codegen import compile_functions
from ..vehicle import quaternion as quat
from ..vehicle.model import (
    IP,
    IPD,
    IQ,
    ISOC,
    NP,
    NU,
    NX,
    _effective_throttle_for_thrust,
    battery_state,
    battery_symbols,
    get_model,
    rk4,
)
from ..vehicle.parameters import Params
from .config import V_MARGIN_CELL_V, SupervisorConfig
from .shaping import landing_time_s


# --------------------------------------------------------------------------------------------
class EstimateCheck:
    """Faults of the state estimate. ``propagate(t0, x0, t1)`` predicts the state at ``t1``
    from ``x0`` at ``t0`` under the inputs sent meanwhile (the delay compensator's model).
    The decisions, the jump distances (libm's acos, as the compiled period) and the state kept
    between periods are ``ems_estimate_*`` of ``ems_delay.c``
    (:mod:`energympc.solvers.delay_c`); this class predicts through ``propagate`` and names
    the faults.

    Example::

        est = EstimateCheck(cfg, comp.propagate)
        est.reset(0.0, x0)
        x, faults = est.check(0.02, x_meas)     # faults: [], ["state_jump"], ["nonfinite_state"]
        est.accept(0.02, x, faults)             # at the end of the period

    ``accept`` may also keep the prediction of the next estimate from ``x``, (t_next, x_next):
    the supervisor's delay prediction passes through the next measurement time, and the next
    check compares with that state instead of integrating the same interval again
    (:meth:`start` hands it out when its time is the check's, within 1e-9 s).
    """

    def __init__(self, cfg: SupervisorConfig, propagate: Callable):
        self.cfg, self.propagate = cfg, propagate
        lib = delay_c.functions()
        self._mem, self._ptr = delay_c.new("estimate")
        lib.ems_estimate_init(self._ptr, cfg.jump_position_m, cfg.jump_velocity_mps,
                              cfg.jump_attitude_deg)  # fmt: skip
        self._t0 = ctypes.c_double()
        self._t0_ptr = ctypes.addressof(self._t0)
        # the arrays handed over are copied into these (a pointer lookup costs more than a copy)
        self._x0, self._x, self._x_next, self._x_meas, self._scratch = np.empty((5, NX))
        self._x0_ptr, self._x_ptr, self._x_next_ptr, self._x_meas_ptr, self._scratch_ptr = (
            a.ctypes.data for a in (self._x0, self._x, self._x_next, self._x_meas, self._scratch)
        )
        self._jump = (ctypes.c_double * 3)()  # dp [m], dv [m/s], da [rad]
        self._jump_ptr = ctypes.addressof(self._jump)
        self._start, self._begin = lib.ems_estimate_start, lib.ems_estimate_begin
        self._jump_c, self._fault = lib.ems_estimate_jump, lib.ems_estimate_jump_fault
        self._accept, self._reset = lib.ems_estimate_accept, lib.ems_estimate_reset
        self._next_x = None  # the x_next of the last accept: start hands out this very object
        self.reset()

    def reset(self, t0: float | None = None, x0: np.ndarray | None = None) -> None:
        """Forget the past; ``x0`` (kept when finite, of NX entries) is the estimate at ``t0``."""
        x0 = None if x0 is None else np.ascontiguousarray(x0, float)
        keep = t0 is not None and x0 is not None and x0.shape == (NX,)
        self._reset(self._ptr, float(t0) if keep else 0.0, x0.ctypes.data if keep else None)
        self._next_x = None

    def start(self, t: float) -> tuple[float, np.ndarray, np.ndarray | None] | None:
        """(t0, x0, x_pred): where the jump check at ``t`` predicts from (the previous period's
        finite estimate) and the prediction from it at ``t`` kept by :meth:`accept` (None when
        none was, or for another time); None when there is nothing to check against."""
        code = self._start(self._ptr, t, self._t0_ptr, self._x0_ptr, self._scratch_ptr)
        if not code:
            return None
        return self._t0.value, self._x0.copy(), self._next_x if code == 2 else None

    def check(self, t: float, x_meas: np.ndarray, jump=None) -> tuple[np.ndarray, list[str]]:
        """State to control from at ``t`` [s], and the faults of the estimate: ``state_jump``
        when it is more than ``jump_position_m``, ``jump_velocity_mps`` or
        ``jump_attitude_deg`` off the prediction from the previous period's (finite) estimate;
        ``nonfinite_state`` (then dead reckoning from the last finite estimate). ``jump``: the
        distances (dp [m], dv [m/s], da [rad]) of ``x_meas`` from the prediction from
        :meth:`start`, when already computed (:mod:`.kernels`, for a finite ``x_meas`` of the
        right shape); else ``propagate`` predicts."""
        x_meas = np.asarray(x_meas, float)
        if jump is not None:
            self._jump[:] = jump
            return x_meas, (["state_jump"] if self._fault(self._ptr, self._jump_ptr) else [])
        xm = None
        if x_meas.shape == (NX,):
            self._x_meas[:] = x_meas
            xm = self._x_meas_ptr
        code = self._begin(self._ptr, t, xm, self._t0_ptr, self._x0_ptr)
        x0 = self._x0.copy()
        if code == delay_c.EST_HOVER:  # never a finite estimate: level, at rest at the origin
            return x0, ["nonfinite_state"]
        if code == delay_c.EST_DEAD_RECKON:
            return self.propagate(self._t0.value, x0, t), ["nonfinite_state"]
        if code != delay_c.EST_CHECK:  # finite, nothing to check it against
            return x_meas, []
        x_pred = self.propagate(self._t0.value, x0, t)
        self._scratch[:] = x_pred
        jumped = self._jump_c(self._ptr, xm, self._scratch_ptr, self._jump_ptr)
        return x_meas, (["state_jump"] if jumped else [])

    def accept(self, t: float, x: np.ndarray, faults: list[str],
               predicted: tuple[float, np.ndarray] | None = None) -> None:  # fmt: skip
        """End of the period at ``t``: ``x`` becomes the reference of the next jump check
        unless the estimate was non-finite (the first finite one after it is not checked);
        ``predicted`` = (t_next, x_next): the state at t_next predicted from ``x`` under the
        inputs sent (kept for the next check)."""
        self._next_x = None
        if "nonfinite_state" in faults:
            self._accept(self._ptr, t, None, 1, 0.0, None)
            return
        self._x[:] = x
        if predicted is None:
            self._accept(self._ptr, t, self._x_ptr, 0, 0.0, None)
            return
        t_next, x_next = predicted
        self._x_next[:] = x_next
        self._accept(self._ptr, t, self._x_ptr, 0, t_next, self._x_next_ptr)
        self._next_x = x_next


# --------------------------------------------------------------------------------------------
class PrimaryCheck:
    """Faults of one step of the primary controller, given the input bounds ``lo``, ``hi`` and
    the highest allowed NED z of a plan, ``z_max_m`` [m] (+ 5 cm). The decision is
    ``ems_check_primary`` (:mod:`energympc.solvers.supervisor_c`); this class reads the step's
    info and names the faults."""

    def __init__(self, cfg: SupervisorConfig, lo: np.ndarray, hi: np.ndarray, z_max_m: float):
        self.cfg, self.lo, self.hi, self.z_max_m = cfg, lo, hi, z_max_m
        self._lo_tol, self._hi_tol = lo - cfg.bound_tol, hi + cfg.bound_tol
        self._c = c = supervisor_c.PrimaryCheckC()
        c.deadline_ms, c.plan_max_tilt_deg = cfg.deadline_ms, cfg.plan_max_tilt_deg
        c.z_max_m = z_max_m
        c.lo_tol[:], c.hi_tol[:] = self._lo_tol.tolist(), self._hi_tol.tolist()
        self._ptr = ctypes.addressof(c)
        self._u = np.zeros(supervisor_c.NU)
        self._u_ptr = self._u.ctypes.data  # looked up once: a lookup costs more than the check
        self._check = supervisor_c.functions().ems_check_primary

    def __call__(self, u, info: dict, elapsed_ms: float, numbers=None) -> list[str]:
        """``deadline_miss`` (``elapsed_ms`` over the deadline), ``solver:<status>``,
        ``nonfinite_command``, ``bound_violation``, ``nonfinite_plan``,
        ``plan_out_of_envelope`` (above ``z_max_m``, or tilted over ``plan_max_tilt_deg``).
        ``numbers``: the plan's envelope, already computed (:class:`.kernels.PlanNumbers` of
        this ``info``)."""
        status = str(info.get("status", "ok"))
        solver_ok = bool(info.get("ok", status == "ok")) and status == "ok"
        u = np.asarray(u, float).reshape(-1)
        u_ptr = None
        if u.shape == self.lo.shape:
            self._u[:] = u
            u_ptr = self._u_ptr
        plan, z_tilt = self._plan(info, numbers)
        bits = self._check(self._ptr, elapsed_ms, solver_ok, u_ptr, plan, *z_tilt)
        return supervisor_c.fault_names(bits, status) if bits else []

    @staticmethod
    def _plan(info: dict, numbers) -> tuple[int, tuple[float, float]]:
        """(EMS_PLAN_* of the step's plan, its highest NED z [m] and largest tilt [rad])."""
        px = info.get("predicted_x")
        if px is None:
            return supervisor_c.PLAN_NONE, (0.0, 0.0)
        if numbers is not None:
            if not numbers.plan_finite:
                return supervisor_c.PLAN_NONFINITE, (0.0, 0.0)
            return supervisor_c.PLAN_FINITE, (numbers.z_max_m, numbers.tilt_max_rad)
        px = np.asarray(px, float)
        if not np.isfinite(px).all():
            return supervisor_c.PLAN_NONFINITE, (0.0, 0.0)
        if not px.shape[0]:
            return supervisor_c.PLAN_EMPTY, (0.0, 0.0)
        return supervisor_c.PLAN_FINITE, (float(px[:, IPD].max()),
                                          float(quat.tilt_rad(px[:, IQ]).max()))  # fmt: skip


class PlanCheck:
    """Consistency of successive plans (``info["predicted_t"]``, ``info["predicted_x"]``): the
    positions agree within ``tol_m`` [m] where the new plan and the previous one overlap
    (``ems_plan_consistent``, :mod:`energympc.solvers.supervisor_c`)."""

    def __init__(self, tol_m: float):
        self.tol_m = tol_m
        self.prev: tuple | None = None  # (t, x) of the previous finite plan
        self._consistent = supervisor_c.functions().ems_plan_consistent

    def reset(self) -> None:
        self.prev = None

    def consistent(self, info: dict) -> bool:
        """True without a plan (nothing to compare); False for the first plan or no overlap."""
        px, pt = info.get("predicted_x"), info.get("predicted_t")
        if px is None or pt is None:
            return True
        if self.prev is None:
            return False
        (t1, p1), (t0, p0) = _positions(pt, px), _positions(*self.prev)
        return bool(self._consistent(t1.ctypes.data, p1.ctypes.data, t1.size, t0.ctypes.data,
                                     p0.ctypes.data, t0.size, self.tol_m))  # fmt: skip

    def remember(self, info: dict, finite: bool | None = None) -> None:
        """Keep this period's plan (when finite: ``finite``, tested here when None) for the next
        comparison (as arrays when one is made: the NMPC plans every period, the comparison
        runs only while it re-arms)."""
        px, pt = info.get("predicted_x"), info.get("predicted_t")
        if px is not None and pt is not None:
            if np.isfinite(np.asarray(px, float)).all() if finite is None else finite:
                self.prev = (pt, px)


def _positions(t, x) -> tuple[np.ndarray, np.ndarray]:
    """(times (n), positions (n, 3)) of a plan, contiguous, for the C call."""
    return np.ascontiguousarray(t, float), np.ascontiguousarray(np.asarray(x, float)[:, IP])


def landing_note(
    t: float,
    limit: str,
    soc_pred: float,
    v_cell_pred: float | None = None,
    v_min_cell_v: float | None = None,
) -> dict:
    """The reference note of a hold-and-land the battery check started at ``t`` [s]: ``limit``
    "soc_reserve" or "v_min_cell", the predicted SOC [%] and, for the voltage, the predicted
    and the trigger cell voltage [V]."""
    note = {"t_s": t, "event": "battery_reserve_hold_and_land" if limit == "soc_reserve"
            else "low_voltage_hold_and_land", "limit": limit,
            "soc_predicted_pct": float(soc_pred)}  # fmt: skip
    if v_cell_pred is not None:
        note.update(v_cell_predicted_v=float(v_cell_pred), v_min_cell_v=v_min_cell_v)
    return note


# --------------------------------------------------------------------------------------------
@lru_cache(maxsize=8)
def _voltage_map(n_rc: int, n: int) -> ca.Function:
    """The model's terminal voltage over the ``n`` nodes of a plan (compiled once per shape,
    cached by :mod:`energympc.solvers.codegen`)."""
    m = get_model(n_rc).voltage.map(n)
    args = [m.mx_in(i) for i in range(3)]
    f = ca.Function(f"sup_plan_voltage_{n_rc}_{n}", args, m.call(args)).expand()
    return compile_functions([f], f.name())[f.name()]


# The landing prediction's RK4 steps are at most this long [s] (2 of them up to 40 s, 4 up to
# 80 s, 8 up to 160 s and beyond; see landing_voltage_expr)
LANDING_STEP_S = 20.0
LANDING_MAX_STEPS = 8


@lru_cache(maxsize=1)
def _landing_parts() -> tuple[ca.Function, ca.Function]:
    """(rates, trimmed): the state's rates while the vehicle hovers held still, the commands
    trimmed to the pack voltage of that state (xl, p, servo commands (2), hover effective
    throttle) -> x_dot (zero but for the pack's entries: ``get_model().f``); and the pack
    terminal voltage at that trim (xl, p, de)."""
    xl, p = ca.SX.sym("xl", NX), ca.SX.sym("p", NP)
    us, de = ca.SX.sym("us", 2), ca.SX.sym("de")
    soc, v_rc = battery_state(xl)
    d, dd, v, _ = propulsion.pack_state_for_effective(de, 0.0, soc, v_rc, battery_symbols(p))
    xdot = get_model().f(xl, ca.vertcat(us, d, dd), p, ca.DM.zeros(3))
    held = ca.vertcat(ca.DM.zeros(ISOC), xdot[ISOC:])  # the vehicle held still, the pack moves on
    return (ca.Function("sup_landing_rates", [xl, p, us, de], [held]),
            ca.Function("sup_landing_trimmed", [xl, p, de], [v]))  # fmt: skip


@lru_cache(maxsize=1)
def _landing_step() -> ca.Function:
    """(active, xl, p, us, de, h) -> xl after one RK4 step (:func:`energympc.vehicle.model.rk4`) of
    length h [s] of the landing's rates (:func:`_landing_parts`) when active, else xl."""
    xl, p = ca.SX.sym("xl", NX), ca.SX.sym("p", NP)
    us, de, h = ca.SX.sym("us", 2), ca.SX.sym("de"), ca.SX.sym("h")
    rates, _ = _landing_parts()
    step = rk4(lambda xs, _u, ps, _w: rates(xs, ps, us, de), xl, None, p, None, h)
    args = [xl, p, us, de, h]
    return ca.Function.conditional("sup_landing_substep",
                                   [ca.Function("sup_landing_hold", args, [xl])],
                                   ca.Function("sup_landing_step", args, [step]))  # fmt: skip


def landing_voltage_expr(x, p, us, de, T):
    """Pack terminal voltage [V] after hovering for T [s] from the battery state of x: RK4 of
    the pack's rates in 2, 4 or 8 equal steps (of at most :data:`LANDING_STEP_S` up to 160 s),
    the commands re-trimmed to the pack voltage at every stage (the exact inverse of the
    voltage-dependent propulsion): hovering held still is an ODE of the pack state alone.
    Within 6 mV of a 256-step solution over landings of up to 160 s at any SOC (re-trimming
    once a step instead made the prediction first order: up to 0.5 V high at a low SOC). Each
    step calls one compiled step (small code; the unused ones are skipped)."""
    n = 2 + 2 * (T > 2 * LANDING_STEP_S) + 4 * (T > 4 * LANDING_STEP_S)
    step, h = _landing_step(), T / n
    xl = x
    for k in range(LANDING_MAX_STEPS):
        xl = step(k < n, xl, p, us, de, h)
    return _landing_parts()[1](xl, p, de)


@lru_cache(maxsize=1)
def landing_voltage_function() -> ca.Function:
    """(x, p, servo commands (2), hover effective throttle, T [s]) -> pack terminal voltage [V]
    after hovering for T from the battery state of x (:func:`landing_voltage_expr`)."""
    x, p = ca.MX.sym("x", NX), ca.MX.sym("p", NP)
    us, de, T = ca.MX.sym("us", 2), ca.MX.sym("de"), ca.MX.sym("T")
    return ca.Function("sup_landing_voltage", [x, p, us, de, T],
                       [landing_voltage_expr(x, p, us, de, T)])  # fmt: skip


@lru_cache(maxsize=1)
def _landing_voltage() -> ca.Function:
    """:func:`landing_voltage_function`, compiled (cached by :mod:`energympc.solvers.codegen`)."""
    f = landing_voltage_function()
    return compile_functions([f], f.name())[f.name()]


def hover_draw(params: Params, u_trim: np.ndarray, pv: np.ndarray) -> tuple[float, float]:
    """(the pack current [A] of hovering at the trim ``u_trim`` with a full, rested pack, the
    hover effective throttle: one at every pack state, as thrust depends on it alone)."""
    x_h = np.zeros(NX)
    x_h[9], x_h[ISOC] = 1.0, 100.0
    i_hover = float(get_model().current(x_h, u_trim, pv))
    mg = params.data["mass_kg"] * params.data["gravity_mps2"]
    return i_hover, _effective_throttle_for_thrust(mg, pv)


class BatteryCheck:
    """Predictions behind the hold-and-land triggers, for the parameters ``params``, the hover
    trim ``u_trim`` and parameter vector ``pv`` of the model; ``throttle_min``: the lowest
    throttle command (the fallback's held throttle is never pushed below it).

    ``v_min_cell_v`` [V]: the loaded cell voltage that triggers a landing (the config's, or the
    pack's cut-off + :data:`V_MARGIN_CELL_V`); ``hover_soc_rate`` [%/s]: the SOC drop of
    hovering (report eq. 20 with the model's current at the trim). The decisions (these two,
    the SOC and lowest cell voltage predicted, which limit starts a landing, the fallback's
    throttle cap) are ``ems_battery.c``'s (:mod:`energympc.solvers.battery_c`); this class
    computes the voltages they compare (compiled CasADi calls) and reads the plan.
    """

    def __init__(self, params: Params, cfg: SupervisorConfig, u_trim: np.ndarray, pv: np.ndarray,
                 throttle_min: float = -math.inf):  # fmt: skip
        self.cfg, self.u_trim, self.pv = cfg, u_trim, pv
        self.throttle_min = float(throttle_min)
        self.i_hover_a, self.d_eff_hover = hover_draw(params, u_trim, pv)
        i_hover = self.i_hover_a
        self.cells = int(params.battery["cells"])
        lib = battery_c.functions()
        self._mem, self._ptr = battery_c.new()
        self._pv = np.ascontiguousarray(pv, float)
        v_min, res = cfg.v_min_cell_v, cfg.battery_reserve_pct
        lib.ems_battery_init(self._ptr, self._pv.ctypes.data, self.cells,
                             float(params.battery["capacity_ah"]), i_hover,
                             float(params.battery["v_min_cell_v"]), V_MARGIN_CELL_V,
                             v_min is not None, 0.0 if v_min is None else float(v_min),
                             res is not None, 0.0 if res is None else float(res))  # fmt: skip
        self.v_min_cell_v = lib.ems_battery_binding_v_min_cell_v(self._ptr)
        self.hover_soc_rate = lib.ems_battery_binding_hover_soc_rate(self._ptr)
        self._soc, self._cell_v = lib.ems_battery_soc_pct, lib.ems_battery_cell_voltage_v
        self._limits, self._within = lib.ems_battery_limits, lib.ems_battery_within_limits
        self._decide = lib.ems_battery_check
        self._out = (ctypes.c_double * 3)()
        self._out_ptr = ctypes.addressof(self._out)
        # the arrays handed over are copied into these (a pointer lookup costs more than a copy)
        self._x, self._u, self._u_out = np.empty(NX), np.empty(NU), np.empty(NU)
        self._x_ptr, self._u_ptr, self._u_out_ptr = (
            a.ctypes.data for a in (self._x, self._u, self._u_out)
        )

    @staticmethod
    def prepare() -> None:
        """Compile (or load from the cache) the landing prediction before a flight."""
        _landing_voltage()

    @staticmethod
    def plan_soc(info: dict) -> tuple[float, bool, float]:
        """(the plan's last SOC [%] (nan without a plan), whether it has times, its horizon [s]:
        last time - first): what :meth:`soc_pct` reads of a step's info."""
        px, pt = info.get("predicted_x"), info.get("predicted_t")
        soc = float(np.asarray(px)[-1, ISOC]) if px is not None else math.nan
        return soc, pt is not None, float(pt[-1] - pt[0]) if pt is not None else 0.0

    def soc_pct(self, x: np.ndarray, info: dict) -> float:
        """Lower of two predictions of the SOC [%] one horizon ahead: the plan's last node, and
        hovering that long from ``x``. The second matters when the NMPC itself holds a terminal
        SOC reserve: its plan then bends to keep SOC_N at the reserve (and stops being a
        flyable plan) instead of showing the crossing. Without a plan the horizon is 2 s
        (``ems_battery_soc_pct``)."""
        return self._soc(self._ptr, float(x[ISOC]), *self.plan_soc(info))

    def lowest_cell_v(self, v_ptr: int, n: int) -> float:
        """The lowest finite of the ``n`` pack voltages [V] at address ``v_ptr`` per cell; inf
        when none is (``ems_battery_cell_voltage_v``)."""
        return self._cell_v(self._ptr, v_ptr, n)

    def cell_voltage_v(self, x: np.ndarray, info: dict, u_last: np.ndarray) -> float:
        """Lowest loaded cell voltage [V] of: the plan (the model's terminal voltage at each node
        under that node's input; the last node under the last input), the present state under
        the last command sent ``u_last``, and hovering at the end of a landing started one
        horizon from now (SOC lowered by the hover draw, RC voltages at least those of steady
        hover): the landing must still be possible when the trigger fires. Non-finite entries
        are ignored; inf when there is nothing to predict from."""
        vs = []
        x = np.asarray(x, float)
        horizon = 0.0
        pt = info.get("predicted_t")
        if pt is not None and len(pt) > 1:
            horizon = float(pt[-1] - pt[0])
        if x.shape == (NX,) and np.all(np.isfinite(x)):
            mod = get_model()
            vs.append(float(mod.voltage(x, u_last, self.pv)))
            t_land = horizon + landing_time_s(x, self.cfg)
            vs.append(float(_landing_voltage()(x, self.pv, self.u_trim[:2], self.d_eff_hover,
                                               t_land)))  # fmt: skip
        px, pu = info.get("predicted_x"), info.get("predicted_u")
        if px is not None:
            px = np.asarray(px, float)
            n_rc = px.shape[1] - 14
            if 0 <= n_rc <= NX - 14:
                n = px.shape[0]
                if pu is None:
                    pu = np.tile(u_last, (n - 1, 1))
                pu = np.asarray(pu, float)
                pu = np.vstack([pu, pu[-1:]])[:n]
                v = np.asarray(_voltage_map(n_rc, n)(px.T, pu.T, self.pv)).ravel()
                vs.extend(v.tolist())
        v = np.array(vs, float)
        return self.lowest_cell_v(v.ctypes.data, v.size)

    def limit(self, landing: bool, x: np.ndarray, info: dict,
              v_cell: Callable[[], float]) -> tuple[int, float, float]:  # fmt: skip
        """(the limit that starts hold-and-land now: ``battery_c.NONE``, ``SOC_RESERVE`` or
        ``V_MIN_CELL``, the note's predicted SOC [%] and cell voltage [V]) given whether a
        landing runs, the state ``x`` and the step's ``info``; ``v_cell()`` gives the lowest
        predicted cell voltage, called only when the decision needs it
        (``ems_battery_limits``)."""
        args = (self._ptr, landing, float(x[ISOC]), *self.plan_soc(info))
        code = self._limits(*args, math.nan, self._out_ptr)
        if code == battery_c.NEEDS_VOLTAGE:
            code = self._limits(*args, v_cell(), self._out_ptr)
        return code, self._out[0], self._out[1]

    def check(self, landing: bool, soc_now_pct: float, plan_soc: tuple[float, bool, float],
              v_ptr: int, n: int) -> tuple[int, float, float]:  # fmt: skip
        """:meth:`limit` with the ``n`` predicted pack voltages [V] at address ``v_ptr`` at hand,
        in one call (``ems_battery_check``): (limit, the note's predicted SOC [%] (nan without a
        start), the lowest predicted cell voltage [V] (:meth:`lowest_cell_v`)); ``plan_soc``:
        :meth:`plan_soc`'s numbers of the plan."""
        code = self._decide(self._ptr, landing, soc_now_pct, *plan_soc, v_ptr, n, self._out_ptr)
        return code, self._out[0] if code else math.nan, self._out[2]

    def within_limits(self, x: np.ndarray, u: np.ndarray, v_min_cell_v: float,
                      i_max_a: float) -> np.ndarray:  # fmt: skip
        """The fallback's command ``u`` with its throttle held to the battery limits
        ``v_min_cell_v`` [V], ``i_max_a`` [A] (not finite: none) at the state ``x``: at most the
        model's throttle cap there, at least ``throttle_min`` (``ems_battery_within_limits``);
        ``u`` itself when nothing is held (no limit, a non-finite or misshapen ``u`` or ``x``)."""
        u = np.asarray(u, float)
        x = np.asarray(x, float)
        if u.shape != (NU,) or x.shape != (NX,):
            return u
        self._u[:] = u
        self._x[:] = x
        if not self._within(self._ptr, self._x_ptr, self._u_ptr, v_min_cell_v, i_max_a,
                            self.throttle_min, self._u_out_ptr):  # fmt: skip
            return u
        return self._u_out.copy()
