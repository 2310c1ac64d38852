"""Reference shaping of the supervisor: what the NMPC is asked to track (report 5.2).

- below-ground set points are clamped to ``min_altitude_m`` over the whole horizon (flagged
  once when the clamp starts to bite) (:class:`Clamped`);
- once a battery limit triggers, the reference becomes *hold and land*: hold ``land_hold_s``,
  descend at ``land_descent_mps`` to ``flare_m``, touch down at a quarter of that speed
  (:func:`landing_reference`);
- an offset-free integrator shifts the reference the NMPC tracks by
  ``offset += k_i (p_ref - p) T`` near a set point (:class:`Shifted`).

:class:`ReferenceShaper` keeps the state of the three over a run; it needs no controller.
"""

from __future__ import annotations

import ctypes
import math

import casadi as ca
import numpy as np

from ..control.reference import Reference
from ..errors import InputError
from ..solvers import shaping_c
from .config import SupervisorConfig

# The decisions and the numbers are ems_shaping.c's (energympc.solvers.shaping_c); this module
# keeps the references (objects evaluated at times) and the notes.


def _rows(out: np.ndarray) -> tuple[np.ndarray, int]:
    """(``out`` as C-contiguous float rows of 13, its address): ``out`` itself when it is."""
    if not (out.dtype == np.float64 and out.flags.c_contiguous and out.ndim == 2
            and out.shape[1] == shaping_c.NREF and out.flags.writeable):  # fmt: skip
        out = np.ascontiguousarray(np.reshape(out, (-1, shaping_c.NREF)), float)
    if not out.size:
        return out, 0
    # (a third of the time of out.ctypes.data)
    return out, ctypes.addressof(ctypes.c_char.from_buffer(out))


class Shifted(Reference):
    """``inner`` with positions shifted by ``offset_m`` (NED) at every time."""

    def __init__(self, inner: Reference, offset_m: np.ndarray):
        self.inner, self.offset_m = inner, np.ascontiguousarray(offset_m, float)

    def states(self, t) -> np.ndarray:
        out = self.inner.states(t)
        rows, ptr = _rows(out)
        shaping_c.functions().ems_shape_shift(self.offset_m.ctypes.data, ptr, rows.shape[0])
        if rows is not out:
            out[...] = rows.reshape(out.shape)
        return out


class Clamped(Reference):
    """``inner`` with NED z limited to ``z_limit`` (at least that high above the ground); where
    it bites, a descending vertical velocity is zeroed too (``ems_shape_clamp``)."""

    def __init__(self, inner: Reference, z_limit: float):
        self.inner, self.z_limit = inner, z_limit
        self._clamp = shaping_c.functions().ems_shape_clamp

    def states(self, t) -> np.ndarray:
        return self.clamp(self.inner.states(t))

    def clamp(self, out: np.ndarray) -> np.ndarray:
        """The inner reference's states ``out`` (n, 13) clamped, in place."""
        rows, ptr = _rows(out)
        self._clamp(self.z_limit, ptr, rows.shape[0])
        if rows is not out:
            out[...] = rows.reshape(out.shape)
        return out


def _configured(cfg: SupervisorConfig, c: shaping_c.ShaperC | None = None) -> shaping_c.ShaperC:
    """An ``ems_shaper`` (``c``, or a new one) with the numbers of ``cfg``."""
    c = c if c is not None else shaping_c.ShaperC()
    c.z_limit_m = -cfg.min_altitude_m
    c.land_hold_s, c.land_descent_mps = cfg.land_hold_s, cfg.land_descent_mps
    c.flare_m, c.touchdown_m = cfg.flare_m, cfg.touchdown_m
    c.integral_gain_per_s, c.integral_max_m = cfg.integral_gain_per_s, cfg.integral_max_m
    c.integral_zone_m, c.period_s = cfg.integral_zone_m, cfg.control_period_s
    return c


def landing_phases(height_m: float, cfg: SupervisorConfig) -> tuple[float, float, float]:
    """(flare height [m], descent time [s], flare time [s]) of a landing from ``height_m``
    above the ground: descend at ``land_descent_mps`` to the flare height, then at a quarter of
    that speed (each phase at least 0.1 s; ``ems_landing_phases``). A CasADi ``height_m`` (and
    ``cfg`` numbers) gives the same expressions (supervisor.kernels), tested against the C."""
    if isinstance(height_m, ca.SX | ca.MX):
        z = ca.fabs(height_m)
        flare = ca.fmin(cfg.flare_m, z)
        t_desc = ca.fmax((z - flare) / cfg.land_descent_mps, 0.1)
        t_flare = ca.fmax(flare / (0.25 * cfg.land_descent_mps), 0.1)
        return flare, t_desc, t_flare
    out = (ctypes.c_double * 3)()
    c = _configured(cfg)
    shaping_c.functions().ems_landing_phases(ctypes.addressof(c), float(height_m), out)
    return out[0], out[1], out[2]


def landing_time_s(x: np.ndarray, cfg: SupervisorConfig) -> float:
    """Duration [s] of a hold-and-land from state ``x`` (hold + descent + flare;
    ``ems_landing_time_s``); a CasADi ``x`` gives the expression (supervisor.kernels)."""
    if isinstance(x, ca.SX | ca.MX):
        _, t_desc, t_flare = landing_phases(x[8], cfg)
        return cfg.land_hold_s + t_desc + t_flare
    x = np.ascontiguousarray(x, float)
    c = _configured(cfg)
    return shaping_c.functions().ems_landing_time_s(ctypes.addressof(c), x.ctypes.data)


def _check_knots(c: shaping_c.ShaperC) -> None:
    """The knots' checks of :class:`~energympc.control.reference.TimeSeries` (its errors):
    finite, strictly increasing times, NED z <= 0 (a landing from below the ground, or with
    land_hold_s <= 0, raises)."""
    where = "supervisor landing"
    t, p = list(c.land_t_s), list(c.land_p_m)
    for name, vals in (("t", t), ("position", p), ("yaw", [c.land_yaw_rad])):
        if not all(map(math.isfinite, vals)):
            raise InputError(f"{where}: column '{name}': non-finite value")
    if any(b <= a for a, b in zip(t, t[1:], strict=False)):
        raise InputError(f"{where}: column 't': times must be strictly increasing")
    if any(z > 0 for z in p[2::3]):
        raise InputError(f"{where}: column 'z': reference below ground (NED z must be <= 0)")


class Landing(Reference):
    """The hold-and-land reference of the knots an ``ems_shaper`` holds (a copy of ``c``, made
    by ``ems_shaper_start_landing``), sampled by ``ems_landing_states``: positions and yaw
    shape-preserving cubic (PCHIP: monotone between the knots), velocity and yaw rate their
    derivatives; before ``t0`` the first knot, after ``t1`` the last one at rest. The numbers
    of :class:`~energympc.control.reference.TimeSeries` of the knots, bit for bit."""

    def __init__(self, c: shaping_c.ShaperC):
        _check_knots(c)
        self._c = shaping_c.ShaperC.from_buffer_copy(c)  # its own: a later landing leaves it
        self._ptr = ctypes.addressof(self._c)
        self._states = shaping_c.functions().ems_landing_states
        self.t0, self.t1 = self._c.land_t_s[0], self._c.land_t_s[shaping_c.NKNOT - 1]

    def states(self, t) -> np.ndarray:
        t = np.ascontiguousarray(t, float)
        if t.ndim != 1 or not t.flags.writeable:  # (from_buffer takes writeable buffers)
            t = np.array(t, float).reshape(-1)
        n = t.size
        out = np.empty((n, shaping_c.NREF))
        if n:  # (addresses by from_buffer: a quarter of the time of .ctypes.data)
            self._states(self._ptr, ctypes.addressof(ctypes.c_char.from_buffer(t)), n,
                         ctypes.addressof(ctypes.c_char.from_buffer(out)))  # fmt: skip
        return out


def landing_reference(t: float, x: np.ndarray, cfg: SupervisorConfig) -> Landing:
    """Hold-and-land from the position and yaw of ``x`` at time ``t`` [s]: hold, descend, flare
    to the ground directly below (the shape-preserving interpolation keeps it monotone)."""
    x = np.ascontiguousarray(x, float)
    c = _configured(cfg)
    shaping_c.functions().ems_shaper_start_landing(ctypes.addressof(c), float(t), x.ctypes.data)
    return Landing(c)


class ReferenceShaper:
    """The reference the supervisor flies, over one run: the clamped reference (or the landing
    once one started), the integrator's offset [m] and the reference notes. The state and the
    decisions are an ``ems_shaper`` (:mod:`energympc.solvers.shaping_c`); the config's numbers
    are read by :meth:`reset`."""

    def __init__(self, cfg: SupervisorConfig):
        self.cfg = cfg
        self._c = shaping_c.ShaperC()
        self._ptr = ctypes.addressof(self._c)
        lib = shaping_c.functions()  # the entry points, looked up once
        self._reset, self._safe = lib.ems_shaper_reset, lib.ems_shaper_safe
        self._start, self._touched = lib.ems_shaper_start_landing, lib.ems_shaper_touched_down
        self._integrating, self._integrate = lib.ems_shaper_integrating, lib.ems_shaper_integrate
        self._offset = np.ctypeslib.as_array(self._c.offset_m)  # a view on the C's offset
        # call buffers of a state and a reference row (a copy into them costs less than
        # looking up an array's address)
        self._x, self._r = np.zeros(shaping_c.NREF), np.zeros(shaping_c.NREF)
        self._x_ptr, self._r_ptr = self._x.ctypes.data, self._r.ctypes.data
        self.reset()

    def reset(self) -> None:
        _configured(self.cfg, self._c)
        self._reset(self._ptr)
        self.landing: Reference | None = None
        self.notes: list[dict] = []  # reference events (clamp, battery limits)
        # (t, the clamped reference of t, its states at t): the period's reference is evaluated
        # once, by safe(); integrate() reads it from here
        self._now: tuple | None = None
        self._clamped: Clamped | None = None

    @property
    def offset(self) -> np.ndarray:
        """The integrator's reference shift [m] (NED; a view on the C state)."""
        return self._offset

    @offset.setter
    def offset(self, value) -> None:
        self._offset[:] = value

    @property
    def clamped(self) -> bool:
        """The clamp bit at the last :meth:`safe` (the reference of then was below ground)."""
        return bool(self._c.clamped)

    @property
    def landing_end_s(self) -> float:
        """Time [s] the landing's reference reaches the ground (inf without a landing)."""
        return self._c.landing_end_s

    def safe(self, t: float, reference: Reference) -> Reference:
        """The landing when one runs, else ``reference`` clamped above ``min_altitude_m`` (the
        NMPC looks a horizon ahead: the whole reference is clamped, a note when it bites now)."""
        if self._c.landing:
            return self.landing
        rows = reference.states(np.array((t,)))
        z_ref = float(rows[0, 8])
        if self._safe(self._ptr, z_ref) & shaping_c.NOTE:
            self.notes.append(
                {"t_s": t, "event": "reference_below_ground_clamped", "z_ref_m": z_ref}
            )
        clamped, z_limit = self._clamped, self._c.z_limit_m
        if clamped is None or clamped.inner is not reference or clamped.z_limit != z_limit:
            clamped = self._clamped = Clamped(reference, z_limit)  # one per reference
        self._now = (t, clamped, rows)
        return clamped

    def for_primary(self, ref: Reference) -> Reference:
        """``ref`` shifted by the integrator's offset (``ref`` itself while it is zero)."""
        # (tolist: a third of the time of offset.any() on 3 entries)
        return Shifted(ref, self.offset.copy()) if self.offset.tolist() != [0.0] * 3 else ref

    def start_landing(self, t: float, x: np.ndarray, note: dict) -> Reference:
        """Switch to hold-and-land from ``x`` at ``t`` (the integrator reset); returns it."""
        x = np.ascontiguousarray(x, float)
        self._start(self._ptr, float(t), x.ctypes.data)
        self.landing = Landing(self._c)
        self.notes.append(note)
        return self.landing

    def touched_down(self, t: float, x: np.ndarray) -> bool:
        """A landing ran to its end and the vehicle is within ``touchdown_m`` of the ground."""
        self._x[:] = x[: shaping_c.NREF]
        return bool(self._touched(self._ptr, t, self._x_ptr))

    def integrate(self, t: float, x: np.ndarray, ref: Reference) -> None:
        """offset += k_i (p_ref - p) T, clamped to ``integral_max_m``, only near a set point
        (error below ``integral_zone_m``, speed below 0.5 m/s, reference speed below 0.05 m/s)
        and not during a landing: conditional integration, no windup in transients."""
        if not self._integrating(self._ptr):  # the reference need not be evaluated then
            return
        now = self._now
        # evaluated by safe() already (before the clamp, which the C applies then)
        clamp = now is not None and now[0] == t and now[1] is ref
        self._r[:] = now[2][0] if clamp else ref.states(np.atleast_1d(t))[0]
        self._x[:] = x[: shaping_c.NREF]
        self._integrate(self._ptr, self._x_ptr, self._r_ptr, clamp)
