"""References: what the controllers track, as a function of time.

A reference gives the 13 tracked states ``[v_w, omega_b, p_w, q]`` at any time (report 3:
``x_ref(t)``), vectorised over a time grid so that the NMPC can sample its whole horizon at once.
Times beyond the end hold the last value (at rest), times before 0 hold the first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import PchipInterpolator

from ..errors import InputError
from ..vehicle import quaternion as quat
from ..vehicle.layout import IP, IQ, IV

NREF = 13


class Reference:
    """Base class: override :meth:`states`."""

    def states(self, t) -> np.ndarray:
        """Reference states (len(t), 13) at times ``t`` [s]."""
        raise NotImplementedError

    def state(self, t: float) -> np.ndarray:
        return self.states(np.atleast_1d(float(t)))[0]

    def position(self, t: float) -> np.ndarray:
        return self.state(t)[IP]

    def yaw(self, t: float) -> float:
        return float(quat.to_euler(self.state(t)[IQ])[2])


def _upright_quat(yaw):
    yaw = np.atleast_1d(np.asarray(yaw, dtype=float))
    return np.stack(
        [np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=-1
    )


@dataclass
class SetPoint(Reference):
    """Constant position [m, NED] and yaw [rad], at rest, upright.

    Example::

        SetPoint((2.0, 0.0, -1.0), yaw_rad=0.0).position(3.0)   # array([2., 0., -1.])
    """

    position_m: tuple = (0.0, 0.0, -1.0)
    yaw_rad: float = 0.0
    # the one row of every time, kept with what it was made from (the controllers ask for a
    # horizon of it every control period)
    _row: tuple = field(default=(None, None), init=False, repr=False, compare=False)

    def states(self, t) -> np.ndarray:
        key = (tuple(self.position_m), self.yaw_rad)
        if self._row[0] != key:
            row = np.zeros(NREF)
            row[IP] = np.asarray(self.position_m, dtype=float)
            row[IQ] = _upright_quat(self.yaw_rad)[0]
            self._row = (key, row)
        n = t.size if isinstance(t, np.ndarray) else np.size(t)
        return self._row[1][None, :].repeat(n, axis=0)


class TimeSeries(Reference):
    """Position [m] and yaw [rad] samples at times ``t`` [s], shape-preserving (PCHIP) in between;
    velocity and yaw rate are the exact derivatives of the interpolant.

    Example::

        ref = TimeSeries([0.0, 2.0, 4.0], [[0, 0, -1], [1, 0, -1], [1, 1, -1.5]])
        ref.states([0.0, 1.0])       # (2, 13): v_w, omega_b, p_w, q at those times
    """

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
        out[:, IV] = self._v(tc) * moving[:, None]
        out[:, 5] = self._r(tc) * moving
        out[:, IP] = self._p(tc)
        out[:, IQ] = _upright_quat(self._yaw(tc))
        return out


class Trajectory(Reference):
    """A full state trajectory as the reference: times ``t_s`` [s] and states ``X`` (n, >= 13;
    the first 13 are the tracked ones, extra battery columns are ignored), linear in between
    with the quaternion renormalised; before the start it holds the first state, after the end
    the last one at rest (zero velocity and rate). For instance the open-loop energy optimum of
    :mod:`energympc.studies.optimum`, flown by the tracking NMPC (planner + tracker).

    Example::

        ref = Trajectory(opt["t_s"], opt["X"])
        ref.states([0.0, 2.5])       # (2, 13)
    """

    def __init__(self, t_s, X, source: str = "<trajectory>"):
        t = np.asarray(t_s, dtype=float)
        X = np.asarray(X, dtype=float)
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
            raise InputError(f"{source}: expected at least 2 strictly increasing times")
        if X.ndim != 2 or X.shape[0] != t.size or X.shape[1] < NREF:
            raise InputError(f"{source}: expected states of shape ({t.size}, >= 13), got "
                             f"{X.shape}")  # fmt: skip
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(X[:, :NREF]))):
            raise InputError(f"{source}: non-finite time or state")
        self.t, self.X = t, X[:, :NREF].copy()

    def states(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.empty((t.size, NREF))
        for j in range(NREF):
            out[:, j] = np.interp(t, self.t, self.X[:, j])
        out[:, IQ] /= np.linalg.norm(out[:, IQ], axis=1, keepdims=True)
        out[t > self.t[-1], 0:6] = 0.0
        return out


def read_reference_csv(path: str):
    """(:class:`TimeSeries`, last time [s]) from a CSV with columns ``t`` [s], ``x``, ``y``,
    ``z`` [m, NED: north, east, down; z <= 0 is above the ground] and ``yaw`` [rad] or
    ``yaw_deg`` [deg]. Bad cells, times that do not increase and points below the ground raise
    :class:`~energympc.errors.InputError` naming the file, column and row.

    Example::

        ref, t_end = read_reference_csv("path.csv")   # t,x,y,z,yaw / 0,0,0,-1,0 / 2,1,0,-1,0
        ref.position(1.0)                             # -> array([0.5, 0., -1.]) [m]
    """
    from ..io.csv_reader import find_column, read_raw_csv

    df = read_raw_csv(path)
    cols = {}
    for name in ("t", "x", "y", "z"):
        cols[name] = find_column(df, name, path)
    yaw_col, yaw_scale = None, 1.0
    if "yaw" in df.columns or "yaw_deg" not in df.columns:
        yaw_col = find_column(df, "yaw", path)
    else:
        yaw_col, yaw_scale = "yaw_deg", math.pi / 180.0
    cols["yaw"] = yaw_col
    vals = {}
    for key, col in cols.items():
        s = df[col].str.strip()
        num = np.full(len(s), np.nan)
        for i, cell in enumerate(s):
            try:
                num[i] = float(cell)
            except ValueError:
                raise InputError(
                    f"{path}: column '{col}' row {i + 2}: expected a number, got {cell!r}"
                ) from None
            if not math.isfinite(num[i]):
                raise InputError(f"{path}: column '{col}' row {i + 2}: expected a finite number")
        vals[key] = num
    bad = np.nonzero(vals["z"] > 0)[0]
    if bad.size:
        raise InputError(
            f"{path}: column '{cols['z']}' row {bad[0] + 2}: reference below ground "
            f"(z = {vals['z'][bad[0]]:g} m; NED z must be <= 0)"
        )
    if np.any(np.diff(vals["t"]) <= 0):
        i = int(np.nonzero(np.diff(vals["t"]) <= 0)[0][0])
        raise InputError(f"{path}: column '{cols['t']}' row {i + 3}: times must increase")
    pos = np.column_stack([vals["x"], vals["y"], vals["z"]])
    ref = TimeSeries(vals["t"], pos, vals["yaw"] * yaw_scale, source=str(path))
    return ref, float(vals["t"][-1])
