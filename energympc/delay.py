"""Input-delay compensation (report 2.2.7: ~28 ms between a command and the first reaction).

A command computed at time t reaches the actuators at t + d. The inputs acting on the vehicle over
[t, t + d] were therefore all sent *before* t and are known. Predicting the measured state forward
over that interval with the model and those inputs,

    x_hat(t + d) = Phi(x_meas(t), u_sent on [t, t + d]),

and solving the OCP from x_hat(t + d) (at reference time t + d) makes the first optimal input
act on the state it was planned for. The same propagation serves the supervisor as dead reckoning
(a non-finite state estimate) and as a one-step model-consistency check.

Integration: :func:`energympc.model.rk4` (through ``get_model().step``) on piecewise-constant
inputs, split at every instant a sent command takes effect, sub-steps of at most ``max_step_s``;
the wind is unknown to the controller and taken as zero.
"""

from __future__ import annotations

from bisect import bisect_right
from collections import deque
from functools import lru_cache

import casadi as ca
import numpy as np

from .model import ISOC, NP, NU, NX, get_model, hover_trim
from .model import param_vector as _param_vector
from .parameters import Params

_SEGMENTS = 12  # sub-intervals integrated per CasADi call (padded with dt = 0)


@lru_cache(maxsize=4)
def _propagator(segments: int = _SEGMENTS) -> ca.Function:
    """(x, U (4, K), DT (1, K), p) -> x after K RK4 sub-steps of lengths DT with inputs U.

    One CasADi call for the whole interval: a Python loop over ``step`` costs ~0.1 ms a call."""
    step = get_model().step
    x, p = ca.SX.sym("x", NX), ca.SX.sym("p", NP)
    U, DT = ca.SX.sym("U", NU, segments), ca.SX.sym("DT", 1, segments)
    xk = x
    for k in range(segments):
        xk = step(xk, U[:, k], p, ca.DM.zeros(3), DT[k])
    return ca.Function("delay_propagate", [x, U, DT, p], [xk])


class InputHistory:
    """Commands sent to the actuators, as (time they take effect [s], u) in time order."""

    def __init__(self, u_initial: np.ndarray, keep_s: float = 1.0):
        self.u_initial = np.asarray(u_initial, float).copy()
        self.keep_s = keep_s
        self._t: deque = deque()
        self._u: deque = deque()

    def reset(self, u_initial: np.ndarray | None = None) -> None:
        if u_initial is not None:
            self.u_initial = np.asarray(u_initial, float).copy()
        self._t.clear()
        self._u.clear()

    def add(self, t_effect_s: float, u: np.ndarray) -> None:
        u = np.asarray(u, float).copy()
        # A late command can never overtake an earlier one on the actuator link.
        t_effect_s = max(t_effect_s, self._t[-1]) if self._t else t_effect_s
        self._t.append(float(t_effect_s))
        self._u.append(u)
        while len(self._t) > 2 and self._t[1] < t_effect_s - self.keep_s:
            self.u_initial = self._u.popleft()
            self._t.popleft()

    def input_at(self, t: float) -> np.ndarray:
        i = bisect_right(self._t, t + 1e-12)
        return self.u_initial if i == 0 else self._u[i - 1]

    def switch_times(self, t0: float, t1: float) -> list[float]:
        return [tk for tk in self._t if t0 + 1e-12 < tk < t1 - 1e-12]

    @property
    def last(self) -> np.ndarray:
        return self._u[-1] if self._u else self.u_initial


class DelayCompensator:
    """Predicts states forward over intervals with the inputs already sent (module docstring)."""

    def __init__(self, params: Params, delay_s: float | None = None, max_step_s: float = 0.01):
        self.pv = _param_vector(params)
        self.delay_s = params.input_delay_s if delay_s is None else float(delay_s)
        self.max_step_s = float(max_step_s)
        self.history = InputHistory(hover_trim(self.pv))
        self._f = _propagator()

    def reset(self, u_initial: np.ndarray | None = None) -> None:
        self.history.reset(hover_trim(self.pv) if u_initial is None else u_initial)

    def record(self, t_sent_s: float, u: np.ndarray, latency_s: float = 0.0) -> None:
        """A command released ``latency_s`` after ``t_sent_s`` acts from t_sent + latency + d."""
        self.history.add(t_sent_s + latency_s + self.delay_s, u)

    def propagate(self, t0: float, x0: np.ndarray, t1: float) -> np.ndarray:
        """State at ``t1`` from ``x0`` at ``t0`` under the recorded inputs (RK4, no wind)."""
        x = np.asarray(x0, float).copy()
        if t1 <= t0:
            return x
        cuts = [t0, *self.history.switch_times(t0, t1), t1]
        us, dts = [], []
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            n = max(1, int(np.ceil((b - a) / self.max_step_s - 1e-9)))
            u = self.history.input_at(a)
            us += [u] * n
            dts += [(b - a) / n] * n
        for i in range(0, len(us), _SEGMENTS):
            U = np.zeros((NU, _SEGMENTS))
            DT = np.zeros((1, _SEGMENTS))
            chunk = us[i : i + _SEGMENTS]
            U[:, : len(chunk)] = np.array(chunk).T
            DT[0, : len(chunk)] = dts[i : i + _SEGMENTS]
            x = np.asarray(self._f(x, U, DT, self.pv)).ravel()
        x[9:13] /= np.linalg.norm(x[9:13])
        return x

    def predict(self, t: float, x_meas: np.ndarray) -> tuple[float, np.ndarray]:
        """(t + d, x_hat(t + d)): where the next command will find the vehicle."""
        return t + self.delay_s, self.propagate(t, x_meas, t + self.delay_s)


class DelayCompensated:
    """Wraps a controller: it solves from x_hat(t + d) at reference time t + d (no supervisor)."""

    def __init__(self, inner, params: Params, delay_s: float | None = None, u_bounds=None):
        self.inner = inner
        self.comp = DelayCompensator(params, delay_s)
        self.name = f"{getattr(inner, 'name', 'controller')}+delay-comp"
        self.u_bounds = u_bounds

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        self.comp.reset()
        self.inner.reset(x0, t0)

    def step(self, t, x, reference):
        t_hat, x_hat = self.comp.predict(t, x)
        u, info = self.inner.step(t_hat, x_hat, reference)
        u = np.asarray(u, float)
        if self.u_bounds is not None:
            u = np.clip(u, *self.u_bounds)
        if np.all(np.isfinite(u)):
            self.comp.record(t, u)
        info = dict(info or {})
        info["delay_compensation_s"] = self.comp.delay_s
        info["soc_hat_pct"] = float(x_hat[ISOC])
        return u, info
