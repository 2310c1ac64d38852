"""References: what the controllers track, as a function of time.

A reference gives the 13 tracked states ``[v_w, omega_b, p_w, q]`` at any time (report 3:
``x_ref(t)``), vectorised over a time grid so that the NMPC can sample its whole horizon at once.
Times beyond the end hold the last value (at rest), times before 0 hold the first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

from . import quaternion as quat
from .errors import InputError

NREF = 13


class Reference:
    """Base class: override :meth:`states`."""

    def states(self, t) -> np.ndarray:
        """Reference states (len(t), 13) at times ``t`` [s]."""
        raise NotImplementedError

    def state(self, t: float) -> np.ndarray:
        return self.states(np.atleast_1d(float(t)))[0]

    def position(self, t: float) -> np.ndarray:
        return self.state(t)[6:9]

    def yaw(self, t: float) -> float:
        return float(quat.to_euler(self.state(t)[9:13])[2])


def _upright_quat(yaw):
    yaw = np.atleast_1d(np.asarray(yaw, dtype=float))
    return np.stack(
        [np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=-1
    )


@dataclass
class SetPoint(Reference):
    """Constant position [m, NED] and yaw [rad], at rest, upright."""

    position_m: tuple = (0.0, 0.0, -1.0)
    yaw_rad: float = 0.0

    def states(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((t.size, NREF))
        out[:, 6:9] = np.asarray(self.position_m, dtype=float)
        out[:, 9:13] = _upright_quat(self.yaw_rad)
        return out


class TimeSeries(Reference):
    """Position [m] and yaw [rad] samples at times ``t`` [s], shape-preserving (PCHIP) in between;
    velocity and yaw rate are the exact derivatives of the interpolant."""

    def __init__(self, t, position_m, yaw_rad=None, source: str = "<reference>"):
        t = np.asarray(t, dtype=float)
        pos = np.asarray(position_m, dtype=float)
        yaw = np.zeros_like(t) if yaw_rad is None else np.asarray(yaw_rad, dtype=float)
        if t.ndim != 1 or t.size < 2:
            raise InputError(f"{source}: column 't': expected at least 2 time samples")
        if pos.shape != (t.size, 3) or yaw.shape != t.shape:
            raise InputError(
                f"{source}: expected position (n, 3) and yaw (n,) for n={t.size} times"
            )
        for name, arr in (("t", t), ("position", pos), ("yaw", yaw)):
            if not np.all(np.isfinite(arr)):
                raise InputError(f"{source}: column '{name}': non-finite value")
        if np.any(np.diff(t) <= 0):
            raise InputError(f"{source}: column 't': times must be strictly increasing")
        if np.any(pos[:, 2] > 0):
            raise InputError(f"{source}: column 'z': reference below ground (NED z must be <= 0)")
        self.t0, self.t1 = float(t[0]), float(t[-1])
        self._p = PchipInterpolator(t, pos, axis=0)
        self._yaw = PchipInterpolator(t, np.unwrap(yaw))
        self._v = self._p.derivative()
        self._r = self._yaw.derivative()

    def states(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        tc = np.clip(t, self.t0, self.t1)
        moving = (t >= self.t0) & (t <= self.t1)
        out = np.zeros((t.size, NREF))
        out[:, 0:3] = self._v(tc) * moving[:, None]
        out[:, 5] = self._r(tc) * moving
        out[:, 6:9] = self._p(tc)
        out[:, 9:13] = _upright_quat(self._yaw(tc))
        return out
