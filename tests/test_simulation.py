"""Closed-loop simulator: exact input delay, rates, ground contact, wind, mismatch, sanitising,
metrics."""

import math

import numpy as np
import pytest
from conftest import ideal_supply

from energympc.control.reference import SetPoint
from energympc.errors import InputError
from energympc.simulation import Wind, initial_state, simulate
from energympc.vehicle.mismatch import Mismatch
from energympc.vehicle.model import hover_trim, param_vector, throttle_for_thrust

P = ideal_supply()  # not the battery under test here (conftest.ideal_supply)
PV = param_vector(P)
TRIM = hover_trim(PV)
HOLD = SetPoint((0.0, 0.0, -1.0))


class Script:
    """Open-loop controller: ``fn(t) -> u``; records the times it was called."""

    name = "script"

    def __init__(self, fn):
        self.fn, self.calls = fn, []

    def reset(self, x0, t0=0.0):
        self.calls.clear()

    def step(self, t, x, ref):
        self.calls.append(t)
        return np.asarray(self.fn(t), float), {"status": "ok"}


def step_at(t_step, dF):
    def fn(t):
        u = TRIM.copy()
        if t >= t_step - 1e-12:
            u[2] = dF
        return u

    return fn


def test_input_delay_is_exact_not_rounded_to_the_plant_grid():
    """A throttle step commanded at 0.1 s reaches the plant at 0.128 s, inside a 5 ms plant step:
    the vertical velocity at 0.130 s is exactly 2 ms of the new acceleration."""
    dF = 0.6
    res = simulate(Script(step_at(0.1, dF)), HOLD, 0.2, P, delay_s=0.028)
    df = res.df.set_index(res.df["t_s"].round(6))
    assert df.loc[0.125, "dF"] == pytest.approx(TRIM[2])
    assert df.loc[0.130, "dF"] == pytest.approx(dF)
    assert df.loc[0.125, "vd_mps"] == pytest.approx(0.0, abs=1e-12)
    c = P.data["thrust_n"]
    T = -(c["c2"] * dF**2 + c["c1"] * dF + c["c0"])
    a_up = T / P.mass_kg - P.gravity_mps2
    assert df.loc[0.130, "vd_mps"] == pytest.approx(-a_up * 0.002, rel=1e-6)
    # Without delay, the command acts from the control instant itself.
    res0 = simulate(Script(step_at(0.1, dF)), HOLD, 0.2, P, delay_s=0.0)
    df0 = res0.df.set_index(res0.df["t_s"].round(6))
    assert df0.loc[0.105, "vd_mps"] == pytest.approx(-a_up * 0.005, rel=1e-6)


def test_controller_called_at_the_control_rate():
    ctl = Script(lambda t: TRIM)
    res = simulate(ctl, HOLD, 1.0, P, plant_rate_hz=200, control_rate_hz=50)
    assert len(ctl.calls) == 50 and len(res.controls) == 50
    np.testing.assert_allclose(np.diff(ctl.calls), 0.02)
    assert len(res.df) == 201
    ctl = Script(lambda t: TRIM)
    simulate(ctl, HOLD, 1.0, P, plant_rate_hz=400, control_rate_hz=100)
    assert len(ctl.calls) == 100


@pytest.mark.parametrize(
    "kw",
    [
        dict(plant_rate_hz=200, control_rate_hz=60),
        dict(plant_rate_hz=50, control_rate_hz=100),
        dict(control_rate_hz=0.0),
    ],  # fmt: skip
)
def test_rate_ratio_must_be_a_positive_integer(kw):
    with pytest.raises(InputError, match="integer multiple"):
        simulate(Script(lambda t: TRIM), HOLD, 1.0, P, **kw)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_duration_must_be_positive(bad):
    with pytest.raises(InputError, match="duration"):
        simulate(Script(lambda t: TRIM), HOLD, bad, P)


def test_free_fall_lands_and_stays_on_the_ground():
    idle = TRIM.copy()
    idle[2] = 0.0
    h = 1.0
    res = simulate(Script(lambda t: idle), HOLD, 1.5, P, x0=initial_state(P, (0.0, 0.0, -h)),
                   u0=idle)  # fmt: skip
    df = res.df
    assert res.metrics["ground_contact"]
    assert df["pd_m"].max() <= 0.0  # never below ground
    landed = df[df["ground_contact"]]
    t_land = landed["t_s"].iloc[0]
    assert t_land == pytest.approx(math.sqrt(2 * h / P.gravity_mps2), abs=0.01)  # 0.45 s
    assert (df.loc[df["t_s"] > t_land + 0.01, "pd_m"] == 0.0).all()
    assert (df.loc[df["t_s"] > t_land + 0.01, "vd_mps"] == 0.0).all()
    # Impact speed: sqrt(2 g h) (drag slows it by well under 1 %).
    assert res.metrics["max_ground_impact_mps"] == pytest.approx(math.sqrt(2 * 9.81 * h), rel=0.02)


def test_vehicle_can_take_off_from_the_ground():
    res = simulate(Script(step_at(0.0, 0.6)), SetPoint((0, 0, -1)), 1.0, P,
                   x0=initial_state(P, (0.0, 0.0, 0.0)))  # fmt: skip
    assert res.df["pd_m"].iloc[-1] < -0.1


def test_wind_blows_from_the_given_direction_with_gusts_of_the_given_std():
    w = Wind(5.0, 45.0)
    np.testing.assert_allclose(w.mean_velocity_mps, -5.0 * np.array([0.5**0.5, 0.5**0.5, 0.0]))
    sample = Wind(5.0, 90.0, gust_std_mps=1.0).sampler(0.005, seed=1)
    v = np.array([sample() for _ in range(40000)])
    np.testing.assert_allclose(v[:, 1].mean(), -5.0, atol=0.15)  # from the East: blows West
    assert v[:, 0].std() == pytest.approx(1.0, rel=0.15)
    # Drag pushes a still vehicle downwind under the trim input.
    res = simulate(Script(lambda t: TRIM), HOLD, 0.5, P, wind=Wind(5.0, 0.0))
    assert res.df["pn_m"].iloc[-1] < -1e-3 and abs(res.df["pe_m"].iloc[-1]) < 1e-9
    with pytest.raises(InputError):
        Wind(-1.0, 0.0)


def test_plant_runs_on_mismatched_parameters():
    plant = Mismatch.scaled(mass=1.25).apply(P)
    res = simulate(Script(lambda t: TRIM), HOLD, 0.5, P, plant_params=plant)
    # Trim thrust m_nom g holds only 80 % of the heavier plant: a = g (1 - 1/1.25) downward.
    a = res.df.loc[res.df["t_s"].round(6) == 0.1, "vd_mps"].iloc[0] / 0.1  # before drag builds
    assert a == pytest.approx(P.gravity_mps2 * (1 - 1 / 1.25), rel=1e-3)
    assert Mismatch.parse("mass=1.1,thrust_n.c2=0.9").factors["thrust_n.c2"] == 0.9
    with pytest.raises(InputError):
        Mismatch.parse("mass=abc")


def test_non_finite_commands_never_reach_the_actuators():
    def fn(t):
        return np.array([np.nan, 0.0, np.inf, 0.0]) if t > 0.1 else np.array([5.0, -5.0, 2.0, 0.0])

    res = simulate(Script(fn), HOLD, 0.3, P, delay_s=0.0)
    u = res.df[["dR", "dP", "dF", "dFdiff"]].to_numpy()
    assert np.all(np.isfinite(u))
    assert u.min() >= -1.0 and u.max() <= 1.0
    assert res.controls["sanitised"].sum() == len(res.controls) - 6


def test_metrics_settling_and_battery_bookkeeping():
    # A vehicle held still 2 cm off the reference for the whole run never "settles" at 1 cm
    # but does at 5 cm from the start.
    ref = SetPoint((0.02, 0.0, -1.0))
    res = simulate(
        Script(lambda t: TRIM), ref, 1.0, P, x0=initial_state(P), position_tolerance_m=0.01
    )
    assert math.isnan(res.metrics["settling_time_s"])
    res = simulate(Script(lambda t: TRIM), ref, 1.0, P, x0=initial_state(P))
    m = res.metrics
    assert m["settling_time_s"] == 0.0
    assert m["final_position_error_m"] == pytest.approx(0.02)
    assert m["duration_s"] == pytest.approx(1.0)
    I_hover = res.df["current_a"].iloc[0]
    assert m["mean_current_a"] == pytest.approx(I_hover) and m["peak_current_a"] == pytest.approx(
        I_hover
    )
    assert m["charge_used_mah"] == pytest.approx(I_hover * 1.0 / 3.6, rel=1e-9)
    assert throttle_for_thrust(P.mass_kg * P.gravity_mps2, PV) == pytest.approx(TRIM[2])
