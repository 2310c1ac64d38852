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

import math

import casadi as ca
import numpy as np

from ..control.reference import Reference, TimeSeries
from ..vehicle import quaternion as quat
from ..vehicle.model import IP, IPD, IQ
from .config import SupervisorConfig


class Shifted(Reference):
    """``inner`` with positions shifted by ``offset_m`` (NED) at every time."""

    def __init__(self, inner: Reference, offset_m: np.ndarray):
        self.inner, self.offset_m = inner, offset_m

    def states(self, t) -> np.ndarray:
        out = self.inner.states(t)
        out[:, IP] += self.offset_m
        return out


class Clamped(Reference):
    """``inner`` with NED z limited to ``z_limit`` (at least that high above the ground); where
    it bites, a descending vertical velocity is zeroed too."""

    def __init__(self, inner: Reference, z_limit: float):
        self.inner, self.z_limit = inner, z_limit

    def states(self, t) -> np.ndarray:
        return self.clamp(self.inner.states(t))

    def clamp(self, out: np.ndarray) -> np.ndarray:
        """The inner reference's states ``out`` (n, 13) clamped, in place."""
        below = out[:, IPD] > self.z_limit
        if below.any():
            out[below, 8] = self.z_limit
            out[below, 2] = np.minimum(out[below, 2], 0.0)
        return out


def landing_phases(height_m: float, cfg: SupervisorConfig) -> tuple[float, float, float]:
    """(flare height [m], descent time [s], flare time [s]) of a landing from ``height_m``
    above the ground: descend at ``land_descent_mps`` to the flare height, then at a quarter of
    that speed (each phase at least 0.1 s). A CasADi ``height_m`` (and ``cfg`` numbers) gives
    the same expressions (supervisor.kernels)."""
    if isinstance(height_m, ca.SX | ca.MX):
        z, fmin, fmax = ca.fabs(height_m), ca.fmin, ca.fmax
    else:
        z, fmin, fmax = abs(float(height_m)), min, max
    flare = fmin(cfg.flare_m, z)
    t_desc = fmax((z - flare) / cfg.land_descent_mps, 0.1)
    t_flare = fmax(flare / (0.25 * cfg.land_descent_mps), 0.1)
    return flare, t_desc, t_flare


def landing_time_s(x: np.ndarray, cfg: SupervisorConfig) -> float:
    """Duration [s] of a hold-and-land from state ``x`` (hold + descent + flare)."""
    _, t_desc, t_flare = landing_phases(x[8], cfg)
    return cfg.land_hold_s + t_desc + t_flare


def landing_reference(t: float, x: np.ndarray, cfg: SupervisorConfig) -> TimeSeries:
    """Hold-and-land from the position and yaw of ``x`` at time ``t`` [s]: hold, descend, flare
    to the ground directly below (the shape-preserving interpolation keeps it monotone)."""
    p = x[IP].copy()
    yaw = float(quat.to_euler(x[IQ])[2])
    flare, t_desc, t_flare = landing_phases(p[2], cfg)
    t1 = t + cfg.land_hold_s
    ts = [t, t1, t1 + t_desc, t1 + t_desc + t_flare]
    pts = [p, p, np.array([p[0], p[1], -flare]), np.array([p[0], p[1], 0.0])]
    return TimeSeries(ts, pts, [yaw] * 4, source="supervisor landing")


class ReferenceShaper:
    """The reference the supervisor flies, over one run: the clamped reference (or the landing
    once one started), the integrator's offset [m] and the reference notes."""

    def __init__(self, cfg: SupervisorConfig):
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self.landing: Reference | None = None
        self.landing_end_s = math.inf
        self.clamped = False
        self.offset = np.zeros(3)  # reference shift [m] of the offset-free integrator
        self.notes: list[dict] = []  # reference events (clamp, battery limits)
        # (t, the clamped reference of t, its states at t): the period's reference is evaluated
        # once, by safe(); integrate() reads it from here
        self._now: tuple | None = None
        self._clamped: Clamped | None = None

    def safe(self, t: float, reference: Reference) -> Reference:
        """The landing when one runs, else ``reference`` clamped above ``min_altitude_m`` (the
        NMPC looks a horizon ahead: the whole reference is clamped, a note when it bites now)."""
        if self.landing is not None:
            return self.landing
        rows = reference.states(np.array((t,)))
        z_ref = float(rows[0, 8])
        below = z_ref > -self.cfg.min_altitude_m
        if below and not self.clamped:
            self.notes.append(
                {"t_s": t, "event": "reference_below_ground_clamped", "z_ref_m": z_ref}
            )
        self.clamped = below
        clamped, z_limit = self._clamped, -self.cfg.min_altitude_m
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
        self.landing = landing_reference(t, x, self.cfg)
        self.landing_end_s = self.landing.t1
        self.offset[:] = 0.0
        self.notes.append(note)
        return self.landing

    def touched_down(self, t: float, x: np.ndarray) -> bool:
        """A landing ran to its end and the vehicle is within ``touchdown_m`` of the ground."""
        return self.landing is not None and t >= self.landing_end_s and x[8] > -self.cfg.touchdown_m

    def integrate(self, t: float, x: np.ndarray, ref: Reference) -> None:
        """offset += k_i (p_ref - p) T, clamped to ``integral_max_m``, only near a set point
        (error below ``integral_zone_m``, speed below 0.5 m/s, reference speed below 0.05 m/s)
        and not during a landing: conditional integration, no windup in transients."""
        cfg = self.cfg
        if cfg.integral_gain_per_s <= 0 or self.landing is not None:
            return
        now = self._now
        if now is not None and now[0] == t and now[1] is ref:  # evaluated by safe() already
            r = now[2][0]
            if r[8] > ref.z_limit:
                r = ref.clamp(now[2].copy())[0]
        else:
            r = ref.states(np.atleast_1d(t))[0]
        # in Python floats: a numpy call on a 3-vector costs more than its arithmetic
        rv0, rv1, rv2, _, _, _, rp0, rp1, rp2 = r[: IP.stop].tolist()
        v0, v1, v2, _, _, _, p0, p1, p2 = x[: IP.stop].tolist()
        e0, e1, e2 = rp0 - p0, rp1 - p1, rp2 - p2
        if (
            math.hypot(e0, e1, e2) < cfg.integral_zone_m
            and math.hypot(v0, v1, v2) < 0.5
            and math.hypot(rv0, rv1, rv2) < 0.05
        ):
            k, lim, T = cfg.integral_gain_per_s, cfg.integral_max_m, cfg.control_period_s
            o0, o1, o2 = self.offset.tolist()
            self.offset = np.array((min(max(o0 + k * e0 * T, -lim), lim),
                                    min(max(o1 + k * e1 * T, -lim), lim),
                                    min(max(o2 + k * e2 * T, -lim), lim)))  # fmt: skip
