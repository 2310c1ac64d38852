"""Fault injection for the supervisor's tests and ``energympc run --inject-*``.

Each fault wraps one thing of the closed loop and is deterministic (step counters, no clocks):

- :class:`LatencySpikes` wraps a controller: every ``every``-th step its solve is reported
  ``extra_ms`` later than it was (``injected_latency_ms``). Injected, not slept: the supervisor
  adds it to the wall time it measures, so a spike counts against the deadline exactly as a real
  one would, and the test suite stays fast and deterministic.
- :class:`FailingSolver` wraps a controller: every ``every``-th step (or over a time window) it
  runs the solve, then discards it and returns a failed status with a non-finite command (the
  worst a broken solver can hand back).
- :class:`NonFiniteMeasurement` is a ``measure(t, x)`` for :func:`energympc.simulation.simulate`:
  the state estimate is NaN every ``every``-th control step or over a window (estimator dropout).
- :class:`BelowGround` wraps a reference: from ``t_start_s`` it commands a point ``depth_m``
  below the ground (NED z > 0), as a bad joystick input or waypoint would.
"""

from __future__ import annotations

import numpy as np

from ..control.reference import Reference
from ..supervisor.config import fault_scheduled as _scheduled
from ..supervisor.config import spike_due


class _ControllerFault:
    """Base of the controller wrappers: forwards tuning/config attributes, counts steps."""

    def __init__(self, inner):
        self.inner = inner
        self.name = getattr(inner, "name", "controller")
        self.k = 0

    def __getattr__(self, name):  # tuning, config, ... of the wrapped controller
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reset(self, x0, t0=0.0):
        self.k = 0
        self.inner.reset(x0, t0)


class LatencySpikes(_ControllerFault):
    """Controller wrapper: every ``every``-th step (counting from ``offset``) takes ``extra_ms``
    longer."""

    def __init__(self, inner, extra_ms: float = 30.0, every: int = 10, offset: int = 0):
        if every < 1 or extra_ms < 0:
            raise ValueError("LatencySpikes: every >= 1 and extra_ms >= 0 expected")
        super().__init__(inner)
        self.extra_ms, self.every, self.offset = float(extra_ms), every, offset

    def step(self, t, x, reference):
        u, info = self.inner.step(t, x, reference)
        info = dict(info or {})
        hit = spike_due(self.k, self.every, self.offset)
        self.k += 1
        if hit:
            info["injected_latency_ms"] = info.get("injected_latency_ms", 0.0) + self.extra_ms
            info["solve_ms"] = float(info.get("solve_ms", 0.0)) + self.extra_ms
        return u, info


class FailingSolver(_ControllerFault):
    """Controller wrapper: the solve fails every ``every``-th step and/or for t in
    [``t_start_s``, ``t_end_s``); the command returned is NaN and the status a failure."""

    def __init__(self, inner, every: int | None = None, t_start_s=None, t_end_s=None):
        if every is not None and every < 1:
            raise ValueError("FailingSolver: every >= 1 expected")
        super().__init__(inner)
        self.every, self.t_start_s, self.t_end_s = every, t_start_s, t_end_s

    def step(self, t, x, reference):
        u, info = self.inner.step(t, x, reference)
        info = dict(info or {})
        if _scheduled(self.k, t, self.every, self.t_start_s, self.t_end_s):
            u = np.full(np.shape(u), np.nan)
            # an exception the inner step reported stays visible (its status and traceback)
            if not str(info.get("status", "")).startswith("exception"):
                info["status"] = "injected_solver_failure"
            info["ok"] = False
        self.k += 1
        return u, info


class NonFiniteMeasurement:
    """``measure(t, x)``: NaN state estimate every ``every``-th control step and/or for t in
    [``t_start_s``, ``t_end_s``); otherwise the true state."""

    def __init__(self, every: int | None = None, t_start_s=None, t_end_s=None, fields=None):
        self.every, self.t_start_s, self.t_end_s = every, t_start_s, t_end_s
        self.fields = fields  # indices made NaN (default: all)
        self.k = 0
        self.hits = 0

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        hit = _scheduled(self.k, t, self.every, self.t_start_s, self.t_end_s)
        self.k += 1
        if not hit:
            return x
        self.hits += 1
        x = np.array(x, float)
        x[slice(None) if self.fields is None else self.fields] = np.nan
        return x


class BelowGround(Reference):
    """The wrapped reference, except that from ``t_start_s`` it points ``depth_m`` below the
    ground (NED z = +depth_m) at the same north/east position."""

    def __init__(self, inner: Reference, t_start_s: float = 1.0, depth_m: float = 0.5):
        self.inner, self.t_start_s, self.depth_m = inner, float(t_start_s), float(depth_m)

    def states(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, float))
        out = self.inner.states(t)
        bad = t >= self.t_start_s
        out[bad, 8] = self.depth_m
        out[bad, 2] = 0.0
        return out


def parse_inject(latency_ms=None, latency_every=None, fail_every=None, nan_every=None):
    """Validated description of CLI fault options (``None`` when nothing is injected)."""
    from ..errors import InputError

    if (latency_ms is None) != (latency_every is None):
        raise InputError(
            "--inject-latency-ms and --inject-every: expected both (e.g. '--inject-latency-ms 30 "
            "--inject-every 10') or neither"
        )
    spec = {
        "latency_ms": latency_ms,
        "latency_every": latency_every,
        "fail_every": fail_every,
        "nan_every": nan_every,
    }
    return spec if any(v is not None for v in spec.values()) else None


def wrap_controller(ctrl, spec: dict | None):
    """Apply the controller faults of a :func:`parse_inject` spec (latency, failures)."""
    if not spec:
        return ctrl
    if spec.get("latency_ms") is not None:
        ctrl = LatencySpikes(ctrl, spec["latency_ms"], spec["latency_every"])
    if spec.get("fail_every") is not None:
        ctrl = FailingSolver(ctrl, every=spec["fail_every"])
    return ctrl


def measurement(spec: dict | None):
    """The ``measure`` callable of a :func:`parse_inject` spec (None: the true state)."""
    if not spec or spec.get("nan_every") is None:
        return None
    return NonFiniteMeasurement(every=spec["nan_every"])
