"""Input-delay compensation (report 2.2.7: ~28 ms between a command and the first reaction).

A command computed at time t reaches the actuators at t + d. The inputs acting on the vehicle over
[t, t + d] were therefore all sent *before* t and are known. Predicting the measured state forward
over that interval with the model and those inputs,

    x_hat(t + d) = Phi(x_meas(t), u_sent on [t, t + d]),

and solving the OCP from x_hat(t + d) (at reference time t + d) makes the first optimal input
act on the state it was planned for. The same propagation serves the supervisor as dead reckoning
(a non-finite state estimate) and as a one-step model-consistency check.

Integration: :func:`energympc.vehicle.model.rk4` (through ``get_model().step``) on
piecewise-constant inputs, split at every instant a sent command takes effect, sub-steps of at
most ``max_step_s``; the wind is unknown to the controller and taken as zero. A prediction may
also be cut at a given instant: the supervisor cuts x_hat's at the next measurement time t + T
(the delay is longer than a period, so the inputs up to there are known too) and its next jump
check compares with the state there, instead of integrating that interval again.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections import deque
from functools import lru_cache

import casadi as ca
import numpy as np

from ..solvers.fastcall import FastFunction
from ..vehicle.model import IQ, ISOC, NP, NU, NX, get_model, hover_trim
from ..vehicle.model import param_vector as _param_vector
from ..vehicle.parameters import Params

_SEGMENTS = 12  # sub-intervals integrated per compiled call (padded with dt = 0)
_EPS_S = 1e-12  # times closer than this count as equal
_PAD_S = -1e9  # effect time of a ring slot holding the initial input (InputHistory.track)


@lru_cache(maxsize=1)
def _substep() -> ca.Function:
    """(dt != 0, x, u, p, dt) -> x after one RK4 step of the model (``get_model().step``, no
    wind) of length dt; for dt == 0 the step is skipped: x, what the step itself gives then."""
    x, u, p, dt = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("p", NP), ca.SX.sym("dt")
    hold = ca.Function("delay_hold", [x, u, p, dt], [x])
    step = ca.Function("delay_step", [x, u, p, dt], [get_model().step(x, u, p, ca.DM.zeros(3), dt)])
    return ca.Function.conditional("delay_substep", [hold], step)


def propagate_states(x, U, DT, p) -> list:
    """[x, x_1, ..., x_K]: x (MX) and the states after each of the RK4 sub-steps of lengths
    DT[k] with inputs U[:, k]; a sub-step with DT[k] = 0 leaves x unchanged (the padding of a
    fixed number of sub-steps) and costs nothing. Each sub-step calls one compiled step (not
    inlined: small code, kept in the CPU's cache). Shared by :func:`_propagator` and the
    supervisor's compiled period (supervisor.kernels)."""
    sub = _substep()
    xs = [x]
    for k in range(U.shape[1]):
        xs.append(sub(DT[k] != 0, xs[-1], U[:, k], p, DT[k]))
    return xs


def propagate_expr(x, U, DT, p):
    """x (MX) after the sub-steps of :func:`propagate_states`."""
    return propagate_states(x, U, DT, p)[-1]


@lru_cache(maxsize=4)
def ring_substeps(ring: int, per_piece: int) -> ca.Function:
    """(ring_t (R + 1), ring_u (NU, R), times (t0, t1, cut) [s], h [s]) -> (U (NU, K),
    DT (1, K), before_cut (1, K), fits): :meth:`DelayCompensator.substeps` of [t0, t1] cut
    at ``cut``, from the commands of an
    :meth:`InputHistory.track` ring of R slots that covers t0; K = 2 R ``per_piece`` slots,
    the unused ones dt = 0 (skipped by :func:`propagate_states`). before_cut: 1 for the
    sub-steps that end at or before ``cut``; fits: 0 when a piece needs more than
    ``per_piece`` sub-steps (then the numbers are unusable). The same arithmetic as the Python
    path (pieces, ceil, the division), so the same sub-steps bit for bit, but for a switch
    less than 1e-12 s after another (that piece of <= 1e-12 s flies the earlier input)."""
    R, S, eps = ring, per_piece, _EPS_S
    ring_t, ring_u = ca.SX.sym("ring_t", R + 1), ca.SX.sym("ring_u", NU, R)
    times, h = ca.SX.sym("times", 3), ca.SX.sym("h")
    t0, t1, cut = times[0], times[1], times[2]
    lo, hi = t0 + eps, t1 - eps
    # the slots oldest first: the oldest command's input holds from t0 (the ring covers t0)
    bounds, inputs = [t0], []
    for j in range(R):
        idx = ring_t[R] + j
        idx = ca.if_else(idx >= R, idx - R, idx)
        e = sum(ca.if_else(idx == i, ring_t[i], 0) for i in range(R))
        inputs.append(sum(ca.if_else(idx == i, ring_u[:, i], 0) for i in range(R)))
        if j:  # a switch time inside (lo, hi), else the end it is closer to
            bounds.append(ca.if_else(e <= lo, t0, ca.if_else(e >= hi, t1, e)))
    bounds.append(t1)
    U, DT, before, fits = [], [], [], 1
    for j in range(R):
        a, b = bounds[j], bounds[j + 1]
        c = ca.if_else(ca.logic_and(a + eps < cut, cut < b - eps), cut, b)
        for p, q in ((a, c), (c, b)):
            n = ca.fmax(1, ca.ceil((q - p) / h - 1e-9))
            fits = ca.logic_and(fits, n <= S)
            for k in range(S):
                U.append(inputs[j])
                DT.append(ca.if_else(k < n, (q - p) / n, 0))
                before.append(q <= cut + eps)
    return ca.Function(f"delay_ring_substeps_{R}_{S}", [ring_t, ring_u, times, h],
                       [ca.horzcat(*U), ca.horzcat(*DT), ca.horzcat(*before), fits],
                       ["ring_t", "ring_u", "times", "h"],
                       ["U", "DT", "before_cut", "fits"])  # fmt: skip


@lru_cache(maxsize=4)
def _propagator(segments: int = _SEGMENTS) -> ca.Function:
    """(x, U (4, K), DT (1, K), p) -> x after K RK4 sub-steps of lengths DT with inputs U.

    One compiled call for the whole interval: a Python loop over ``step`` costs ~0.1 ms a call."""
    x, p = ca.MX.sym("x", NX), ca.MX.sym("p", NP)
    U, DT = ca.MX.sym("U", NU, segments), ca.MX.sym("DT", 1, segments)
    return ca.Function("delay_propagate", [x, U, DT, p], [propagate_expr(x, U, DT, p)],
                       ["x", "U", "DT", "p"], ["xn"])  # fmt: skip


def fill_segments(steps: list, U: np.ndarray, DT: np.ndarray) -> None:
    """Write the sub-steps ``steps`` [(u, dt)] into the rows of ``U`` (K, NU) and ``DT`` (K,);
    the remaining ones are padding (dt = 0: skipped; their u is never read)."""
    for k, (u, dt) in enumerate(steps):
        U[k] = u
        DT[k] = dt
    DT[len(steps) :] = 0.0


class Ring:
    """The last R commands of an :class:`InputHistory` in buffers a compiled prediction reads
    where they are (supervisor.kernels: nothing copied per period): effect times [s] in
    ``times[:R]``, inputs in the rows of ``inputs`` (R, NU), the oldest slot's index in
    ``times[R]``. The oldest command is in force until the next one; slots from before any
    command hold the initial input from -1e9 s (:func:`ring_substeps` reads it). Filled by
    :meth:`InputHistory.track`, updated by :meth:`InputHistory.add`."""

    def __init__(self, times: np.ndarray, inputs: np.ndarray):
        if times.shape != (len(inputs) + 1,) or inputs.shape[1:] != (NU,):
            raise ValueError("Ring: expected times (R + 1,) and inputs (R, NU)")
        self.times, self.inputs, self.head = times, inputs, 0

    def fill(self, history: InputHistory) -> None:
        """The history's last R commands (padded with its initial input), oldest first."""
        n = len(self.inputs)
        ts, us = list(history._t)[-n:], list(history._u)[-n:]
        pad = n - len(ts)
        self.times[:pad] = _PAD_S
        self.inputs[:pad] = history.u_initial
        self.times[pad:n] = ts
        if us:
            self.inputs[pad:] = us
        self.head = 0
        self.times[n] = 0.0

    def covers(self, t: float) -> bool:
        """The ring holds the input in force at ``t`` [s] and every later one."""
        return self.times[self.head] <= t + _EPS_S


class InputHistory:
    """Commands sent to the actuators, as (time they take effect [s], u) in time order."""

    def __init__(self, u_initial: np.ndarray, keep_s: float = 1.0):
        self.u_initial = np.asarray(u_initial, float).copy()
        self.keep_s = keep_s
        self._t: deque = deque()
        self._u: deque = deque()
        self._rings: list[Ring] = []  # see track()

    def reset(self, u_initial: np.ndarray | None = None) -> None:
        if u_initial is not None:
            self.u_initial = np.asarray(u_initial, float).copy()
        self._t.clear()
        self._u.clear()
        for ring in self._rings:
            ring.fill(self)

    def add(self, t_effect_s: float, u: np.ndarray) -> None:
        u = np.array(u, float)
        # A late command can never overtake an earlier one on the actuator link.
        t_effect_s = float(max(t_effect_s, self._t[-1]) if self._t else t_effect_s)
        self._t.append(t_effect_s)
        self._u.append(u)
        while len(self._t) > 2 and self._t[1] < t_effect_s - self.keep_s:
            self.u_initial = self._u.popleft()
            self._t.popleft()
        for ring in self._rings:  # the newest command replaces the oldest slot
            h = ring.head
            ring.times[h] = t_effect_s
            ring.inputs[h] = u
            ring.head = h = (h + 1) % len(ring.inputs)
            ring.times[-1] = h

    def track(self, times: np.ndarray, inputs: np.ndarray) -> Ring:
        """Also keep the last R = len(inputs) commands in ``times`` and ``inputs`` as a
        :class:`Ring` (filled now, updated by every :meth:`add`); returns it."""
        ring = Ring(times, inputs)
        ring.fill(self)
        self._rings.append(ring)
        return ring

    def input_at(self, t: float) -> np.ndarray:
        i = bisect_right(self._t, t + _EPS_S)
        return self.u_initial if i == 0 else self._u[i - 1]

    def switch_times(self, t0: float, t1: float) -> list[float]:
        return [tk for tk in self._t if t0 + _EPS_S < tk < t1 - _EPS_S]

    def pieces(self, t0: float, t1: float,
               cut: float | None = None) -> list[tuple[float, float, np.ndarray]]:  # fmt: skip
        """[(a, b, u)]: [t0, t1] cut at the :meth:`switch_times` (and at ``cut`` when it falls
        inside: a prediction then passes through that instant exactly), each piece with the
        input in force at its start (:meth:`input_at`). Scans from the newest command
        backwards: the intervals asked for end near the present, so a few entries are visited,
        not all."""
        ts, us = self._t, self._u
        lo, hi = t0 + _EPS_S, t1 - _EPS_S
        i = len(ts)
        while i > 0 and ts[i - 1] >= hi:
            i -= 1
        first = i  # entries [i, first) (i found next) are the switch times, lo < t < hi
        while i > 0 and ts[i - 1] > lo:
            i -= 1
        out = []
        if cut is not None and not lo < cut < hi:
            cut = None
        a, j = t0, i - 1  # j: the entry in force at a (-1: the initial input)
        for k in range(i, first + 1):
            b = ts[k] if k < first else t1
            while j + 1 < len(ts) and ts[j + 1] <= a + _EPS_S:
                j += 1
            u = self.u_initial if j < 0 else us[j]
            if cut is not None and a + _EPS_S < cut < b - _EPS_S:
                out.append((a, cut, u))
                a = cut
            out.append((a, b, u))
            a = b
        return out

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
        self._fc = FastFunction(_propagator())  # own buffers; the compiled library is shared
        self._fc.arg["p"][:] = self.pv

    def reset(self, u_initial: np.ndarray | None = None) -> None:
        self.history.reset(hover_trim(self.pv) if u_initial is None else u_initial)

    def record(self, t_sent_s: float, u: np.ndarray, latency_s: float = 0.0) -> None:
        """A command released ``latency_s`` after ``t_sent_s`` acts from t_sent + latency + d."""
        self.history.add(t_sent_s + latency_s + self.delay_s, u)

    def _split(self, a: float, b: float) -> tuple[int, float]:
        """(n, dt): [a, b] in n equal sub-steps of at most ``max_step_s`` (at least one)."""
        n = max(1, math.ceil((b - a) / self.max_step_s - 1e-9))
        return n, (b - a) / n

    def substeps(self, t0: float, t1: float, cut: float | None = None) -> list[tuple]:
        """[(u, dt)]: the RK4 sub-steps over [t0, t1] (each of the
        :meth:`InputHistory.pieces` of constant input, cut at ``cut``, split into equal
        sub-steps of at most ``max_step_s``)."""
        out = []
        for a, b, u in self.history.pieces(t0, t1, cut):
            n, dt = self._split(a, b)
            out += [(u, dt)] * n
        return out

    def fill(self, t0: float, t1: float, U: np.ndarray, DT: np.ndarray) -> bool:
        """:meth:`substeps` of [t0, t1] written into the rows of ``U`` (K, NU) and ``DT`` (K,),
        as :func:`fill_segments` does; False (buffers unusable) when they need more than K."""
        us, dts = [], []
        for a, b, u in self.history.pieces(t0, t1):
            n, dt = self._split(a, b)
            us += [u] * n
            dts += [dt] * n
        k = len(dts)
        if k > len(DT):
            return False
        U[:k] = us  # two writes in all (each numpy call costs ~1 us, whatever its size)
        DT[:] = dts + [0.0] * (len(DT) - k)
        return True

    def propagate(self, t0: float, x0: np.ndarray, t1: float,
                  cut: float | None = None) -> np.ndarray:  # fmt: skip
        """State at ``t1`` from ``x0`` at ``t0`` under the recorded inputs (RK4, no wind; the
        sub-steps cut at ``cut`` too, see :meth:`InputHistory.pieces`)."""
        x = np.array(x0, float)
        if t1 <= t0:
            return x
        steps = self.substeps(t0, t1, cut)
        fc = self._fc
        xin, U, DT, xn = fc.arg["x"], fc.arg["U"].T, fc.arg["DT"], fc.res["xn"]
        xin[:] = x
        for i in range(0, len(steps), _SEGMENTS):
            if i:
                xin[:] = xn
            fill_segments(steps[i : i + _SEGMENTS], U, DT)
            fc.call()
        x = xn.copy()
        x[IQ] /= np.linalg.norm(x[IQ])
        return x

    def predict(self, t: float, x_meas: np.ndarray,
                cut: float | None = None) -> tuple[float, np.ndarray]:  # fmt: skip
        """(t + d, x_hat(t + d)): where the next command will find the vehicle (the sub-steps
        cut at ``cut``: the supervisor's next measurement time, see supervisor.kernels)."""
        return t + self.delay_s, self.propagate(t, x_meas, t + self.delay_s, cut)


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
