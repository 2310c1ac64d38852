"""Cascaded PID position/attitude controller (the report's "main control"; fallback of the
supervisor).

A model-inversion cascade built on the actuator maps of :mod:`energympc.vehicle.model`:

1. Delay compensation: the measured state is predicted ``delay_s`` ahead (28 ms identified,
   report 2.2.7) with the model's RK4 step and the commands already sent but not yet applied, so
   the loops act on the state the command will meet; the integrators' estimate of the unmodelled
   acceleration (wind, model mismatch) is taken out of the prediction.
2. Position P -> velocity PI (+ reference velocity and acceleration feed-forward):
   ``v_sp = v_ref + Kp (p_ref - p)`` (speed-limited), ``a_des = a_ref + Kv (v_sp - v) + I_v``.
   Equivalent to a PID on position with zero steady-state error under constant wind or a mass
   error, and well behaved on large steps (the speed limit bounds the approach).
3. Desired thrust vector ``F = m (a_des - g)`` with a tilt limit that keeps the vertical part;
   desired attitude: body +z (down) along ``-F``, with the reference yaw.
4. Attitude (tilt-priority quaternion error, report eq. 17-19 form) -> desired body rate;
   rate PI -> angular acceleration; torque ``M = J alpha + omega x J omega``.
5. Actuators (inverse of eq. 3-5, 7, 8, 12): with ``T`` the thrust magnitude, ``T_z`` the yaw
   torque, ``s_x = sin(theta_x)``, ``w = sin(theta_y) cos(theta_x)`` eq. 5 reads
   ``M_x = -r_z T s_x - T_z w``, ``M_y = -r_z T w + T_z s_x``, ``M_z = -T_z cos(theta_x)
   cos(theta_y)``: linear in ``(s_x, w)`` for given ``T, T_z``, solved exactly (two fixed-point
   passes for the coupling with ``T`` and ``T_z``). ``T`` is the projection of ``F`` on the body
   thrust axis divided by ``cos(theta_x) cos(theta_y)`` (tilt of thrust compensated), floored so
   that the thrust-proportional gimbal torque never vanishes.

Anti-windup: integrators are clamped and frozen while the channel they feed saturates. Output is
clipped to the bounds of ``constraints.yaml``.

Bumpless transfer (supervisor hand-over, :meth:`CascadedPID.handover`): the vertical velocity
integrator is set so that the PID's collective thrust equals the thrust of the previous command
(the best estimate of the trim, e.g. under a mass error), the previous command is recorded as
in flight for the delay predictor, and the remaining difference ``u_prev - u_pid`` of the
throttle is added to the output and faded out exponentially (``handover_tau_s``). The attitude
channels (dR, dP, dFdiff) switch to the PID's feedback at once: fading in the previous
controller's last gimbal command would replay it open loop, and taken over in the middle of an
aggressive manoeuvre (a 2 m relocation under a +15 % mass error) that replay tipped the vehicle
over, where the immediate switch recovers it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from ..errors import InputError
from ..vehicle import quaternion as quat
from ..vehicle.model import (
    IDF,
    IDFDIFF,
    IP,
    IQ,
    IV,
    IW,
    NU,
    PI,
    diff_torque,
    get_model,
    hover_trim,
    param_vector,
    propulsion_commands,
    servo_for_angles,
    thrust_magnitude,
)
from ..vehicle.parameters import Constraints, Params, load_constraints, load_params
from .delay import DelayCompensator
from .reference import Reference

E3 = np.array([0.0, 0.0, 1.0])


@dataclass
class PIDGains:
    """Gains and limits of the cascade (SI units; tuned at 50 Hz with the 28 ms delay)."""

    kp_xy: float = 1.6  # position -> velocity [1/s]
    kp_z: float = 2.2
    kv_xy: float = 3.0  # velocity -> acceleration [1/s]
    kv_z: float = 4.0
    ki_xy: float = 1.2  # velocity-error integral [1/s^2]
    ki_z: float = 4.0
    i_max_xy_mps2: float = 2.5  # integrator clamps (acceleration)
    i_max_z_mps2: float = 4.0
    v_max_xy_mps: float = 1.5  # speed limit of the position loop (relative to the reference)
    v_max_z_mps: float = 1.0
    a_max_down_mps2: float = 5.0  # never command more than this downward (keeps thrust)
    tilt_max_deg: float = 30.0
    kq_xy: float = 6.0  # attitude -> rate [1/s]
    kq_z: float = 3.0
    rate_max_xy_radps: float = 3.0
    rate_max_z_radps: float = 2.0
    kw_xy: float = 22.0  # rate -> angular acceleration [1/s]
    kw_z: float = 10.0
    kwi_xy: float = 8.0  # rate-error integral [1/s^2]
    kwi_z: float = 8.0
    iw_max_radps2: float = 3.0
    thrust_min_frac: float = 0.35  # floor of T as a fraction of m g (gimbal torque ~ T)
    i_zone_xy_m: float = 0.15  # position integrators run only within these errors
    i_zone_z_m: float = 0.6
    handover_tau_s: float = 0.3  # fade of the throttle residual after a hand-over [s]

    @classmethod
    def from_dict(cls, d: dict, source: str = "pid gains") -> PIDGains:
        names = {f.name for f in fields(cls)}
        out = {}
        for k, v in d.items():
            if k not in names:
                raise InputError(f"{source}: unknown gain '{k}'; expected one of {sorted(names)}")
            try:
                fv = float(v)
            except (TypeError, ValueError):
                fv = float("nan")
            if not math.isfinite(fv) or fv < 0:
                raise InputError(f"{source}: gain '{k}': expected a finite number >= 0, got {v!r}")
            out[k] = fv
        return cls(**out)


@dataclass
class _State:
    i_v: np.ndarray = field(default_factory=lambda: np.zeros(3))  # velocity PI [m/s^2]
    i_w: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rate PI [rad/s^2]
    t_last: float | None = None
    tz_prev: float = 0.0
    bump: np.ndarray = field(default_factory=lambda: np.zeros(NU))
    t_bump: float = 0.0


class CascadedPID:
    """Cascaded PID implementing :class:`energympc.control.protocol.Controller` (``name = "pid"``).

    ``params``/``constraints``: the nominal model and bounds; ``delay_s``: input delay to
    compensate (default: the identified one; 0 disables the predictor); ``control_rate_hz``: only
    used for the first step and for the hand-over bookkeeping.

    Example::

        pid = CascadedPID(load_params(), load_constraints(), control_rate_hz=50.0)
        res = simulate(pid, SetPoint((1.0, 0.0, -1.0)), 5.0, load_params())
    """

    name = "pid"

    def __init__(
        self,
        params: Params | None = None,
        constraints: Constraints | None = None,
        gains: PIDGains | None = None,
        *,
        delay_s: float | None = None,
        control_rate_hz: float = 50.0,
        predict_delay: bool = True,
    ):
        self.params = params or load_params()
        self.constraints = constraints or load_constraints()
        self.gains = gains or PIDGains()
        self.pv = param_vector(self.params)
        self.lo = np.asarray(self.constraints.u_lower, float)
        self.hi = np.asarray(self.constraints.u_upper, float)
        self.delay_s = self.params.input_delay_s if delay_s is None else float(delay_s)
        self.period_s = 1.0 / control_rate_hz
        self.predict_delay = predict_delay and self.delay_s > 0
        self.mass = self.pv[PI["mass_kg"]]
        self.g = self.pv[PI["gravity_mps2"]]
        self.J = np.array([self.pv[PI["jxx"]], self.pv[PI["jyy"]], self.pv[PI["jzz"]]])
        self.rz = self.pv[PI["rz_m"]]
        self.u_trim = np.clip(hover_trim(self.pv), self.lo, self.hi)
        self._model = get_model()
        # the one delay predictor (energympc.control.delay): commands in flight over [t, t + delay]
        self._delay = DelayCompensator(self.params, self.delay_s)
        self._s = _State()
        self._delay.reset(self.u_trim)

    # ---------------------------------------------------------------------------------------
    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        """Zero the integrators; the input in flight is taken as the hover trim."""
        self._s = _State()
        self._delay.reset(self.u_trim)

    def handover(self, u_prev, x: np.ndarray, t: float, reference: Reference) -> np.ndarray:
        """Take over from another controller whose last command was ``u_prev`` (bumpless).

        Call it instead of :meth:`reset` at the switching instant ``t``, then call :meth:`step`
        as usual (from the same ``t`` on). The integrators are initialised so that the collective
        thrust matches ``u_prev``; the residual throttle difference decays with
        ``gains.handover_tau_s`` while the attitude channels are the PID's own feedback from the
        first step (see the module docstring). Returns the PID's first command (its throttle
        equal to ``u_prev``'s up to the bounds)."""
        u_prev = np.clip(np.asarray(u_prev, float).reshape(NU), self.lo, self.hi)
        self._xb = np.asarray(x, float)
        self._s = _State()
        # The command in flight (applied until this one arrives) is the previous controller's.
        self._delay.reset(u_prev)
        xp = self._predict(t, np.asarray(x, float))
        # Vertical integrator: choose i_v[2] so that the PID's thrust on the body axis,
        # -f . b3 with f = m (a_des - g), equals that of u_prev (T_prev cos(tx) cos(ty)).
        T_prev = float(self._thrust(u_prev[2]))
        b3 = quat.rotation_matrix(xp[IQ]) @ E3
        _, aux = self._compute(t, xp, reference, dt=0.0)
        along_pid = float(-aux["f_w"] @ b3)
        if abs(b3[2]) > 0.3:  # not for extreme attitudes, where thrust is not lift
            di = (along_pid - T_prev * aux["cxcy"]) / (self.mass * b3[2])
            lim = self.gains.i_max_z_mps2
            self._s.i_v[2] = float(np.clip(di, -lim, lim))
        xp = self._predict(t, np.asarray(x, float))  # the prediction depends on i_v
        u_new, _ = self._compute(t, xp, reference, dt=0.0)
        self._s.bump = np.zeros(NU)
        self._s.bump[2] = u_prev[2] - u_new[2]  # throttle only: see the module docstring
        self._s.t_bump = t
        self._s.t_last = t
        return np.clip(u_new + self._s.bump, self.lo, self.hi)

    # ---------------------------------------------------------------------------------------
    def step(self, t: float, x: np.ndarray, reference: Reference) -> tuple[np.ndarray, dict]:
        s = self._s
        x = np.asarray(x, float)
        dt = self.period_s if s.t_last is None else max(0.0, t - s.t_last)
        if s.t_last is not None and dt > 0:
            self.period_s = dt  # follow the actual call rate (bookkeeping of the predictor)
        xp = self._predict(t, x)
        u, aux = self._compute(t, xp, reference, dt=dt, integrate=True)
        if np.any(s.bump):
            u = u + s.bump * math.exp(-(t - s.t_bump) / max(self.gains.handover_tau_s, 1e-6))
        u = np.clip(u, self.lo, self.hi)
        s.t_last = t
        self._delay.record(t, u)
        info = {
            "status": "ok",
            "mode": self.name,
            "saturated": aux["saturated"],
            "thrust_n": aux["T"],
            "tilt_cmd_deg": aux["tilt_deg"],
        }
        return u, info

    # ---------------------------------------------------------------------------------------
    def _thrust(self, dF, dFdiff=0.0):
        """Thrust magnitude [N] of throttle dF at the current battery state (the model's)."""
        x = getattr(self, "_xb", None)
        if x is None:
            return float(thrust_magnitude(dF, self.pv))
        F, _ = self._model.wrench(x, [0.0, 0.0, dF, dFdiff], self.pv)
        return float(np.linalg.norm(np.asarray(F)))

    def _predict(self, t: float, x: np.ndarray) -> np.ndarray:
        """State at ``t + delay`` under the commands already sent (nominal model, no wind)."""
        if not self.predict_delay:
            return x
        xs = self._delay.propagate(t, x, t + self.delay_s)
        # The nominal model misses what the integrators compensate (wind drag, a mass or thrust
        # error): in steady state it would predict the acceleration i_v that reality cancels.
        # Remove it, or the prediction is biased and stalls the integrators it relies on.
        h = self.delay_s
        xs[IV] -= self._s.i_v * h
        xs[IP] -= 0.5 * self._s.i_v * h * h
        xs[IW] -= self._s.i_w * h
        return xs

    def _compute(self, t, x, reference: Reference, dt: float, integrate: bool = False):
        """One evaluation of the cascade at (predicted) state ``x`` (module docstring, steps
        2-5); updates integrators if ``integrate``. Returns (u, aux)."""
        self._xb = x  # battery state: the pack voltage scales the propulsion commands
        r0, a_ref = self._reference_at(t, reference)
        q, w = x[IQ], x[IW]
        f, e_p, e_v, limited = self._position_loop(x, r0, a_ref)
        b3d, q_des = self._attitude_setpoint(f, r0)
        w_des = self._rate_setpoint(q, q_des, r0)
        # rate PI -> torque
        e_w = w_des - w
        g = self.gains
        alpha = np.array([g.kw_xy, g.kw_xy, g.kw_z]) * e_w + self._s.i_w
        M = self.J * alpha + np.cross(w, self.J * w)
        u, T, tz, cxcy, sat = self._actuators(q, f, M)
        if integrate and dt > 0:
            self._integrate(dt, tz, e_p, e_v, e_w, sat, limited)
        aux = {
            "f_w": f,
            "T": float(T),
            "cxcy": cxcy,
            "saturated": bool(sat.any() or limited["tilt"]),
            "tilt_deg": float(math.degrees(math.acos(np.clip(b3d @ E3, -1, 1)))),
        }
        return u, aux

    def _reference_at(self, t: float, reference: Reference):
        """(reference state at the time the command acts, its acceleration by central
        differences over +-20 ms)."""
        td = t + (self.delay_s if self.predict_delay else 0.0)
        h = 0.02
        ref = reference.states(np.array([td - h, td, td + h]))
        return ref[1], (ref[2, 0:3] - ref[0, 0:3]) / (2 * h)

    def _position_loop(self, x, r0, a_ref):
        """Position P -> velocity PI -> desired thrust force f = m (a_des - g) [N, world] with
        the speed and tilt limits; returns (f, e_p, e_v, {"speed": per axis, "tilt": bool})."""
        g, s = self.gains, self._s
        p, v = x[IP], x[IV]
        e_p = r0[IP] - p
        dv = np.array([g.kp_xy * e_p[0], g.kp_xy * e_p[1], g.kp_z * e_p[2]])
        n_xy = math.hypot(dv[0], dv[1])
        speed_limited = [n_xy > g.v_max_xy_mps] * 2 + [abs(dv[2]) > g.v_max_z_mps]
        if speed_limited[0]:
            dv[:2] *= g.v_max_xy_mps / n_xy
        dv[2] = np.clip(dv[2], -g.v_max_z_mps, g.v_max_z_mps)
        e_v = r0[IV] + dv - v
        kv = np.array([g.kv_xy, g.kv_xy, g.kv_z])
        a_des = a_ref + kv * e_v + s.i_v
        a_des[2] = min(a_des[2], g.a_max_down_mps2)
        f = self.mass * (a_des - np.array([0.0, 0.0, self.g]))  # desired thrust force, world
        f_z = min(f[2], -1e-3)
        f_xy_max = -f_z * math.tan(math.radians(g.tilt_max_deg))
        f_xy = math.hypot(f[0], f[1])
        tilt_limited = f_xy > f_xy_max
        if tilt_limited:
            f[:2] *= f_xy_max / f_xy
        f[2] = f_z
        return f, e_p, e_v, {"speed": speed_limited, "tilt": tilt_limited}

    @staticmethod
    def _attitude_setpoint(f, r0):
        """Desired attitude: body z along -f, the reference's yaw; returns (b3d, q_des)."""
        b3d = -f / np.linalg.norm(f)
        yaw = math.atan2(
            2 * (r0[9] * r0[12] + r0[10] * r0[11]), 1 - 2 * (r0[11] ** 2 + r0[12] ** 2)
        )
        b1c = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        b2d = np.cross(b3d, b1c)
        b2d /= np.linalg.norm(b2d)
        b1d = np.cross(b2d, b3d)
        return b3d, _quat_from_matrix(np.column_stack([b1d, b2d, b3d]))

    def _rate_setpoint(self, q, q_des, r0):
        """Tilt-priority quaternion error -> desired body rate [rad/s] (rate-limited), plus the
        reference's body rate."""
        g = self.gains
        qe = quat.multiply(quat.conj(q), q_des)
        if qe[0] < 0:
            qe = -qe
        zd = quat.rotation_matrix(qe) @ E3  # desired body z in the current body frame
        q_red = np.array([1.0 + zd[2], -zd[1], zd[0], 0.0])
        n = np.linalg.norm(q_red)
        q_red = np.array([0.0, 1.0, 0.0, 0.0]) if n < 1e-6 else q_red / n
        q_yaw = quat.multiply(quat.conj(q_red), qe)
        yaw_err = 2.0 * math.atan2(q_yaw[3], q_yaw[0])
        yaw_err = (yaw_err + math.pi) % (2 * math.pi) - math.pi
        w_des = 2.0 * g.kq_xy * np.array([q_red[1], q_red[2], 0.0])
        n_xy = math.hypot(w_des[0], w_des[1])
        if n_xy > g.rate_max_xy_radps:
            w_des[:2] *= g.rate_max_xy_radps / n_xy
        w_des += np.clip(g.kq_z * yaw_err, -g.rate_max_z_radps, g.rate_max_z_radps) * zd
        w_des += r0[IW]  # reference body rate (yaw rate of the reference)
        return w_des

    def _actuators(self, q, f, M):
        """Inputs for force ``f`` and moment ``M`` (module docstring, step 5), clipped; returns
        (u, T, T_z, cos(tx) cos(ty), saturated per input)."""
        g, s = self.gains, self._s
        b3 = quat.rotation_matrix(q) @ E3
        T_min = g.thrust_min_frac * self.mass * self.g
        T_axis = max(float(-f @ b3), T_min)
        u_raw, T, tz, cxcy = self.invert_wrench(T_axis, M, s.tz_prev)
        u = np.clip(u_raw, self.lo, self.hi)
        sat = np.abs(u - u_raw) > 1e-9
        # The inverse maps clip to [0, 1] / [-1, 1] themselves: detect unreachable demands.
        sat[IDF] |= abs(self._thrust(u[IDF]) - T) > 1e-6 * max(1.0, T)
        sat[IDFDIFF] |= abs(self._diff_torque(u[IDFDIFF]) - tz) > 1e-6
        return u, T, tz, cxcy, sat

    def _integrate(self, dt, tz, e_p, e_v, e_w, sat, limited) -> None:
        """The velocity and rate integrators over ``dt`` [s], with anti-windup."""
        g, s = self.gains, self._s
        s.tz_prev = tz
        # Anti-windup: freeze a channel's integrator while what it feeds is saturated.
        gi = np.array([g.ki_xy, g.ki_xy, g.ki_z])
        imax = np.array([g.i_max_xy_mps2, g.i_max_xy_mps2, g.i_max_z_mps2])
        # Also while the position loop is speed-limited (large steps): the velocity error
        # is then a transient the integrator must not store (it would overshoot later).
        freeze_v = np.array([limited["tilt"] or sat[0] or sat[1]] * 2 + [sat[2]])
        freeze_v |= np.array(limited["speed"])
        # Conditional integration: the integrator learns steady forces (wind, a mass or
        # thrust error) near the reference, not the velocity errors of a large transient.
        far_xy = math.hypot(e_p[0], e_p[1]) > g.i_zone_xy_m
        freeze_v |= np.array([far_xy, far_xy, abs(e_p[2]) > g.i_zone_z_m])
        s.i_v = np.where(freeze_v, s.i_v, np.clip(s.i_v + gi * e_v * dt, -imax, imax))
        gwi = np.array([g.kwi_xy, g.kwi_xy, g.kwi_z])
        freeze_w = np.array([sat[0] or sat[1]] * 2 + [sat[3]])
        s.i_w = np.where(
            freeze_w,
            s.i_w,
            np.clip(s.i_w + gwi * e_w * dt, -g.iw_max_radps2, g.iw_max_radps2),
        )

    def invert_wrench(self, T_axis: float, M, tz_guess: float = 0.0):
        """Inputs (not clipped) giving thrust ``T_axis`` [N] along the body axis and body moment
        ``M`` [N m] under eq. 3-5, 7, 8, 12; returns (u_raw, T, T_z, cos(tx) cos(ty))."""
        T, tz = T_axis, tz_guess
        for _ in range(4):  # fixed point on the couplings through T and T_z (small angles)
            sx, wy, cxcy = self._gimbal(M, T, tz)
            tz = -M[2] / cxcy
            T = T_axis / cxcy
        sx, wy, cxcy = self._gimbal(M, T, tz)
        tx = math.asin(sx)
        ty = math.asin(np.clip(wy / math.cos(tx), -1, 1))
        dR, dP = servo_for_angles(tx, ty, self.pv)
        dF, dFdiff = propulsion_commands(T, tz, self.pv, getattr(self, "_xb", None))
        u_raw = np.array([dR, dP, dF, dFdiff])
        return u_raw, T, tz, cxcy

    def _gimbal(self, M, T, tz):
        """Solve eq. 5 for s_x = sin(theta_x), w = sin(theta_y) cos(theta_x) given T and T_z:
        [-a, -T_z; T_z, -a] [s_x, w] = [M_x, M_y] with a = r_z T (see the module docstring)."""
        a = self.rz * T
        det = a * a + tz * tz
        sx = (-a * M[0] + tz * M[1]) / det
        wy = (-tz * M[0] - a * M[1]) / det
        # Beyond what the gimbal reaches anyway: keeps the trigonometry defined; the servo
        # commands are clipped (and the anti-windup engaged) afterwards.
        sx = float(np.clip(sx, -0.5, 0.5))
        wy = float(np.clip(wy, -0.5, 0.5))
        cx = math.sqrt(1 - sx * sx)
        cxcy = cx * math.sqrt(max(1 - (wy / cx) ** 2, 0.0))
        return sx, wy, cxcy

    def _diff_torque(self, dFdiff):
        """Yaw torque [N m] of dFdiff at the current battery state (effective command)."""
        x = getattr(self, "_xb", None)
        if x is None:
            return float(diff_torque(dFdiff, self.pv))
        _, dd = self._model.effective(x, [0.0, 0.0, self.u_trim[2], dFdiff], self.pv)
        return float(diff_torque(float(dd), self.pv))


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion [w, x, y, z] of a rotation matrix (Shepperd's method)."""
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    return q / np.linalg.norm(q) * (1 if q[0] >= 0 else -1)
