"""Numeric quaternion helpers ([qw, qx, qy, qz], body-to-world), for references and metrics.

Euler angles follow the report (roll about x, pitch about y, yaw about z) in the aerospace ZYX
sequence: q = q_z(yaw) o q_y(pitch) o q_x(roll).
"""

from __future__ import annotations

import numpy as np

from .model import quat_mul
from .model import rotation_matrix as _rotation_matrix


def from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion from roll, pitch, yaw [rad] (ZYX)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def to_euler(q) -> np.ndarray:
    """(roll, pitch, yaw) [rad] of quaternion(s) ``q`` (..., 4)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def multiply(a, b) -> np.ndarray:
    """Hamilton product a o b (the model's :func:`energympc.vehicle.model.quat_mul`)."""
    return quat_mul(np.asarray(a, float), np.asarray(b, float))


def rotation_matrix(q) -> np.ndarray:
    """Body-to-world rotation matrix of a unit quaternion (the model's own)."""
    return _rotation_matrix(np.asarray(q, float))


def tilt_rad(q) -> np.ndarray:
    """Angle [rad] between the body z axis and the world down axis, for quaternion(s) (..., 4)."""
    q = np.asarray(q, dtype=float)
    x, y = q[..., 1], q[..., 2]
    return np.arccos(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0))


def angle_error_rad(q, q_ref) -> np.ndarray:
    """Rotation angle [rad] between attitude(s) ``q`` and ``q_ref`` (..., 4)."""
    q = np.asarray(q, dtype=float)
    q_ref = np.asarray(q_ref, dtype=float)
    dot = np.abs(np.sum(q * q_ref, axis=-1))
    return 2 * np.arccos(np.clip(dot, -1.0, 1.0))
