"""The energy budget's governor (energympc/control/budget.py): its arithmetic, a budgeted flight
that holds its budget, and the budget front's monotonicity (issue 18, build 5)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from energympc.control.budget import (
    PRICE_MAX_PER_WH,
    EnergyBudget,
    budget_eps_wh,
    next_price,
)
from energympc.errors import InputError
from energympc.vehicle import model as M
from energympc.vehicle.parameters import load_params


def test_eps_is_the_budget_left_minus_the_hover_reserve_after_the_horizon():
    # 0.4 Wh budget, 0.1 used, 0.001 committed; 2 s horizon from t = 1 s of a 5 s flight at 72 W:
    # the reserve is 72 W x 2 s = 0.04 Wh
    eps = budget_eps_wh(0.4, 0.1, 0.001, 1.0, 5.0, 2.0, 72.0)
    assert eps == pytest.approx(0.4 - 0.1 - 0.001 - 0.04, abs=1e-15)
    # the horizon reaches 1 s past the end: the hover there is credited, not reserved
    eps_end = budget_eps_wh(0.4, 0.3, 0.0, 4.0, 5.0, 2.0, 72.0)
    assert eps_end == pytest.approx(0.4 - 0.3 + 0.02, abs=1e-15)


def test_price_is_dual_ascent_clipped_to_its_range():
    assert next_price(0.0, -0.01) == 0.0
    assert next_price(100.0, 0.001) == pytest.approx(110.0)
    assert next_price(100.0, -0.001) == pytest.approx(90.0)
    assert next_price(PRICE_MAX_PER_WH, 1.0) == PRICE_MAX_PER_WH


def test_energy_used_is_the_trapezoid_of_the_model_power_under_the_command_sent():
    params = load_params()
    b = EnergyBudget(1.0, 5.0, params)
    pv = M.param_vector(params)
    x = M.hover_state(params, 80.0)
    u = M.hover_trim(pv, x)
    p_w = b.power_w(x, u)
    assert 200.0 < p_w < 300.0  # hover: ~17 A from a 4S pack
    b.measured(0.0, x)  # nothing sent yet: nothing used
    assert b.used_wh == 0.0
    b.sent(0.0, x, u)
    b.measured(0.5, x)
    b.sent(0.5, x, u)
    b.measured(1.0, x)
    assert b.used_wh == pytest.approx(p_w * 1.0 / 3600.0, rel=1e-12)
    # eps at t = 1 s: the budget left, the hover reserve over 5 - 1 - 2 = 2 s
    assert b.eps_wh(1.0, x, 2.0) == pytest.approx(1.0 - p_w / 3600.0 - 2.0 * p_w / 3600.0,
                                                  rel=1e-9)  # fmt: skip
    b.reset()
    assert b.used_wh == 0.0 and b.price == 0.0


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan, True, "1"])
def test_a_bad_budget_is_an_input_error_naming_the_option(bad):
    with pytest.raises(InputError, match="--energy-budget-wh"):
        EnergyBudget(bad, 5.0, load_params())


def test_budget_front_monotone_and_its_rises():
    from energympc.studies.sweep import budget_front

    df = pd.DataFrame({"budget_wh": [np.nan, 0.36, 0.37, 0.365],
                       "energy_wh": [0.38, 0.361, 0.369, 0.366],
                       "tracking_rms_m": [0.76, 0.82, 0.77, 0.79],
                       "budget_held": [np.nan, False, True, True]})  # fmt: skip
    f = budget_front(df)
    assert f["monotone"] and f["rms_rises_m"] == []
    assert f["budget_wh"] == [0.36, 0.365, 0.37, None]
    assert f["budget_held"] == [False, True, True, None]
    df.loc[3, "tracking_rms_m"] = 0.75
    f = budget_front(df)
    assert not f["monotone"] and f["rms_rises_m"] == [pytest.approx(0.02)]


def _fly(budget_wh):
    from energympc.studies.point import base_task, run_point
    from energympc.studies.spec import StudySpec

    spec = StudySpec(manoeuvre="relocate_2m", method="budget", points=3).validate()
    task = {**base_task(spec), "task_id": "t", "kind": "sweep", "weight": 0.0}
    if budget_wh is not None:
        task["budget_wh"] = budget_wh
    return run_point(task)


def test_a_budgeted_flight_holds_its_budget_and_tracks_worse_than_tracking_only():
    """relocate_2m: a budget halfway between hover and the tracking-only run's energy is held
    (to 1 %), the target reached, on less than the tracking-only energy and a larger RMS."""
    track = _fly(None)
    hover = track["energy_wh"] - track["energy_wh_above_hover"]
    r = _fly(hover + 0.5 * track["energy_wh_above_hover"])
    assert r["reached"] and not r["failures"]
    assert r["energy_wh"] <= 1.01 * r["budget_wh"]
    assert r["energy_wh"] < track["energy_wh"]
    assert r["budget_slack_wh_max"] >= 0.0
    assert r["tracking_rms_m"] > track["tracking_rms_m"]


def test_budget_with_eps_or_a_weight_is_refused():
    from energympc.simulation.flight import FlightRequest, energy_weight

    assert energy_weight(FlightRequest()) == 0.3
    assert energy_weight(FlightRequest(energy_budget_wh=0.4)) == 0.0
    with pytest.raises(InputError, match="--w-energy"):
        energy_weight(FlightRequest(energy_budget_wh=0.4, w_energy=0.2))
