"""The supervisor's numeric work of one control period in two compiled calls (issue 11 asks
for <= 0.1 ms of the supervisor's own work a step; see ``energympc bench``).

A Python call of a CasADi function costs ~50 us; the supervisor made some ten a period. Here
the same equations (the model's ``step`` and ``voltage``, the landing prediction of
:mod:`.checks`, the attitude measures of :mod:`energympc.vehicle.quaternion` term for term) are
merged into two functions, each called once a period
through :class:`energympc.solvers.fastcall.FastFunction` (ctypes on preallocated buffers):

- before the primary's step, :func:`pre_function`: the delay-compensated state x_hat(t + d)
  the primary solves from, and the state it passes at the next measurement time t + T (kept
  for the next period); the estimate check's distances of the measurement (position,
  velocity, attitude angle) from the state the previous period's call kept for now (or, when
  there is none, from a one-period prediction from the last accepted state);
- after it, :func:`post_function`: the plan's highest NED z and largest tilt (the envelope
  check), and the loaded pack voltages of the battery check (present state under the last
  command, end of a landing started one horizon from now, every node of the plan), decided on
  in C by one more call (``ems_battery_check``, :mod:`energympc.solvers.battery_c`).

Two calls, not one: the plan is the primary's answer to x_hat. The delay prediction reads the
last commands from a ring the input history keeps in the call's own buffers
(:class:`energympc.control.delay.Ring`) and makes its sub-steps itself
(:func:`energympc.control.delay.ring_substeps`, padded with dt = 0): nothing is copied per period
but the measurement and three times. A ring that does not reach back to t, an interval that needs
more sub-steps, a plan of another shape or a non-finite estimate take the general path of the
checks (same numbers, slower). The config's numbers are read when the calls are built.
Compiled without FMA contraction (:data:`energympc.solvers.fastcall.FLAGS`), the calls give the
CasADi virtual machine's numbers bit for bit: the supervised flights (benchmark case, low SOC
landings, injected faults) are the same as with the per-part CasADi calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from types import SimpleNamespace

import casadi as ca
import numpy as np

from ..control.delay import (
    _EPS_S,
    DelayCompensator,
    propagate_expr,
    propagate_states,
    ring_substeps,
)
from ..solvers import battery_c
from ..solvers.fastcall import FastFunction
from ..vehicle.model import IP, IQ, ISOC, IV, NP, NU, NX, NX_BASE, get_model
from .checks import BatteryCheck, landing_voltage_expr
from .config import SupervisorConfig
from .shaping import landing_time_s

# Sub-steps of the compiled jump check (when there is no kept state to compare with). One
# period takes a sub-step a piece between command switches (more when a piece is longer than
# the compensator's max_step_s).
PRE_SEGMENTS = 6
# Commands in the ring the compiled delay prediction reads: the one in force at t and those
# taking effect in (t, t + d], one a period (two when a command was late), and a spare.
RING = 4


def _unit_quaternion(x):
    """x with its quaternion normalised (as
    :meth:`energympc.control.delay.DelayCompensator.propagate`)."""
    q = x[IQ]
    return ca.vertcat(x[: IQ.start], q / ca.norm_2(q), x[IQ.stop :])


def jump_distances(x_meas, x_pred):
    """(|p_meas - p_pred| [m], |v_meas - v_pred| [m/s], rotation angle between the attitudes
    [rad]: 2 acos |q_meas . q_pred|, as :func:`energympc.vehicle.quaternion.angle_error_rad`)."""
    dot = ca.fabs(ca.dot(x_meas[IQ], x_pred[IQ]))
    return ca.vertcat(
        ca.norm_2(x_meas[IP] - x_pred[IP]),
        ca.norm_2(x_meas[IV] - x_pred[IV]),
        2 * ca.acos(ca.fmin(dot, 1.0)),
    )


@lru_cache(maxsize=8)
def plan_envelope(nx: int, n: int) -> ca.Function:
    """X (nx, n) -> (highest NED z [m], largest tilt [rad]) over the nodes (columns) of a plan;
    the tilt is the angle between the body z axis and down, acos(1 - 2 (qx^2 + qy^2)), as
    :func:`energympc.vehicle.quaternion.tilt_rad`."""
    X = ca.SX.sym("X", nx, n)
    c = 1 - 2 * (X[10, :] ** 2 + X[11, :] ** 2)
    tilts = ca.acos(ca.fmin(ca.fmax(c, -1.0), 1.0))
    return ca.Function("sup_envelope", [X], [ca.mmax(X[8, :]), ca.mmax(tilts)])


@lru_cache(maxsize=4)
def pre_function(ring: int = RING, per_piece: int = 3, segments: int = PRE_SEGMENTS) -> ca.Function:
    """(x_meas, x_last, U_check (4, K), DT_check (1, K), ring_t, ring_u, times, h, p) ->

    - x_pred: the state at the measurement's time from x_last (normalised; all DT_check = 0
      when x_last is that state already: the previous call's x_next);
    - x_hat: the state at times[1] = t + d from x_meas at times[0] = t under the commands of
      the history's ring (ring_t, ring_u: :meth:`energympc.control.delay.InputHistory.track`), in
      the sub-steps of :func:`energympc.control.delay.ring_substeps` of at most h (its quaternion
      normalised by the caller, with numpy as
      :meth:`energympc.control.delay.DelayCompensator.propagate`: the same bits);
    - x_next: the state of that prediction at times[2] (the next period's measurement time;
      not normalised);
    - jump: :func:`jump_distances` of x_meas from x_pred;
    - fits: 0 when the sub-steps of a piece did not fit (x_hat, x_next unusable)."""
    x_meas, x_last, p = ca.MX.sym("x_meas", NX), ca.MX.sym("x_last", NX), ca.MX.sym("p", NP)
    Uc, DTc = ca.MX.sym("U_check", NU, segments), ca.MX.sym("DT_check", 1, segments)
    ring_t, ring_u = ca.MX.sym("ring_t", ring + 1), ca.MX.sym("ring_u", NU, ring)
    times, h = ca.MX.sym("times", 3), ca.MX.sym("h")
    x_pred = _unit_quaternion(propagate_expr(x_last, Uc, DTc, p))
    Ud, DTd, before, fits = ring_substeps(ring, per_piece)(ring_t, ring_u, times, h)
    xs = propagate_states(x_meas, Ud, DTd, p)
    x_next = xs[0]
    for k in range(1, len(xs)):  # if_else: the numbers of a later sub-step are not read
        x_next = ca.if_else(before[k - 1], xs[k], x_next)
    return ca.Function(f"sup_pre_{ring}_{per_piece}_{segments}",
                       [x_meas, x_last, Uc, DTc, ring_t, ring_u, times, h, p],
                       [x_pred, xs[-1], x_next, jump_distances(x_meas, x_pred), fits],
                       ["x_meas", "x_last", "U_check", "DT_check", "ring_t", "ring_u", "times",
                        "h", "p"], ["x_pred", "x_hat", "x_next", "jump", "fits"])  # fmt: skip


@lru_cache(maxsize=8)
def post_function(n_rc: int, n: int) -> ca.Function:
    """(x, u_last, X (14 + n_rc, n), U (4, n), u (4), u_lo, u_hi, p, us (2), de, horizon,
    land (3)) ->

    - v: pack terminal voltages [V] of x under u_last, of the landing prediction
      (:func:`.checks.landing_voltage_expr`, a landing from x started one horizon [s] from
      now: :func:`.shaping.landing_time_s` with land = the config's land_hold_s, flare_m,
      land_descent_mps) and of the n plan nodes under their inputs;
    - out: z_max [m], tilt_max [rad] of X (:func:`plan_envelope`); 1 if every entry of X is
      finite (else 0); 1 if u is finite; 1 if u is outside [u_lo, u_hi].
    """
    x, u_last, p = ca.MX.sym("x", NX), ca.MX.sym("u_last", NU), ca.MX.sym("p", NP)
    X, U = ca.MX.sym("X", NX_BASE + n_rc, n), ca.MX.sym("U", NU, n)
    u, lo, hi = ca.MX.sym("u", NU), ca.MX.sym("u_lo", NU), ca.MX.sym("u_hi", NU)
    us, de, horizon = ca.MX.sym("us", 2), ca.MX.sym("de"), ca.MX.sym("horizon")
    land = ca.MX.sym("land", 3)  # the config's land_hold_s, flare_m, land_descent_mps
    cfg = SimpleNamespace(land_hold_s=land[0], flare_m=land[1], land_descent_mps=land[2])
    T = horizon + landing_time_s(x, cfg)
    v = ca.vertcat(get_model().voltage(x, u_last, p), landing_voltage_expr(x, p, us, de, T),
                   get_model(n_rc).voltage.map(n)(X, U, p).T)  # fmt: skip
    z_max, tilt_max = plan_envelope(NX_BASE + n_rc, n)(X)
    out = ca.vertcat(z_max, tilt_max, _all_finite(X), _all_finite(u),
                     ca.mmax(ca.vertcat(u < lo, u > hi)))  # fmt: skip
    return ca.Function(f"sup_post_{n_rc}_{n}",
                       [x, u_last, X, U, u, lo, hi, p, us, de, horizon, land], [v, out],
                       ["x", "u_last", "X", "U", "u", "u_lo", "u_hi", "p", "us", "de", "horizon",
                        "land"], ["v", "out"])  # fmt: skip


def _all_finite(A):
    """1 when every entry of ``A`` is finite (|a| < inf is false for inf and nan), else 0."""
    return ca.mmin(ca.fabs(ca.vec(A)) < ca.inf)


@dataclass(slots=True)
class PlanNumbers:
    """What the post call says of one step of the primary: its plan's highest NED z [m],
    largest tilt [rad], whether the plan is finite, the lowest predicted loaded cell voltage [V]
    (:meth:`.checks.BatteryCheck.cell_voltage_v`); whether its command is finite and outside
    the bounds (+ ``bound_tol``) (None: command not checked here); the battery limit that starts
    hold-and-land now (``battery_c.*``, :meth:`.checks.BatteryCheck.check`) and the note's
    predicted SOC [%]."""

    z_max_m: float
    tilt_max_rad: float
    plan_finite: bool
    v_cell_min_v: float
    u_finite: bool | None = None
    u_outside: bool | None = None
    limit: int = battery_c.NONE
    soc_predicted_pct: float = math.nan


class StepKernels:
    """The two compiled calls of one period, on the supervisor's delay compensator ``comp`` and
    battery check ``battery``; ``compiled=False`` calls the same CasADi functions instead (also
    the fallback without a compiler)."""

    def __init__(self, cfg: SupervisorConfig, comp: DelayCompensator, battery: BatteryCheck,
                 lo: np.ndarray, hi: np.ndarray, compiled: bool | None = None):  # fmt: skip
        self.cfg, self.comp, self.battery, self.compiled = cfg, comp, battery, compiled
        self.lo_tol, self.hi_tol = lo - cfg.bound_tol, hi + cfg.bound_tol  # as PrimaryCheck
        # sub-steps of a piece of the delay prediction (it is at most d long)
        per_piece = max(1, math.ceil(comp.delay_s / comp.max_step_s - 1e-9))
        self.pre = fc = FastFunction(pre_function(RING, per_piece), compiled)
        fc.arg["p"][:] = comp.pv
        fc.arg["h"][:] = comp.max_step_s
        # the buffers, looked up once (rows of U: sub-steps); the history keeps its last
        # commands in the call's ring buffers itself
        a, r = fc.arg, fc.res
        self._ring = comp.history.track(a["ring_t"], a["ring_u"].T)
        self._check = (a["U_check"].T, a["DT_check"], a["x_last"])
        self._x_meas, self._times = a["x_meas"], a["times"]
        self._jump, self._x_hat = r["jump"], r["x_hat"]
        self._x_next, self._fits = r["x_next"], r["fits"]
        self._check_filled = False  # DT_check holds sub-steps (else zeros)
        self._post: dict[tuple[int, int], tuple] = {}
        self._post_last: tuple = (-1, -1, None)

    def _post_buffers(self, n_rc: int, n: int) -> tuple:
        last = self._post_last  # the plans of a run have one shape: skip the dict
        if last[0] == n_rc and last[1] == n:
            return last[2]
        bufs = self._post.get((n_rc, n))
        if bufs is None:
            fc = FastFunction(post_function(n_rc, n), self.compiled)
            a, r, b = fc.arg, fc.res, self.battery
            a["p"][:] = b.pv
            a["us"][:] = b.u_trim[:2]
            a["de"][:] = b.d_eff_hover
            a["u_lo"][:] = self.lo_tol
            a["u_hi"][:] = self.hi_tol
            cfg = self.cfg
            a["land"][:] = (cfg.land_hold_s, cfg.flare_m, cfg.land_descent_mps)
            bufs = (fc, a["X"].T, a["U"].T, a["x"], a["u_last"], a["horizon"], a["u"],
                    (r["v"].ctypes.data, r["v"].size), r["out"])  # fmt: skip
            self._post[(n_rc, n)] = bufs
        self._post_last = (n_rc, n, bufs)
        return bufs

    def predict(self, t: float, x_meas: np.ndarray, start: tuple | None, t_hat: float | None,
                t_next: float | None = None):  # fmt: skip
        """One call for the estimate check and the delay prediction, from a finite ``x_meas``
        at ``t``: ``start`` = (t0, x0, x_pred) the check predicts from (None: no check;
        x_pred: the state at ``t`` predicted from x0 already, the ``x_next`` of the call at t0,
        or None), ``t_hat`` the time of the delay prediction (None: none), cut at ``t_next``
        (the next period's measurement time). Returns (jump distances (dp [m], dv [m/s],
        da [rad]) or None, x_hat or None, x_next: the state the delay prediction passes at
        ``t_next``, or None): None where this call could not do it (the ring of recent
        commands does not reach back to t, more sub-steps than it holds, ``t_next`` outside
        (t, t_hat]), or was not asked."""
        comp = self.comp
        check = delay = False
        if start is not None:
            U, DT, x_last = self._check
            if start[2] is not None:  # predicted by the last call: nothing to integrate
                if self._check_filled:
                    DT[:] = 0.0
                    self._check_filled = False
                x_last[:] = start[2]
                check = True
            elif comp.fill(start[0], t, U, DT):
                x_last[:] = start[1]
                check = self._check_filled = True
        nxt = False
        if t_hat is not None and t_hat > t and self._ring.covers(t):
            delay = True
            nxt = t_next is not None and t + _EPS_S < t_next <= t_hat + _EPS_S
            self._times[:] = (t, t_hat, t_next if nxt else t_hat)
        if not (check or delay):
            return None, None, None
        self._x_meas[:] = x_meas
        self.pre.call()
        x_hat = x_next = None
        if delay and self._fits[0] == 1.0:
            x_hat = self._x_hat.copy()
            q = x_hat[IQ]
            q /= math.sqrt(q.dot(q))  # np.linalg.norm(q), bit for bit, without its overhead
            if nxt:
                x_next = self._x_next.copy()
        return (self._jump.tolist() if check else None), x_hat, x_next

    def plan(self, x: np.ndarray, info: dict, u_last: np.ndarray, u=None,
             landing: bool = False) -> PlanNumbers | None:  # fmt: skip
        """One call for the envelope and battery checks of the plan in ``info`` (``predicted_x``
        (n, 14 + n_rc), ``predicted_u`` (n - 1 or more, 4) or none: ``u_last`` throughout,
        ``predicted_t``) from the finite state ``x``, and the primary's command ``u`` (when it
        has 4 entries), and one for the battery check's decision on its voltages (``landing``:
        a hold-and-land runs already); None without a plan of that form."""
        px = info.get("predicted_x")
        if px is None:
            return None
        px = np.asarray(px, float)
        if px.ndim != 2 or px.shape[0] < 1 or not 0 <= px.shape[1] - NX_BASE <= NX - NX_BASE:
            return None
        n = px.shape[0]
        pu = info.get("predicted_u")
        if pu is not None:
            pu = np.asarray(pu, float)
            if pu.ndim != 2 or pu.shape[1] != NU or pu.shape[0] < max(n - 1, 1):
                return None
        fc, X, U, xb, ub, T, uc, v, out = self._post_buffers(px.shape[1] - NX_BASE, n)
        if u is not None:
            u = np.asarray(u, float).reshape(-1)
            if u.shape == (NU,):
                uc[:] = u
            else:
                u = None
        X[...] = px
        if pu is None:
            U[...] = u_last
        elif pu.shape[0] >= n:
            U[...] = pu[:n]
        else:  # node k flies predicted_u[k]; the last node (without one) the last input
            U[:-1] = pu
            U[-1] = pu[-1]
        pt = info.get("predicted_t")
        horizon = float(pt[-1] - pt[0]) if pt is not None and len(pt) > 1 else 0.0
        xb[:] = x
        ub[:] = u_last
        T[0] = horizon
        fc.call()
        z_max, tilt_max, x_finite, u_finite, u_outside = out.tolist()
        # as BatteryCheck.soc_pct and cell_voltage_v, decided as BatteryCheck.limit
        plan_soc = (float(px[-1, ISOC]), pt is not None, horizon)
        limit, soc_pred, v_cell = self.battery.check(landing, float(x[ISOC]), plan_soc, *v)
        if u is not None:
            u_finite, u_outside = u_finite == 1.0, u_outside == 1.0
        else:
            u_finite = u_outside = None
        return PlanNumbers(z_max, tilt_max, x_finite == 1.0, v_cell, u_finite, u_outside, limit,
                           soc_pred)  # fmt: skip
