"""The estimate check in C (ems_estimate_* of ems_delay.c), called directly: dead reckoning of a
non-finite estimate through the delay compensator's prediction, the jump distances and each of
their thresholds, the first finite estimate after a non-finite one, the kept prediction."""

import ctypes
import math

import numpy as np
import pytest

from energympc.control.delay import DelayCompensator
from energympc.solvers import delay_c
from energympc.supervisor import SupervisorConfig
from energympc.supervisor.checks import EstimateCheck
from energympc.vehicle import quaternion as quat
from energympc.vehicle.model import IP, IQ, ISOC, IV, NX, hover_trim
from energympc.vehicle.parameters import load_params

CFG = SupervisorConfig()
LIB = delay_c.functions()
NONFINITE, JUMP = 1, 2  # EMS_EST_NONFINITE, EMS_EST_JUMP


def ptr(a: np.ndarray) -> int:
    assert a.flags.c_contiguous and a.dtype == float
    return a.ctypes.data


def state(p=(0.3, -0.2, -1.5), v=(0.8, 0.1, -0.2), rpy=(0.05, -0.1, 0.4), soc=70.0):
    x = np.zeros(NX)
    x[IV], x[IP], x[IQ], x[ISOC] = v, p, quat.from_euler(*rpy), soc
    return x


def estimate(t0=None, x0=None):
    mem, e = delay_c.new("estimate")
    LIB.ems_estimate_init(e, CFG.jump_position_m, CFG.jump_velocity_mps, CFG.jump_attitude_deg)
    LIB.ems_estimate_reset(e, 0.0 if t0 is None else t0, None if x0 is None else ptr(x0))
    return mem, e


def jump_of(e, x_meas, x_pred):
    d = np.empty(3)
    return LIB.ems_estimate_jump(e, ptr(x_meas), ptr(x_pred), ptr(d)), d


@pytest.fixture(scope="module")
def comp():
    """The delay compensator with a few commands that differ from hover (a turning flight)."""
    c = DelayCompensator(load_params(), delay_s=0.03)
    u = hover_trim(c.pv)
    rng = np.random.default_rng(7)
    for k in range(6):
        c.record(0.02 * k, u * (1.0 + 0.05 * rng.standard_normal(u.shape)))
    return c


# --------------------------------------------------------------------------------------------
def test_a_nan_estimate_is_dead_reckoned_with_the_delay_compensators_prediction(comp):
    x0 = state()
    mem, e = estimate(0.02, x0)
    bad, x = np.full(NX, np.nan), np.empty(NX)
    bits = LIB.ems_estimate_check(e, comp._ptr, 0.04, ptr(bad), None, ptr(x))
    assert bits == NONFINITE
    expected = comp.propagate(0.02, x0, 0.04)
    assert np.array_equal(x, expected)  # the same C prediction, bit for bit
    assert np.linalg.norm(x[IP] - x0[IP]) > 0.01  # it moved: not the last estimate held
    # one non-finite entry is enough
    one = x0.copy()
    one[IQ.start + 2] = np.inf
    assert LIB.ems_estimate_check(e, comp._ptr, 0.04, ptr(one), None, ptr(x)) == NONFINITE
    # never a finite estimate: the level state at rest at the origin
    mem2, e2 = estimate()
    assert LIB.ems_estimate_check(e2, comp._ptr, 0.04, ptr(bad), None, ptr(x)) == NONFINITE
    assert x[IQ.start] == 1.0 and np.count_nonzero(x) == 1


def test_non_finite_estimates_in_a_row_are_dead_reckoned_from_the_last_finite_ones_time(comp):
    """Three non-finite periods after a finite estimate at 0.02 s: each period's state is the
    prediction over the whole gap from that estimate, not one period from a stale time."""
    x0 = state()
    mem, e = estimate(0.02, x0)
    bad, x = np.full(NX, np.nan), np.empty(NX)
    moved = []
    for t in (0.04, 0.06, 0.08):
        assert LIB.ems_estimate_check(e, comp._ptr, t, ptr(bad), None, ptr(x)) == NONFINITE
        assert np.array_equal(x, comp.propagate(0.02, x0, t))
        moved.append(np.linalg.norm(x[IP] - x0[IP]))
        LIB.ems_estimate_accept(e, t, None, 1, 0.0, None)
    assert moved[0] < moved[1] < moved[2]  # it keeps moving with the elapsed time


def test_the_distances_are_euclidean_and_the_angle_libm_acos():
    rng = np.random.default_rng(11)
    mem, e = estimate()
    for _ in range(200):
        a = state(p=rng.normal(size=3), v=rng.normal(size=3), rpy=rng.normal(0, 0.3, 3))
        b = state(p=rng.normal(size=3), v=rng.normal(size=3), rpy=rng.normal(0, 0.3, 3))
        _, d = jump_of(e, a, b)
        assert d[0] == pytest.approx(math.dist(a[IP], b[IP]), rel=1e-15)
        assert d[1] == pytest.approx(math.dist(a[IV], b[IV]), rel=1e-15)
        q, r = a[IQ].tolist(), b[IQ].tolist()
        dot = abs(((q[0] * r[0] + q[1] * r[1]) + q[2] * r[2]) + q[3] * r[3])
        assert d[2] == 2.0 * math.acos(min(dot, 1.0))  # math.acos is libm's
        assert d[2] == pytest.approx(quat.angle_error_rad(a[IQ], b[IQ]), abs=1e-12)


@pytest.mark.parametrize("which", ["position", "velocity", "attitude"])
def test_a_jump_is_a_fault_just_beyond_each_threshold_only(which):
    mem, e = estimate()
    x_pred = state()
    for scale, fault in ((0.99, 0), (1.01, 1)):
        x = x_pred.copy()
        if which == "position":
            x[IP.start + 1] += scale * CFG.jump_position_m
        elif which == "velocity":
            x[IV.start + 2] -= scale * CFG.jump_velocity_mps
        else:  # a further roll of scale * the threshold
            roll = quat.from_euler(math.radians(scale * CFG.jump_attitude_deg), 0.0, 0.0)
            x[IQ] = quat.multiply(x_pred[IQ], roll)
        bad, d = jump_of(e, x, x_pred)
        assert bad == fault, (which, scale, d)
        assert LIB.ems_estimate_jump_fault(e, ptr(d)) == fault
        expected = {"position": CFG.jump_position_m, "velocity": CFG.jump_velocity_mps,
                    "attitude": math.radians(CFG.jump_attitude_deg)}[which]  # fmt: skip
        k = ["position", "velocity", "attitude"].index(which)
        assert d[k] == pytest.approx(scale * expected, rel=1e-6)
        assert all(d[j] < 1e-12 for j in range(3) if j != k)


def test_the_first_finite_estimate_after_a_nan_one_is_not_checked(comp):
    x0 = state()
    mem, e = estimate(0.0, x0)
    t0, xs = ctypes.c_double(), np.empty(NX)
    far = state(p=(5.0, 5.0, -3.0))
    assert LIB.ems_estimate_begin(e, 0.02, ptr(far), ctypes.addressof(t0), ptr(xs)) == 1
    x = np.empty(NX)
    assert LIB.ems_estimate_check(e, comp._ptr, 0.02, ptr(far), None, ptr(x)) == JUMP
    LIB.ems_estimate_accept(e, 0.02, None, 1, 0.0, None)  # the period at 0.02 was non-finite
    assert LIB.ems_estimate_begin(e, 0.04, ptr(far), ctypes.addressof(t0), ptr(xs)) == 0
    assert LIB.ems_estimate_check(e, comp._ptr, 0.04, ptr(far), None, ptr(x)) == 0
    assert np.array_equal(x, far)  # flown as measured
    LIB.ems_estimate_accept(e, 0.04, ptr(far), 0, 0.0, None)
    # the checks resume from it: a step away from it at 0.06 is checked again
    assert LIB.ems_estimate_begin(e, 0.06, ptr(far), ctypes.addressof(t0), ptr(xs)) == 1
    assert t0.value == 0.04 and np.array_equal(xs, far)
    # a period in the past of the last one is not checked
    assert LIB.ems_estimate_begin(e, 0.04, ptr(far), ctypes.addressof(t0), ptr(xs)) == 0


def test_the_kept_prediction_is_used_only_at_its_time():
    x, x_next = state(), state(p=(0.31, -0.2, -1.5))
    mem, e = estimate(0.0, x)
    t0, x0, xp = ctypes.c_double(), np.empty(NX), np.zeros(NX)
    at = ctypes.addressof(t0)
    assert LIB.ems_estimate_start(e, 0.02, at, ptr(x0), ptr(xp)) == 1  # none kept yet
    LIB.ems_estimate_accept(e, 0.02, ptr(x), 0, 0.04, ptr(x_next))
    assert LIB.ems_estimate_start(e, 0.04, at, ptr(x0), ptr(xp)) == 2
    assert np.array_equal(xp, x_next) and np.array_equal(x0, x) and t0.value == 0.02
    # the periods of a loop add up in floating point: within 1e-9 s is the same time
    assert LIB.ems_estimate_start(e, 0.02 + 0.02 + 5e-10, at, ptr(x0), ptr(xp)) == 2
    assert LIB.ems_estimate_start(e, 0.04 + 2e-9, at, ptr(x0), ptr(xp)) == 1
    assert LIB.ems_estimate_start(e, 0.05, at, ptr(x0), ptr(xp)) == 1  # a late period
    # a period without a prediction forgets the kept one, a non-finite one everything
    LIB.ems_estimate_accept(e, 0.04, ptr(x), 0, 0.0, None)
    assert LIB.ems_estimate_start(e, 0.06, at, ptr(x0), ptr(xp)) == 1
    LIB.ems_estimate_accept(e, 0.06, ptr(x), 0, 0.08, ptr(x_next))
    LIB.ems_estimate_accept(e, 0.08, None, 1, 0.10, ptr(x_next))
    assert LIB.ems_estimate_start(e, 0.08, at, ptr(x0), ptr(xp)) == 0
    assert LIB.ems_estimate_start(e, 0.10, at, ptr(x0), ptr(xp)) == 0


def test_the_python_class_flies_the_c_decisions_with_the_same_prediction(comp):
    """EstimateCheck through the delay compensator: the dead-reckoned state and the jump are
    the C's (ems_estimate_check on the same ems_delay)."""
    est = EstimateCheck(CFG, comp.propagate)
    x0 = state()
    est.reset(0.02, x0)
    mem, e = estimate(0.02, x0)
    c_x = np.empty(NX)
    for x_meas in (np.full(NX, np.nan), state(p=(0.35, -0.2, -1.5)), state(p=(0.9, -0.2, -1.5))):
        x, faults = est.check(0.04, x_meas)
        bits = LIB.ems_estimate_check(e, comp._ptr, 0.04, ptr(x_meas), None, ptr(c_x))
        assert ("nonfinite_state" in faults) == bool(bits & NONFINITE)
        assert ("state_jump" in faults) == bool(bits & JUMP)
        assert np.array_equal(x, c_x)
    assert est.check(0.04, state(p=(0.9, -0.2, -1.5)))[1] == ["state_jump"]  # 0.6 m off
