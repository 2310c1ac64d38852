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

The cascade, its anti-windup and the hand-over are ``ems_pid.c`` (:mod:`energympc.solvers.pid_c`),
the code the exported C project flies; this class keeps what is not the PID's own: the delay
prediction (:class:`energympc.control.delay.DelayCompensator`, the commands in flight) and the
reference (a :class:`~.reference.Reference`, evaluated at the time the command acts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from types import SimpleNamespace

import numpy as np

from ..errors import InputError
from ..solvers.pid_c import PidC
from ..vehicle.model import NU, PI, hover_trim, param_vector
from ..vehicle.parameters import Constraints, Params, load_constraints, load_params
from .delay import DelayCompensator
from .reference import Reference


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

    def vector(self) -> list[float]:
        """The gains in the order of their fields: the C's gains vector (the EMS_PID_G_*
        indices of energympc_pid_dims.h, generated from the fields' names)."""
        g = self
        return [g.kp_xy, g.kp_z, g.kv_xy, g.kv_z, g.ki_xy, g.ki_z, g.i_max_xy_mps2, g.i_max_z_mps2,
                g.v_max_xy_mps, g.v_max_z_mps, g.a_max_down_mps2, g.tilt_max_deg, g.kq_xy, g.kq_z,
                g.rate_max_xy_radps, g.rate_max_z_radps, g.kw_xy, g.kw_z, g.kwi_xy, g.kwi_z,
                g.iw_max_radps2, g.thrust_min_frac, g.i_zone_xy_m, g.i_zone_z_m,
                g.handover_tau_s]  # fmt: skip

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
        self.predict_delay = predict_delay and self.delay_s > 0
        self.mass = self.pv[PI["mass_kg"]]
        self.g = self.pv[PI["gravity_mps2"]]
        self.J = np.array([self.pv[PI["jxx"]], self.pv[PI["jyy"]], self.pv[PI["jzz"]]])
        self.u_trim = np.clip(hover_trim(self.pv), self.lo, self.hi)
        # the one delay predictor (energympc.control.delay): commands in flight over [t, t + delay]
        self._delay = DelayCompensator(self.params, self.delay_s)
        self._c = PidC(self.gains, self.pv, self.lo, self.hi, self.u_trim, self.delay_s,
                       self.predict_delay, 1.0 / control_rate_hz)  # fmt: skip
        c = self._c
        # the step's call, looked up once (the pointers of its buffers after the time)
        self._step_c = c.lib.ems_pid_step
        self._step_args = (c.p["xs"], c.p["ref"], c.p["a_ref"], c.p["u"], c.p["info"])
        self._delay.reset(self.u_trim)

    @property
    def period_s(self) -> float:
        """The call period [s]: 1 / control_rate_hz, then the measured one."""
        c = self._c
        c.lib.ems_pid_binding_state(c.ptr, c.p["state"])
        return float(c.state[6])

    @property
    def _s(self) -> SimpleNamespace:
        """The integrators: i_v (velocity PI) [m/s^2], i_w (rate PI) [rad/s^2] (copies)."""
        c = self._c
        c.lib.ems_pid_binding_state(c.ptr, c.p["state"])
        return SimpleNamespace(i_v=c.state[0:3].copy(), i_w=c.state[3:6].copy())

    # ---------------------------------------------------------------------------------------
    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        """Zero the integrators; the input in flight is taken as the hover trim."""
        self._c.lib.ems_pid_reset(self._c.ptr)
        self._delay.reset(self.u_trim)

    def handover(self, u_prev, x: np.ndarray, t: float, reference: Reference) -> np.ndarray:
        """Take over from another controller whose last command was ``u_prev`` (bumpless).

        Call it instead of :meth:`reset` at the switching instant ``t``, then call :meth:`step`
        as usual (from the same ``t`` on). The integrators are initialised so that the collective
        thrust matches ``u_prev``; the residual throttle difference decays with
        ``gains.handover_tau_s`` while the attitude channels are the PID's own feedback from the
        first step (see the module docstring). Returns the PID's first command (its throttle
        equal to ``u_prev``'s up to the bounds)."""
        c = self._c
        p = c.p
        c.u_prev[:] = np.asarray(u_prev, float).reshape(NU)
        c.lib.ems_pid_handover_begin(c.ptr, p["u_prev"], p["u_prev"])  # within the bounds
        # The command in flight (applied until this one arrives) is the previous controller's.
        self._delay.reset(c.u_prev)
        c.x[:] = x
        c.xs[:] = self._predicted(t, c.x)
        self._reference_at(t, reference)
        c.lib.ems_pid_handover(c.ptr, t, p["u_prev"], p["x"], p["xs"], p["ref"], p["a_ref"],
                               p["u"])  # fmt: skip
        return c.u.copy()

    # ---------------------------------------------------------------------------------------
    def step(self, t: float, x: np.ndarray, reference: Reference) -> tuple[np.ndarray, dict]:
        c = self._c
        c.xs[:] = self._predicted(t, np.asarray(x, float))
        self._reference_at(t, reference)
        self._step_c(c.ptr, t, *self._step_args)
        u = c.u.copy()
        self._delay.record(t, u)
        info = c.info
        return u, {
            "status": "ok",
            "mode": self.name,
            "saturated": bool(info.saturated),
            "thrust_n": info.thrust_n,
            "tilt_cmd_deg": info.tilt_cmd_deg,
        }

    # ---------------------------------------------------------------------------------------
    def _predicted(self, t: float, x: np.ndarray) -> np.ndarray:
        """State at ``t + delay`` under the commands already sent (nominal model, no wind); the
        C takes the integrators' share out of it (module docstring, step 1)."""
        if not self.predict_delay:
            return x
        return self._delay.propagate(t, x, t + self.delay_s)

    def _reference_at(self, t: float, reference: Reference) -> None:
        """The reference state at the time the command acts and its acceleration by central
        differences over +-20 ms, into the C call's buffers."""
        td = t + (self.delay_s if self.predict_delay else 0.0)
        h = 0.02
        ref = reference.states(np.array([td - h, td, td + h]))
        self._c.ref[:] = ref[1, :13]
        self._c.a_ref[:] = (ref[2, 0:3] - ref[0, 0:3]) / (2 * h)

    def invert_wrench(self, T_axis: float, M, tz_guess: float = 0.0):
        """Inputs (not clipped) giving thrust ``T_axis`` [N] along the body axis and body moment
        ``M`` [N m] under eq. 3-5, 7, 8, 12; returns (u_raw, T, T_z, cos(tx) cos(ty))."""
        c = self._c
        m = np.ascontiguousarray(M, float).reshape(3)
        u_raw, out = np.zeros(NU), np.zeros(3)
        c.lib.ems_pid_invert_wrench(c.ptr, float(T_axis), m.ctypes.data, float(tz_guess),
                                    u_raw.ctypes.data, out.ctypes.data)  # fmt: skip
        return u_raw, float(out[0]), float(out[1]), float(out[2])
