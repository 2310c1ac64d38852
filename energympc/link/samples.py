"""The link's samples to and from the model's vectors, and the checks a received sample must
pass (a sample that fails them is *malformed*: one line saying which field and why).

- ``vehicle_odometry`` (:func:`odometry`, :func:`state_of`): ``position`` [m] NED,
  ``q`` [w, x, y, z] the rotation of the FRD body frame into NED (the model's quaternion: its
  body frame is FRD, thrust along -z), ``velocity`` [m/s] NED, ``angular_velocity`` [rad/s]
  in the body frame: the model's state x[IP], x[IQ], x[IV], x[IW]. The pack's entries of x are
  not on the topic: the battery estimate fills them. Malformed: a frame other than NED, a
  non-finite entry, a quaternion whose norm is off 1 by more than 1e-3.
- ``battery_status`` (:func:`battery`, :func:`reading_of`): ``timestamp`` [us] when the
  sample was taken, ``voltage_v``, ``current_a`` (positive on discharge). Malformed: not
  connected, a voltage that is not finite and positive, a current that is not finite or is
  PX4's -1 (no current sensor: the estimators need the current).
- the offboard stream (:func:`offboard`, :func:`actuators`): ``offboard_control_mode`` with
  only ``direct_actuator`` set, and the commands through :mod:`.mixer`.

Times on the link are PX4's: microseconds on the sender's monotonic clock.
"""

from __future__ import annotations

import math

import numpy as np

from ..vehicle.layout import IP, IQ, IV, IW, NX
from . import mixer
from . import px4_msgs as P

Q_NORM_TOL = 1e-3


def now_us(t_mono_s: float) -> int:
    """A monotonic time [s] as the link's timestamp [us]."""
    return int(round(t_mono_s * 1e6))


def odometry(x, t_us: int):
    """The ``vehicle_odometry`` sample of state ``x`` sampled at ``t_us``."""
    nan3 = [math.nan] * 3
    return P.zero_sample(
        "VehicleOdometry", timestamp=t_us, timestamp_sample=t_us, pose_frame=1,
        position=[float(v) for v in x[IP]], q=[float(v) for v in x[IQ]], velocity_frame=1,
        velocity=[float(v) for v in x[IV]], angular_velocity=[float(v) for v in x[IW]],
        position_variance=nan3, orientation_variance=nan3, velocity_variance=nan3,
        quality=100,
    )  # fmt: skip


def state_of(s) -> tuple[np.ndarray | None, str]:
    """(the state x of odometry sample ``s``, the pack's entries NaN; "") or (None, what is
    malformed). The quaternion is renormalised (float32 on the wire)."""
    if s.pose_frame != 1 or s.velocity_frame != 1:
        return None, (f"pose_frame {s.pose_frame}, velocity_frame {s.velocity_frame}: expected "
                      "1 (NED) for both")  # fmt: skip
    x = np.full(NX, np.nan)
    for sl, name in ((IP, "position"), (IQ, "q"), (IV, "velocity"), (IW, "angular_velocity")):
        v = np.asarray(getattr(s, name), float)
        if v.shape != (sl.stop - sl.start,) or not np.isfinite(v).all():
            return None, f"field '{name}' = {list(v)}: expected finite values"
        x[sl] = v
    norm = float(np.linalg.norm(x[IQ]))
    if abs(norm - 1.0) > Q_NORM_TOL:
        return None, f"field 'q' has norm {norm:.6g}: expected a unit quaternion [w, x, y, z]"
    x[IQ] /= norm
    return x, ""


def battery(t_us: int, voltage_v: float, current_a: float, discharged_mah: float,
            cells: int, capacity_mah: float):  # fmt: skip
    """The ``battery_status`` sample of one power-module reading taken at ``t_us``; what the
    power module does not measure is PX4's "unknown" (-1, NaN or 0)."""
    return P.zero_sample(
        "BatteryStatus", timestamp=t_us, connected=True, voltage_v=voltage_v,
        voltage_filtered_v=voltage_v, current_a=current_a, current_filtered_a=current_a,
        current_average_a=-1.0, discharged_mah=discharged_mah, remaining=-1.0, scale=-1.0,
        time_remaining_s=math.nan, temperature=math.nan, cell_count=cells, id=1,
        capacity=int(min(round(capacity_mah), 65535)), average_power=math.nan,
        available_energy=math.nan, full_charge_capacity_wh=math.nan,
        remaining_capacity_wh=math.nan, design_capacity=math.nan, nominal_voltage=math.nan,
    )  # fmt: skip


def reading_of(s) -> tuple[tuple[int, float, float] | None, str]:
    """((timestamp [us], voltage_v, current_a), "") of a battery sample, or (None, what is
    malformed)."""
    v, i = float(s.voltage_v), float(s.current_a)
    if not s.connected:
        return None, "field 'connected' is false: expected a connected battery"
    if not (math.isfinite(v) and v > 0):
        return None, f"field 'voltage_v' = {v!r}: expected a finite voltage > 0 V"
    if not math.isfinite(i) or i == -1.0:
        return None, (f"field 'current_a' = {i!r}: expected a measured current (PX4 sends -1 "
                      "without a current sensor)")  # fmt: skip
    return (int(s.timestamp), v, i), ""


def offboard(t_us: int):
    """The offboard heartbeat for direct actuator control."""
    return P.zero_sample("OffboardControlMode", timestamp=t_us, direct_actuator=True)


def actuators(u, t_us: int, t_sample_us: int):
    """(``actuator_servos``, ``actuator_motors``) samples of the command ``u``, computed from
    the measurement taken at ``t_sample_us``."""
    servos, motors = mixer.to_actuators(u)
    return (P.zero_sample("ActuatorServos", timestamp=t_us, timestamp_sample=t_sample_us,
                          control=[float(v) for v in servos]),
            P.zero_sample("ActuatorMotors", timestamp=t_us, timestamp_sample=t_sample_us,
                          control=[float(v) for v in motors]))  # fmt: skip


def direct_actuator(s) -> bool:
    """An offboard heartbeat asking for direct actuator control (and nothing else)."""
    others = (s.position, s.velocity, s.acceleration, s.attitude, s.body_rate,
              s.thrust_and_torque)  # fmt: skip
    return bool(s.direct_actuator) and not any(others)
