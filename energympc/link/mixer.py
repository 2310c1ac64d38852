"""The model's four inputs on PX4's actuator outputs, written once (both ends of the link use
it: ``energympc fly`` to publish, ``energympc sitl`` to apply).

The model's inputs ``u = [dR, dP, dF, dFdiff]`` (report eq. 2; bounds in constraints.yaml) are
normalised commands: the gimbal servos ``dR``, ``dP`` in [-1, 1] (their angles follow from the
identified gimbal calibration, eq. 12), the throttle ``dF`` in [0, 1] and the differential
throttle ``dFdiff`` in [-1, 1], which speeds one rotor of the coaxial pair up and the other down
(the yaw torque of eq. 8). On PX4's outputs (``actuator_servos.control`` in [-1, 1],
``actuator_motors.control`` in [0, 1] for motors that do not reverse):

    servo[0] = dR,  servo[1] = dP                          (the gimbal's roll and pitch servos)
    motor[0] = dF + dFdiff / 2,  motor[1] = dF - dFdiff / 2   (upper and lower rotor)

and back: dF = (motor[0] + motor[1]) / 2 (the mean motor output, the throttle a flight log's
reader takes, :mod:`energympc.io.battery_log`), dFdiff = motor[0] - motor[1].

Both motors stay in [0, 1] when |dFdiff| <= 2 min(dF, 1 - dF). Outside that set the mixer
keeps the throttle (the thrust holds the vehicle up) and gives up differential, as PX4's
multicopter mixer desaturates yaw first: dFdiff is clipped to +-2 min(dF, 1 - dF). So
``to_inputs(to_actuators(u)) == u`` on that set and the clipped command outside it; every
output is within its range. The remaining servo and motor channels are NaN (disarmed, unused).
A NaN motor (PX4: stopped) reads as 0.
"""

from __future__ import annotations

import numpy as np

from ..vehicle.layout import IDF, IDFDIFF, IDP, IDR, NU

N_SERVOS, N_MOTORS = 8, 12  # the control arrays of px4_msgs ActuatorServos / ActuatorMotors
UPPER, LOWER = 0, 1  # the motor channels of the upper and lower rotor


def feasible(u) -> np.ndarray:
    """``u`` (clipped to the inputs' normalised ranges) with dFdiff within +-2 min(dF, 1 - dF):
    the command the outputs can carry (module docstring)."""
    u = np.array(u, float).reshape(NU)
    u[IDR], u[IDP] = np.clip(u[IDR], -1.0, 1.0), np.clip(u[IDP], -1.0, 1.0)
    u[IDF] = np.clip(u[IDF], 0.0, 1.0)
    room = 2.0 * min(u[IDF], 1.0 - u[IDF])
    u[IDFDIFF] = np.clip(u[IDFDIFF], -room, room)
    return u


def to_actuators(u) -> tuple[np.ndarray, np.ndarray]:
    """(servos [8] in [-1, 1], motors [12] in [0, 1]) of the inputs ``u`` (module docstring);
    a non-finite ``u`` is refused (the supervisor never sends one)."""
    u = np.asarray(u, float).reshape(NU)
    if not np.isfinite(u).all():
        raise ValueError(f"mixer: a finite command [dR, dP, dF, dFdiff] expected, got {u}")
    u = feasible(u)
    servos = np.full(N_SERVOS, np.nan)
    servos[0], servos[1] = u[IDR], u[IDP]
    motors = np.full(N_MOTORS, np.nan)
    half = 0.5 * u[IDFDIFF]
    # the rounding of dF +- dFdiff/2 may step past the range by one ulp
    motors[UPPER] = min(max(u[IDF] + half, 0.0), 1.0)
    motors[LOWER] = min(max(u[IDF] - half, 0.0), 1.0)
    return servos, motors


def to_inputs(servos, motors) -> np.ndarray:
    """The inputs ``u`` of the actuator outputs (the inverse of :func:`to_actuators`): servo and
    motor values clipped to their ranges, a NaN motor read as stopped (0), a NaN servo as
    centred (0)."""
    s = np.nan_to_num(np.asarray(servos, float)[:2], nan=0.0)
    m = np.nan_to_num(np.asarray(motors, float)[:2], nan=0.0)
    s, m = np.clip(s, -1.0, 1.0), np.clip(m, 0.0, 1.0)
    u = np.empty(NU)
    u[IDR], u[IDP] = s[0], s[1]
    u[IDF] = 0.5 * (m[UPPER] + m[LOWER])
    u[IDFDIFF] = m[UPPER] - m[LOWER]
    return u
