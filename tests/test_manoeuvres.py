"""Manoeuvre library: the required ids, their content, the circle reference, user files and their
validation, and every library manoeuvre flown to its target by the PID."""

import math

import numpy as np
import pytest

from energympc.control.pid import CascadedPID
from energympc.errors import InputError
from energympc.simulation import simulate
from energympc.simulation.manoeuvres import Circle, get_manoeuvre, load_manoeuvres
from energympc.vehicle import quaternion as quat
from energympc.vehicle.parameters import load_params

P = load_params()
BASE = ("hover", "climb_1m", "relocate_2m", "pitch_recovery", "yaw_90", "circle")


def test_library_has_every_required_id_and_a_wind_variant_of_each():
    lib = load_manoeuvres()
    for mid in BASE:
        assert mid in lib and f"{mid}_wind" in lib
        assert lib[mid].wind is None
        w = lib[f"{mid}_wind"].wind_model()
        assert (w.speed_mps, w.from_deg) == (5.0, 45.0)
        # The variant is the same manoeuvre, in wind.
        assert lib[f"{mid}_wind"].reference_spec == lib[mid].reference_spec
        assert lib[f"{mid}_wind"].duration_s == lib[mid].duration_s
    for m in lib.values():
        assert 4.0 <= m.duration_s <= 20.0 and m.tolerance_m > 0 and m.description


def test_manoeuvre_content_matches_the_issue():
    hover = get_manoeuvre("hover")
    np.testing.assert_allclose(hover.x0(P)[6:9], [0, 0, -1])
    np.testing.assert_allclose(hover.target_position(), [0, 0, -1])
    np.testing.assert_allclose(get_manoeuvre("climb_1m").target_position(), [0, 0, -2])
    np.testing.assert_allclose(get_manoeuvre("relocate_2m").target_position(), [2, 0, -1])
    x0 = get_manoeuvre("pitch_recovery").x0(P)
    np.testing.assert_allclose(np.degrees(quat.to_euler(x0[9:13])), [0, -30, 0], atol=1e-9)
    assert x0[13] == P.battery["initial_soc_pct"] and np.all(x0[0:6] == 0)
    yaw = get_manoeuvre("yaw_90").reference()
    assert math.degrees(yaw.yaw(1.0)) == pytest.approx(90.0)


def test_circle_reference_is_smooth_and_consistent():
    c = get_manoeuvre("circle").reference()
    assert isinstance(c, Circle)
    t = np.linspace(0.0, 13.1, 13101)
    s = c.states(t)
    # Starts at rest on the start point, ramps up smoothly to the set speed on the circle.
    np.testing.assert_allclose(s[0, 6:9], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(s[0, 0:3], 0.0, atol=1e-12)
    speed = np.linalg.norm(s[:, 0:3], axis=1)
    assert speed[t > 1.0] == pytest.approx(0.5, rel=1e-9)
    assert np.all(np.diff(speed[t <= 1.0]) >= -1e-12)
    radius = np.linalg.norm(s[:, 6:8] - np.array([-1.0, 0.0]), axis=1)
    np.testing.assert_allclose(radius, 1.0, atol=1e-12)
    # Velocity is the derivative of position (analytic vs central differences).
    dp = np.gradient(s[:, 6:9], t, axis=0)
    np.testing.assert_allclose(dp[1:-1], s[1:-1, 0:3], atol=1e-5)
    # One lap: it ends where it started.
    np.testing.assert_allclose(get_manoeuvre("circle").target_position(), [0, 0, -1], atol=0.05)


def test_figure_eight_velocity_is_the_derivative_too():
    f8 = Circle((0.0, 0.0, -1.5), 1.0, 0.6, ramp_s=0.5, shape="figure_eight")
    t = np.linspace(0.0, 10.0, 20001)
    s = f8.states(t)
    dp = np.gradient(s[:, 6:9], t, axis=0)
    np.testing.assert_allclose(dp[1:-1], s[1:-1, 0:3], atol=1e-5)
    assert s[:, 7].max() == pytest.approx(0.5, abs=1e-3) and s[:, 6].max() == pytest.approx(1.0)


USER = """
manoeuvres:
  square:
    description: waypoints around a 1 m square
    duration_s: 6
    reference:
      kind: waypoints
      t_s: [0, 1.5, 3, 4.5, 6]
      position_m: [[0, 0, -1], [1, 0, -1], [1, 1, -1], [0, 1, -1], [0, 0, -1]]
      yaw_deg: [0, 0, 45, 45, 0]
    wind: {speed_mps: 2, from_deg: 180}
  eight:
    description: figure eight
    duration_s: 8
    initial: {euler_deg: [0, 0, 10]}
    reference: {kind: circle, centre_m: [0, 0, -1.5], radius_m: 1, speed_mps: 0.5,
                shape: figure_eight}
"""


def test_user_library_with_waypoints_and_defaults(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text(USER)
    lib = load_manoeuvres(path)
    sq = lib["square"]
    np.testing.assert_allclose(sq.x0(P)[6:9], [0, 0, -1])  # default: reference at t = 0
    np.testing.assert_allclose(sq.reference().position(3.0), [1, 1, -1])
    assert sq.wind_model().gust_std_mps == 0.0 and sq.tolerance_m == 0.1
    e = lib["eight"]
    assert e.wind_model() is None
    np.testing.assert_allclose(e.x0(P)[6:9], [0, 0, -1.5])
    assert math.degrees(quat.to_euler(e.x0(P)[9:13])[2]) == pytest.approx(10.0)
    res = simulate(CascadedPID(P), sq.reference(), sq.duration_s, P, x0=sq.x0(P),
                   wind=sq.wind_model())  # fmt: skip
    assert res.metrics["tracking_rms_m"] < 0.3


@pytest.mark.parametrize(
    "patch,expect",
    [
        (("duration_s: 6", "duration_s: -6"), "key 'manoeuvres.square.duration_s'"),
        (("duration_s: 6", "duraton_s: 6"), "did you mean 'duration_s'"),
        (("kind: waypoints", "kind: spline"), "key 'manoeuvres.square.reference.kind'"),
        (("[0, 1, -1], [0, 0, -1]]", "[0, 1, -1]]"), "expected a list of 5 [n, e, d]"),
        (("[1, 1, -1]", "[1, 1]"), "key 'manoeuvres.square.reference.position_m[2]'"),
        (("[1, 1, -1]", "[1, 1, 2]"), "below ground"),
        (("t_s: [0, 1.5, 3, 4.5, 6]", "t_s: [0, 1.5, 1.5, 4.5, 6]"), "strictly increasing"),
        (("yaw_deg: [0, 0, 45, 45, 0]", "yaw_deg: [0, 45]"), "expected 5 values"),
        (("radius_m: 1", "radius_m: 0"), "key 'manoeuvres.eight.reference.radius_m'"),
        (("shape: figure_eight", "shape: square"), "key 'manoeuvres.eight.reference.shape'"),
        (("from_deg: 180", "from_deg: .nan"), "key 'manoeuvres.square.wind.from_deg'"),
        (("speed_mps: 2", "speed_mps: -2"), "key 'manoeuvres.square.wind.speed_mps'"),
        (("euler_deg: [0, 0, 10]", "euler_deg: [0, 10]"), "key 'manoeuvres.eight.initial"),
        (("description: figure eight", "description: 8"), "key 'manoeuvres.eight.description'"),
        (("manoeuvres:", "manoeuvers:"), "unknown key 'manoeuvers'"),
        (("    duration_s: 8\n", "    duration_s: 8\n  [oops\n"), "invalid YAML"),
    ],
)
def test_bad_user_library_one_line_naming_file_and_key(tmp_path, patch, expect):
    old, new = patch
    assert old in USER
    path = tmp_path / "bad.yaml"
    path.write_text(USER.replace(old, new, 1))
    with pytest.raises(InputError) as e:
        load_manoeuvres(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg and expect in msg


def test_unknown_id_lists_the_available_ones(tmp_path):
    with pytest.raises(InputError, match="available: circle, circle_wind, climb_1m"):
        get_manoeuvre("loop")
    path = tmp_path / "mine.yaml"
    path.write_text(USER)
    with pytest.raises(InputError, match=r"mine.yaml: unknown manoeuvre 'hover'.*eight, square"):
        get_manoeuvre("hover", path)


@pytest.mark.parametrize("mid", [m for b in BASE for m in (b, f"{b}_wind")])
def test_every_library_manoeuvre_is_flown_to_its_target_by_the_pid(mid):
    m = get_manoeuvre(mid)
    res = simulate(CascadedPID(P), m.reference(), m.duration_s, P, x0=m.x0(P),
                   wind=m.wind_model())  # fmt: skip
    final = res.df[["pn_m", "pe_m", "pd_m"]].to_numpy()[-1]
    assert np.linalg.norm(final - m.target_position()) <= m.tolerance_m
    assert not res.metrics["ground_contact"] and res.metrics["final_attitude_error_deg"] < 5.0


def test_set_point_rows_follow_its_fields():
    """A set point is the same row at every time (at rest, upright at its yaw, unit quaternion),
    whatever the shape of the times asked for, and follows its fields when they change."""
    from energympc.control.reference import SetPoint

    sp = SetPoint((2.0, -1.0, -1.5), yaw_rad=0.6)
    rows = sp.states(np.linspace(0.0, 3.0, 26))
    assert rows.shape == (26, 13) and np.all(rows == rows[0])
    assert np.array_equal(rows[0, 6:9], [2.0, -1.0, -1.5]) and not np.any(rows[0, :6])
    assert rows[0, 9:13] == pytest.approx([np.cos(0.3), 0.0, 0.0, np.sin(0.3)], abs=1e-15)
    assert sp.states(1.0).shape == (1, 13) and sp.states([0.0, 9.0]).shape == (2, 13)
    rows[0, 6] = 99.0  # the caller owns what it got
    assert sp.states(0.0)[0, 6] == 2.0
    sp.position_m, sp.yaw_rad = (0.0, 0.0, -3.0), 0.0
    assert np.array_equal(sp.states(0.0)[0, 6:13], [0.0, 0.0, -3.0, 1.0, 0.0, 0.0, 0.0])
