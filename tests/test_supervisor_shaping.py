"""The supervisor's reference shaping alone (no controller): the clamp above the ground, the
hold-and-land reference, the integrator's shift and its conditions."""

import numpy as np
import pytest

from energympc.control.reference import SetPoint, TimeSeries
from energympc.errors import InputError
from energympc.supervisor import SupervisorConfig
from energympc.supervisor.shaping import (
    Clamped,
    ReferenceShaper,
    Shifted,
    landing_reference,
    landing_time_s,
)
from energympc.vehicle import quaternion as quat
from energympc.vehicle.model import NX

CFG = SupervisorConfig()


def state(p=(0.0, 0.0, -1.0), v=(0.0, 0.0, 0.0), yaw=0.0):
    x = np.zeros(NX)
    x[0:3], x[6:9], x[9:13] = v, p, quat.from_euler(0.0, 0.0, yaw)
    return x


# a reference that dives from 1 m up to 0.5 m below the ground and climbs back
DIVE = TimeSeries([0.0, 1.0, 2.0, 3.0], [[0, 0, -1.0], [0, 0, -0.1], [0, 0, -0.1], [0, 0, -1.0]])


def test_clamp_limits_only_the_below_ground_part_and_stops_its_descent():
    tt = np.linspace(0.0, 3.0, 301)
    raw, out = DIVE.states(tt), Clamped(DIVE, -0.2).states(tt)
    below = raw[:, 8] > -0.2
    assert below.any() and (~below).any()
    assert np.all(out[:, 8] <= -0.2 + 1e-15)  # never below the limit
    assert np.array_equal(out[~below], raw[~below])  # untouched above it
    assert np.all(out[below, 2] <= 0.0)  # no descent commanded where it bites
    assert np.array_equal(out[below][:, [0, 1, 6, 7]], raw[below][:, [0, 1, 6, 7]])


def test_shift_moves_positions_only():
    off = np.array([0.1, -0.2, -0.05])
    tt = np.linspace(0.0, 3.0, 31)
    raw, out = DIVE.states(tt), Shifted(DIVE, off).states(tt)
    assert out[:, 6:9] - raw[:, 6:9] == pytest.approx(np.tile(off, (31, 1)))
    assert np.array_equal(np.delete(out, [6, 7, 8], axis=1), np.delete(raw, [6, 7, 8], axis=1))


@pytest.mark.parametrize("height", [0.1, 1.5])
def test_landing_holds_then_descends_monotonically_to_the_ground_below(height):
    cfg = SupervisorConfig(land_hold_s=1.0, land_descent_mps=0.3, flare_m=0.15)
    x = state(p=(1.0, 2.0, -height), yaw=0.7)
    t0 = 3.0
    ref, dur = landing_reference(t0, x, cfg), landing_time_s(x, cfg)
    tt = np.linspace(t0, t0 + dur, 2001)
    s = ref.states(tt)
    hold = tt <= t0 + cfg.land_hold_s
    assert s[hold][:, 6:9] == pytest.approx(np.tile(x[6:9], (hold.sum(), 1)), abs=1e-12)
    assert np.all(np.diff(s[:, 8]) >= -1e-12)  # never climbs (NED z grows)
    assert s[-1, 6:9] == pytest.approx([1.0, 2.0, 0.0], abs=1e-12)  # on the ground, right below
    assert ref.t1 == pytest.approx(t0 + dur)
    assert np.max(s[:, 2]) < 1.5 * cfg.land_descent_mps  # shape-preserving: no dive
    assert s[-1, 2] < 0.5 * cfg.land_descent_mps  # the flare slows the touchdown
    yaw = [quat.to_euler(q)[2] for q in s[::200, 9:13]]
    assert yaw == pytest.approx([0.7] * len(yaw), abs=1e-9)  # heading kept


def test_landing_time_grows_with_height_at_the_descent_speed():
    cfg = SupervisorConfig(land_hold_s=1.0, land_descent_mps=0.3, flare_m=0.15)
    t1, t2 = (landing_time_s(state(p=(0, 0, -z)), cfg) for z in (1.0, 2.0))
    assert t2 - t1 == pytest.approx(1.0 / 0.3)
    assert landing_time_s(state(p=(0, 0, -1.0)), cfg) == pytest.approx(1.0 + 0.85 / 0.3 + 2.0)


def test_shaper_flags_the_clamp_once_per_dive_and_the_landing_overrides_the_reference():
    sh = ReferenceShaper(CFG)
    for t in np.arange(0.0, 3.0, 0.02):
        r = sh.safe(t, DIVE)
        assert isinstance(r, Clamped)
    sh.safe(0.0, SetPoint((0, 0, -0.1)))  # a second dive
    assert [n["event"] for n in sh.notes] == ["reference_below_ground_clamped"] * 2
    assert sh.notes[0]["z_ref_m"] > -CFG.min_altitude_m
    sh.offset[:] = 0.2
    land = sh.start_landing(5.0, state(p=(0, 0, -0.5)), {"event": "test"})
    assert sh.safe(5.1, DIVE) is land and not np.any(sh.offset)  # integrator reset
    assert sh.notes[-1] == {"event": "test"}
    assert not sh.touched_down(5.1, state(p=(0, 0, -0.01)))  # before the landing's end
    assert not sh.touched_down(sh.landing_end_s, state(p=(0, 0, -0.2)))  # still airborne
    assert sh.touched_down(sh.landing_end_s, state(p=(0, 0, -0.01)))


def test_integrator_shifts_the_reference_towards_removing_a_steady_offset():
    cfg = SupervisorConfig(integral_gain_per_s=1.0, integral_zone_m=0.4, integral_max_m=0.5)
    sh = ReferenceShaper(cfg)
    ref = SetPoint((0.0, 0.0, -1.0))
    x = state(p=(0.0, 0.1, -0.9))  # sagged 0.1 m and pushed 0.1 m east, at rest
    for k in range(10):
        sh.integrate(k * 0.02, x, ref)
    # offset = k_i * e * T per period: the reference is raised and moved west (upwind)
    assert sh.offset == pytest.approx(10 * 1.0 * 0.02 * np.array([0.0, -0.1, -0.1]))
    shifted = sh.for_primary(ref).states([0.0])[0, 6:9]
    assert shifted == pytest.approx([0.0, -0.02, -1.02])
    for k in range(10, 2000):
        sh.integrate(k * 0.02, x, ref)
    assert np.max(np.abs(sh.offset)) == pytest.approx(0.5)  # clamped to integral_max_m


@pytest.mark.parametrize(
    "x, ref",
    [
        (state(p=(0.0, 0.0, -0.5)), SetPoint((0.0, 0.0, -1.0))),  # outside the 0.4 m zone
        (state(p=(0.0, 0.0, -0.9), v=(0.6, 0.0, 0.0)), SetPoint((0.0, 0.0, -1.0))),  # moving
        (state(p=(0.0, 0.0, -1.0)), DIVE),  # the reference itself moves (t = 0.5 s)
    ],
)
def test_integrator_holds_in_transients(x, ref):
    sh = ReferenceShaper(CFG)
    sh.integrate(0.5, x, ref)
    assert not np.any(sh.offset)
    assert sh.for_primary(ref) is ref  # nothing shifted while the offset is zero


def test_integrator_is_off_during_a_landing_and_with_zero_gain():
    x, ref = state(p=(0.0, 0.0, -0.9)), SetPoint((0.0, 0.0, -1.0))
    off = ReferenceShaper(SupervisorConfig(integral_gain_per_s=0.0))
    off.integrate(0.0, x, ref)
    landing = ReferenceShaper(CFG)
    landing.start_landing(0.0, x, {})
    landing.integrate(0.0, x, ref)
    assert not np.any(off.offset) and not np.any(landing.offset)


def knots_series(ref):
    """The TimeSeries (SciPy's PCHIP) of a landing's knots: the Python the C replaced."""
    c = ref._c
    return TimeSeries(list(c.land_t_s), np.reshape(c.land_p_m, (4, 3)), [c.land_yaw_rad] * 4)


@pytest.mark.parametrize("height", [0.0, 0.01, 0.15, 0.4, 2.3])
@pytest.mark.parametrize("yaw", [0.0, -0.0, 1.2, -3.1])
def test_landing_reference_is_the_time_series_of_its_knots_bit_for_bit(height, yaw):
    cfg = SupervisorConfig(land_hold_s=0.8, land_descent_mps=0.4, flare_m=0.15)
    x = state(p=(0.3, -1.7, -height), yaw=yaw)
    ref = landing_reference(4.02, x, cfg)
    # the NMPC's horizons over the landing, and times before and after it
    tt = np.concatenate([4.02 + 0.02 * k + 0.1 * np.arange(26) for k in range(0, 400, 7)])
    tt = np.concatenate([tt, [0.0, 4.0, ref.t1, ref.t1 + 1e-9, 1e6]])
    got, want = ref.states(tt), knots_series(ref).states(tt)
    assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))
    assert ref.states(4.5).shape == (1, 13) and ref.states([]).shape == (0, 13)
    ro = tt[:26].copy()
    ro.flags.writeable = False
    assert np.array_equal(ref.states(ro), want[:26])  # a read-only time grid too


def test_a_landing_keeps_its_knots_and_checks_them_as_the_time_series_did():
    sh = ReferenceShaper(CFG)
    first = sh.start_landing(1.0, state(p=(0, 0, -1.0)), {})
    before = first.states([2.0])
    sh.reset()
    sh.start_landing(3.0, state(p=(5, 5, -2.0)), {})
    assert np.array_equal(first.states([2.0]), before)  # its own copy of the knots
    with pytest.raises(InputError, match="column 't': times must be strictly increasing"):
        landing_reference(0.0, state(), SupervisorConfig(land_hold_s=0.0))
    with pytest.raises(InputError, match="column 'z': reference below ground"):
        landing_reference(0.0, state(p=(0, 0, 0.1)), CFG)
    with pytest.raises(InputError, match="column 'position': non-finite value"):
        landing_reference(0.0, state(p=(np.nan, 0, -1.0)), CFG)
