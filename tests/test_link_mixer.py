"""The mapping of the model's inputs [dR, dP, dF, dFdiff] to PX4's servos and motors
(energympc/link/mixer.py): its inverse, its bounds, its desaturation."""

import numpy as np
import pytest

from energympc.link import mixer


def _feasible_draws(n: int, seed: int = 7) -> np.ndarray:
    """Commands inside the set both motors can carry: |dFdiff| <= 2 min(dF, 1 - dF)."""
    rng = np.random.default_rng(seed)
    u = np.empty((n, 4))
    u[:, 0], u[:, 1] = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    u[:, 2] = rng.uniform(0, 1, n)
    room = 2 * np.minimum(u[:, 2], 1 - u[:, 2])
    u[:, 3] = rng.uniform(-1, 1, n) * room
    return u


def test_round_trip_on_the_feasible_set():
    for u in _feasible_draws(2000):
        back = mixer.to_inputs(*mixer.to_actuators(u))
        np.testing.assert_allclose(back, u, rtol=0, atol=1e-15)


def test_the_edges_round_trip():
    for u in ([1, -1, 0.5, 1.0], [-1, 1, 0.5, -1.0], [0, 0, 0.0, 0.0], [0, 0, 1.0, 0.0],
              [0.3, -0.2, 0.25, 0.5], [0, 0, 0.75, -0.5]):  # fmt: skip
        np.testing.assert_allclose(mixer.to_inputs(*mixer.to_actuators(u)), u, atol=1e-15)


def test_outputs_stay_in_their_ranges_for_any_command():
    rng = np.random.default_rng(3)
    for u in rng.uniform(-3, 3, (2000, 4)):
        servos, motors = mixer.to_actuators(u)
        assert servos.shape == (8,) and motors.shape == (12,)
        assert np.all((servos[:2] >= -1) & (servos[:2] <= 1))
        assert np.all((motors[:2] >= 0) & (motors[:2] <= 1))
        assert np.isnan(servos[2:]).all() and np.isnan(motors[2:]).all()  # unused: disarmed
        back = mixer.to_inputs(servos, motors)
        assert -1 <= back[0] <= 1 and -1 <= back[1] <= 1
        assert 0 <= back[2] <= 1 and -1 <= back[3] <= 1


def test_saturation_keeps_the_throttle_and_gives_up_differential():
    servos, motors = mixer.to_actuators([0.0, 0.0, 0.9, 0.5])
    np.testing.assert_allclose(motors[:2], [1.0, 0.8], atol=1e-15)
    np.testing.assert_allclose(mixer.to_inputs(servos, motors), [0, 0, 0.9, 0.2], atol=1e-15)
    _, motors = mixer.to_actuators([0.0, 0.0, 0.1, -1.0])
    np.testing.assert_allclose(motors[:2], [0.0, 0.2], atol=1e-15)


def test_upper_rotor_speeds_up_with_a_positive_differential():
    _, motors = mixer.to_actuators([0.0, 0.0, 0.5, 0.2])
    np.testing.assert_allclose(motors[:2], [0.6, 0.4], atol=1e-15)
    assert np.mean(motors[:2]) == pytest.approx(0.5)  # the throttle a log reader takes


def test_gimbal_servos_are_the_first_two_channels():
    servos, _ = mixer.to_actuators([0.25, -0.75, 0.5, 0.0])
    np.testing.assert_allclose(servos[:2], [0.25, -0.75])


def test_stopped_motors_read_as_zero_throttle():
    u = mixer.to_inputs(np.full(8, np.nan), np.full(12, np.nan))
    np.testing.assert_array_equal(u, [0.0, 0.0, 0.0, 0.0])


def test_a_non_finite_command_is_refused():
    with pytest.raises(ValueError, match="finite command"):
        mixer.to_actuators([0.0, np.nan, 0.5, 0.0])
