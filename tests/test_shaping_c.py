"""The reference shaping in C (ems_shaping.c) against independent Python formulas: the
integrator's conditions (CPython's math.hypot) and updates bit for bit at the zone's edges, the
clamp on rows with NaN entries, the landing's knots and heading, the landing's reference
against scipy.interpolate.PchipInterpolator bit for bit, the CasADi expressions of the landing
phases that the supervisor's kernels compile, and the strict C99 build alone."""

import ctypes
import math
import re
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator

from energympc.solvers import shaping_c
from energympc.solvers.library import STRICT_FLAGS
from energympc.supervisor import SupervisorConfig
from energympc.supervisor.shaping import landing_phases, landing_time_s
from energympc.vehicle import quaternion as quat

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
LIB = shaping_c.functions()


def shaper(cfg=None):
    cfg = cfg or SupervisorConfig()
    c = shaping_c.ShaperC()
    c.z_limit_m, c.land_hold_s, c.land_descent_mps = (
        -cfg.min_altitude_m,
        cfg.land_hold_s,
        cfg.land_descent_mps,
    )
    c.flare_m, c.touchdown_m = cfg.flare_m, cfg.touchdown_m
    c.integral_gain_per_s, c.integral_max_m = cfg.integral_gain_per_s, cfg.integral_max_m
    c.integral_zone_m, c.period_s = cfg.integral_zone_m, cfg.control_period_s
    LIB.ems_shaper_reset(ctypes.addressof(c))
    return c


def integrate_py(offset, x, r, cfg):
    """The integrator written out in Python floats (math.hypot, min/max)."""
    e = [r[6 + i] - x[6 + i] for i in range(3)]
    if not (math.hypot(*e) < cfg.integral_zone_m and math.hypot(*x[:3]) < 0.5
            and math.hypot(*r[:3]) < 0.05):  # fmt: skip
        return offset, False
    k, lim, T = cfg.integral_gain_per_s, cfg.integral_max_m, cfg.control_period_s
    return [min(max(o + k * ei * T, -lim), lim) for o, ei in zip(offset, e, strict=True)], True


def test_integrator_matches_python_bit_for_bit_at_the_edges_of_its_conditions():
    cfg = SupervisorConfig(integral_gain_per_s=3.0, integral_zone_m=0.4, integral_max_m=0.05)
    c, rng = shaper(cfg), np.random.default_rng(7)
    p = ctypes.addressof(c)
    moved = held = 0
    for _ in range(3000):
        x, r = np.zeros(13), np.zeros(13)
        # errors and speeds drawn on both sides of each threshold, some of them tiny
        d = rng.normal(size=3)
        x[6:9] = rng.normal(size=3)
        r[6:9] = x[6:9] + d / np.linalg.norm(d) * 0.4 * (1 + rng.choice([-1e-16, 1e-16, -0.1, 0.1]))
        x[:3] = rng.normal(size=3) * rng.choice([0.1, 0.28, 1e-300])
        r[:3] = rng.normal(size=3) * rng.choice([0.01, 0.028, 0.1])
        before = list(c.offset_m)
        want, ok = integrate_py(before, x.tolist(), r.tolist(), cfg)
        got = LIB.ems_shaper_integrate(p, x.ctypes.data, r.ctypes.data, 0)
        assert got == ok and list(c.offset_m) == want
        moved, held = moved + ok, held + (not ok)
    assert moved > 300 and held > 300  # both sides were reached
    assert max(map(abs, c.offset_m)) == 0.05  # and the limit


def test_integrator_is_held_by_a_landing_and_applies_the_clamp_to_its_own_copy():
    cfg = SupervisorConfig()
    c = shaper(cfg)
    p = ctypes.addressof(c)
    x, r = np.zeros(13), np.zeros(13)
    x[8], x[9], r[8], r[9] = -0.05, 1.0, 0.1, 1.0  # the reference 0.1 m below the ground
    keep = r.copy()
    assert LIB.ems_shaper_integrate(p, x.ctypes.data, r.ctypes.data, 1)
    assert np.array_equal(r, keep)  # not clamped in place
    # toward the clamped z (-0.2), not the raw one
    assert c.offset_m[2] == pytest.approx(cfg.integral_gain_per_s * (-0.2 + 0.05) * 0.02)
    LIB.ems_shaper_start_landing(p, 1.0, x.ctypes.data)
    assert list(c.offset_m) == [0.0] * 3 and not LIB.ems_shaper_integrating(p)
    assert not LIB.ems_shaper_integrate(p, x.ctypes.data, r.ctypes.data, 1)


def test_clamp_matches_numpy_on_rows_with_nan_and_signed_zero():
    rng = np.random.default_rng(3)
    rows = rng.normal(size=(400, 13)) * 0.3
    rows[::7, 8] = np.nan
    rows[::5, 2] = np.nan
    rows[::11, 2] = -0.0
    rows[::13, 2] = 0.0
    want = rows.copy()
    below = want[:, 8] > -0.2
    want[below, 8] = -0.2
    want[below, 2] = np.minimum(want[below, 2], 0.0)
    got = rows.copy()
    LIB.ems_shape_clamp(-0.2, got.ctypes.data, got.shape[0])
    assert np.array_equal(got, want, equal_nan=True)
    assert np.array_equal(np.signbit(got), np.signbit(want))


def test_safe_notes_the_clamp_once_per_dive_and_gives_way_to_a_landing():
    c = shaper()
    p = ctypes.addressof(c)
    zs = [-1.0, -0.1, -0.1, -1.0, 0.3, float("nan")]
    bits = [LIB.ems_shaper_safe(p, z) for z in zs]
    assert bits == [0, 6, 2, 0, 6, 0]
    x = np.zeros(13)
    x[8], x[9] = -1.0, 1.0
    LIB.ems_shaper_start_landing(p, 2.0, x.ctypes.data)
    assert LIB.ems_shaper_safe(p, 0.3) == shaping_c.LANDING


@pytest.mark.parametrize("height", [0.0, 0.05, 0.15, 1.0, 7.3])
def test_landing_knots_heading_and_touchdown(height):
    cfg = SupervisorConfig(land_hold_s=0.7, land_descent_mps=0.4, flare_m=0.2, touchdown_m=0.03)
    c, rng = shaper(cfg), np.random.default_rng(int(height * 10))
    p = ctypes.addressof(c)
    x = np.zeros(13)
    x[6:9] = (1.5, -2.0, -height)
    q = rng.normal(size=4)
    x[9:13] = q / np.linalg.norm(q)
    LIB.ems_shaper_start_landing(p, 3.0, x.ctypes.data)
    flare = min(0.2, height)
    t_desc, t_flare = max((height - flare) / 0.4, 0.1), max(flare / 0.1, 0.1)
    assert list(c.land_t_s) == [3.0, 3.7, 3.7 + t_desc, 3.7 + t_desc + t_flare]
    assert list(c.land_p_m) == [1.5, -2.0, -height] * 2 + [1.5, -2.0, -flare, 1.5, -2.0, 0.0]
    assert c.land_yaw_rad == float(quat.to_euler(x[9:13])[2])  # the heading, bit for bit
    assert c.landing_end_s == c.land_t_s[3]
    assert landing_time_s(x, cfg) == pytest.approx(c.landing_end_s - 3.0, abs=1e-12)
    down = x.copy()
    down[8] = -0.02
    for t, state, want in ((c.landing_end_s - 1e-9, down, 0), (c.landing_end_s, x, height < 0.03),
                           (c.landing_end_s, down, 1)):  # fmt: skip
        assert LIB.ems_shaper_touched_down(p, t, state.ctypes.data) == want


def landing_states(c, t):
    out = np.full((len(t), 13), 7.0)  # every entry written
    t = np.ascontiguousarray(t, float)
    LIB.ems_landing_states(ctypes.addressof(c), t.ctypes.data, len(t), out.ctypes.data)
    return out


def random_knots(rng, kind):
    """(times, positions (4, 3)) of a kind of landing-like or arbitrary knots."""
    h = rng.choice([0.1, 1.0, 1e-3, 7.0], 4) if kind % 2 else rng.uniform(0.1, 3.0, 4)
    t = np.cumsum(h) + rng.uniform(-5.0, 50.0)
    p = rng.normal(size=(4, 3)) * rng.choice([1.0, 1e-3, 100.0])
    if kind == 1:
        p = np.sort(p, axis=0)  # monotone
    elif kind == 2:
        p[1], p[3, 2] = p[0], p[2, 2]  # repeated values (a hold; a flare of length 0)
    elif kind == 3:
        p[:] = p[0]  # a landing from the ground: nothing moves
    elif kind == 4:
        p[2:, 2] = 0.0  # a descent ending on the ground
    return t, p


def test_landing_states_are_scipy_pchip_bit_for_bit():
    rng = np.random.default_rng(11)
    kinds = set()
    for trial in range(3000):
        kind = trial % 5
        t, p = random_knots(rng, kind)
        c = shaping_c.ShaperC()
        c.land_t_s[:], c.land_p_m[:] = t.tolist(), p.ravel().tolist()
        c.land_yaw_rad = float(rng.choice([rng.uniform(-4, 4), 0.0, -0.0]))
        inside = np.concatenate([rng.uniform(t[0], t[-1], 30), t])
        outside = np.array([t[0] - 1.0, t[0] - 1e-12, t[-1] + 1e-12, t[-1] + 1e3])
        got = landing_states(c, np.concatenate([inside, outside]))
        pos, n = PchipInterpolator(t, p, axis=0), len(inside)
        want_p = pos(np.clip(np.concatenate([inside, outside]), t[0], t[-1]))
        assert np.array_equal(got[:, 6:9], want_p)  # positions, the ends held outside
        assert np.array_equal(got[:n, 0:3], pos.derivative()(inside))  # velocity
        assert np.array_equal(got[n:, 0:3], np.zeros((4, 3)))  # at rest outside
        assert not np.any(got[:, 3:6])  # no rate: the yaw is held
        half = c.land_yaw_rad / 2 + 0.0  # (PPoly's sum starts from +0)
        assert np.array_equal(got[:, 9:13], np.tile([math.cos(half), 0, 0, math.sin(half)],
                                                    (len(got), 1)))  # fmt: skip
        assert not np.any(np.signbit(got[:, [3, 4, 5, 10, 11]]))
        kinds.add((kind, bool(np.any(np.diff(want_p[:n], axis=0) != 0))))
    assert {(1, True), (3, False)} <= kinds  # moving and resting landings were met


def test_landing_states_of_a_nan_time_are_nan():
    c = shaping_c.ShaperC()
    c.land_t_s[:], c.land_p_m[:] = [0.0, 1.0, 2.0, 3.0], [0, 0, -1.0] * 2 + [0, 0, -0.2, 0, 0, 0]
    got = landing_states(c, [float("nan"), 1.5])
    assert np.isnan(got[0, [0, 1, 2, 5, 6, 7, 8, 9, 12]]).all()
    assert list(got[0, [3, 4, 10, 11]]) == [0.0] * 4 and np.isfinite(got[1]).all()


def test_the_casadi_landing_phases_are_the_c_ones():
    z, hold, flare, desc = ca.SX.sym("z"), ca.SX.sym("h"), ca.SX.sym("f"), ca.SX.sym("d")
    cfg_sym = type("C", (), {"land_hold_s": hold, "flare_m": flare, "land_descent_mps": desc})
    x = ca.SX.sym("x", 13)
    f = ca.Function("ph", [z, flare, desc], list(landing_phases(z, cfg_sym)))
    g = ca.Function("lt", [x, hold, flare, desc], [landing_time_s(x, cfg_sym)])
    rng = np.random.default_rng(5)
    for _ in range(300):
        cfg = SupervisorConfig(land_hold_s=float(rng.uniform(0, 3)),
                               land_descent_mps=float(rng.uniform(0.05, 2)),
                               flare_m=float(rng.uniform(0, 0.5)))  # fmt: skip
        h = float(rng.choice([-1, 1]) * rng.uniform(0, 5) ** rng.choice([1, 3]))
        want = landing_phases(h, cfg)  # the C
        got = [float(v) for v in f(h, cfg.flare_m, cfg.land_descent_mps)]
        assert got == list(want)
        xs = np.zeros(13)
        xs[8] = h
        lt = float(g(xs, cfg.land_hold_s, cfg.flare_m, cfg.land_descent_mps))
        assert lt == landing_time_s(xs, cfg)


def test_shaping_c_builds_strictly_alone_and_calls_nothing(tmp_path):
    for name, text in shaping_c.project_files().items():
        (tmp_path / name).write_text(text)
    src = (tmp_path / "ems_shaping.c").read_text()
    assert not re.search(r"\b(malloc|calloc|realloc|free|printf|fopen|clock_gettime)\b", src)
    assert re.findall(r"#include <(\w+)\.h>", src) == ["float", "math"]
    build = subprocess.run(["gcc", *STRICT_FLAGS.split(), "-c", "ems_shaping.c"], cwd=tmp_path,
                           capture_output=True, text=True)  # fmt: skip
    assert build.returncode == 0 and not build.stderr, build.stderr
