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

import ctypes
from collections import deque
from functools import lru_cache

import casadi as ca
import numpy as np

from ..solvers import delay_c
from ..vehicle.model import ISOC, NP, NU, NX, get_model, hover_trim
from ..vehicle.model import param_vector as _param_vector
from ..vehicle.parameters import Params

_EPS_S = 1e-12  # times closer than this count as equal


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


def _command(u) -> np.ndarray:
    """A command as its own contiguous array of NU floats (what the C reads)."""
    u = np.array(u, float).reshape(-1)
    if u.shape != (NU,):
        raise ValueError(f"delay: expected a command of {NU} entries, got {u.size}")
    return u


class Ring:
    """The last R commands of an :class:`InputHistory` in buffers a compiled prediction reads
    where they are (supervisor.kernels: nothing copied per period): effect times [s] in
    ``times[:R]``, inputs in the rows of ``inputs`` (R, NU), the oldest slot's index in
    ``times[R]``. The oldest command is in force until the next one; slots from before any
    command hold the initial input from -1e9 s (:func:`ring_substeps` reads it). Filled by
    :meth:`InputHistory.track`, updated by the C history at every :meth:`InputHistory.add`
    (``ems_history_add``)."""

    def __init__(self, times: np.ndarray, inputs: np.ndarray):
        if (times.shape != (len(inputs) + 1,) or inputs.shape[1:] != (NU,) or not len(inputs)
                or not (times.flags.c_contiguous and inputs.flags.c_contiguous)
                or times.dtype != np.float64 or inputs.dtype != np.float64):  # fmt: skip
            raise ValueError("Ring: expected contiguous float times (R + 1,) and inputs (R, NU)")
        self.times, self.inputs = times, inputs

    @property
    def head(self) -> int:
        """The oldest slot."""
        return int(self.times[-1])

    def fill(self, history: InputHistory) -> None:
        """The history's last R commands (padded with its initial input), oldest first."""
        _lib().ems_ring_fill(history._ptr, self.times.ctypes.data, self.inputs.ctypes.data,
                             len(self.inputs))  # fmt: skip

    def covers(self, t: float) -> bool:
        """The ring holds the input in force at ``t`` [s] and every later one."""
        return bool(_lib().ems_ring_covers(self.times.ctypes.data, len(self.inputs), t))


def _lib():
    return delay_c.functions()


class InputHistory:
    """Commands sent to the actuators, as (time they take effect [s], u) in time order: the C
    ``ems_history`` (energympc_delay.h); here the command arrays themselves, so that the
    queries hand back the arrays that were added."""

    def __init__(self, u_initial: np.ndarray, keep_s: float = 1.0, _inside=None):
        u0 = _command(u_initial)
        if _inside is None:  # a history of its own
            self._mem, self._ptr = delay_c.new("history")
            _lib().ems_history_init(self._ptr, u0.ctypes.data, float(keep_s))
        else:  # the history of a compensator (owner, address), initialised by it
            self._mem, self._ptr = _inside
        self._objs: deque = deque([u0])  # u_initial, then the commands the C keeps
        self._rings: list[Ring] = []  # see track(); kept alive with the C's pointers
        self._pieces: tuple | None = None  # the buffers of pieces(), made on first use

    @property
    def keep_s(self) -> float:
        """Commands older than this [s] before the newest are dropped (two are kept)."""
        return _lib().ems_history_binding_keep_s(self._ptr)

    @property
    def u_initial(self) -> np.ndarray:
        """The input in force before the first command kept."""
        return self._objs[0]

    def reset(self, u_initial: np.ndarray | None = None) -> None:
        u0 = self._objs[0] if u_initial is None else _command(u_initial)
        self._objs = deque([u0])
        _lib().ems_history_reset(self._ptr, u0.ctypes.data)

    def _kept(self, u: np.ndarray, dropped: int) -> None:
        """``u`` added to the C history, which dropped ``dropped`` old commands."""
        self._objs.append(u)
        for _ in range(dropped):
            self._objs.popleft()

    def add(self, t_effect_s: float, u: np.ndarray) -> None:
        """``u`` acts from ``t_effect_s`` (never before the previous command)."""
        u = _command(u)
        self._kept(u, _lib().ems_history_add(self._ptr, t_effect_s, u.ctypes.data))

    def track(self, times: np.ndarray, inputs: np.ndarray) -> Ring:
        """Also keep the last R = len(inputs) commands in ``times`` and ``inputs`` as a
        :class:`Ring` (filled now, updated by every :meth:`add`); returns it."""
        ring = Ring(times, inputs)
        if _lib().ems_history_track(self._ptr, times.ctypes.data, inputs.ctypes.data,
                                    len(inputs)):  # fmt: skip
            raise ValueError("InputHistory.track: at most 2 rings")
        self._rings.append(ring)
        return ring

    def input_at(self, t: float) -> np.ndarray:
        return self._objs[_lib().ems_history_entry_at(self._ptr, t) + 1]

    def switch_times(self, t0: float, t1: float) -> list[float]:
        out = np.empty(delay_c.CAPACITY)
        n = _lib().ems_history_switch_times(self._ptr, t0, t1, out.ctypes.data, out.size)
        return out[:n].tolist()

    def pieces(self, t0: float, t1: float,
               cut: float | None = None) -> list[tuple[float, float, np.ndarray]]:  # fmt: skip
        """[(a, b, u)]: [t0, t1] cut at the :meth:`switch_times` (and at ``cut`` when it falls
        inside: a prediction then passes through that instant exactly), each piece with the
        input in force at its start (:meth:`input_at`); ``ems_history_pieces``."""
        if self._pieces is None:
            n = 2 * delay_c.CAPACITY + 2
            bufs = (np.empty(n), np.empty(n), np.empty(n, np.intc))
            self._pieces = (*bufs, *(v.ctypes.data for v in bufs), _lib().ems_history_pieces)
        a, b, e, pa, pb, pe, fn = self._pieces  # (an address lookup costs ~1 us)
        n = fn(self._ptr, t0, t1, cut is not None, 0.0 if cut is None else cut, pa, pb, pe,
               a.size)  # fmt: skip
        objs, ends = self._objs, zip(a[:n].tolist(), b[:n].tolist(), strict=True)
        return [(ak, bk, objs[k + 1]) for (ak, bk), k in zip(ends, e[:n].tolist(), strict=True)]

    @property
    def last(self) -> np.ndarray:
        return self._objs[-1]


class DelayCompensator:
    """Predicts states forward over intervals with the inputs already sent (module docstring);
    the C ``ems_delay`` (energympc_delay.h, :mod:`energympc.solvers.delay_c`)."""

    def __init__(self, params: Params, delay_s: float | None = None, max_step_s: float = 0.01):
        self.pv = _param_vector(params)
        self._delay_s = params.input_delay_s if delay_s is None else float(delay_s)
        self._max_step_s = float(max_step_s)
        lib = _lib()
        self._mem, self._ptr = delay_c.new("delay")
        u0 = _command(hover_trim(self.pv))
        pv = np.ascontiguousarray(self.pv, float)
        lib.ems_delay_init(self._ptr, pv.ctypes.data, self._delay_s, self._max_step_s,
                           u0.ctypes.data, 1.0)  # fmt: skip
        self.history = InputHistory(u0, _inside=(self, lib.ems_delay_binding_history(self._ptr)))
        self._x = np.empty(NX)  # what propagate writes
        self._steps = (np.empty((64, NU)), np.empty(64))  # what substeps writes (grown)
        self._propagate, self._record = lib.ems_delay_propagate, lib.ems_delay_record

    @property
    def delay_s(self) -> float:
        """Input delay d [s]."""
        return self._delay_s

    @property
    def max_step_s(self) -> float:
        """Longest RK4 sub-step [s]."""
        return self._max_step_s

    def reset(self, u_initial: np.ndarray | None = None) -> None:
        self.history.reset(hover_trim(self.pv) if u_initial is None else u_initial)

    def record(self, t_sent_s: float, u: np.ndarray, latency_s: float = 0.0) -> None:
        """A command released ``latency_s`` after ``t_sent_s`` acts from t_sent + latency + d."""
        u = _command(u)
        self.history._kept(u, self._record(self._ptr, t_sent_s, u.ctypes.data, latency_s))

    def _split(self, a: float, b: float) -> tuple[int, float]:
        """(n, dt): [a, b] in n equal sub-steps of at most ``max_step_s`` (at least one)."""
        dt = ctypes.c_double()
        n = _lib().ems_delay_split(self._ptr, a, b, ctypes.byref(dt))
        if n < 0:
            raise ValueError(f"DelayCompensator: [{a}, {b}] cannot be split into sub-steps")
        return n, dt.value

    def substeps(self, t0: float, t1: float, cut: float | None = None) -> list[tuple]:
        """[(u, dt)]: the RK4 sub-steps over [t0, t1] (each of the
        :meth:`InputHistory.pieces` of constant input, cut at ``cut``, split into equal
        sub-steps of at most ``max_step_s``)."""
        c = (cut is not None, 0.0 if cut is None else cut)
        while True:
            U, DT = self._steps
            n = _lib().ems_delay_substeps(self._ptr, t0, t1, *c, U.ctypes.data, DT.ctypes.data,
                                          DT.size)  # fmt: skip
            if n < 0:
                raise ValueError(f"DelayCompensator: [{t0}, {t1}] needs more than "
                                 f"{delay_c.MAX_SUBSTEPS} sub-steps")  # fmt: skip
            if n <= DT.size:
                return [(U[k].copy(), dt) for k, dt in enumerate(DT[:n].tolist())]
            self._steps = (np.empty((n, NU)), np.empty(n))

    def fill(self, t0: float, t1: float, U: np.ndarray, DT: np.ndarray) -> bool:
        """:meth:`substeps` of [t0, t1] written into the rows of ``U`` (K, NU) and ``DT`` (K,),
        the rest of ``DT`` zeros (padding); False (buffers unusable) when they need more than
        K (``ems_delay_fill``)."""
        if not (U.flags.c_contiguous and DT.flags.c_contiguous and U.shape == (DT.size, NU)):
            raise ValueError("DelayCompensator.fill: expected contiguous U (K, NU) and DT (K,)")
        return bool(_lib().ems_delay_fill(self._ptr, t0, t1, U.ctypes.data, DT.ctypes.data,
                                          DT.size))  # fmt: skip

    def propagate(self, t0: float, x0: np.ndarray, t1: float,
                  cut: float | None = None) -> np.ndarray:  # fmt: skip
        """State at ``t1`` from ``x0`` at ``t0`` under the recorded inputs (RK4, no wind; the
        sub-steps cut at ``cut`` too, see :meth:`InputHistory.pieces`)."""
        x = np.array(x0, float)
        if x.shape != (NX,):
            raise ValueError(f"DelayCompensator.propagate: expected a state of {NX} entries")
        out = self._x
        if self._propagate(self._ptr, t0, x.ctypes.data, t1, cut is not None,
                           0.0 if cut is None else cut, out.ctypes.data):  # fmt: skip
            raise ValueError(f"DelayCompensator.propagate: [{t0}, {t1}] needs more than "
                             f"{delay_c.MAX_SUBSTEPS} sub-steps")  # fmt: skip
        x[:] = out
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
