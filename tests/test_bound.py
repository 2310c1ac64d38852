"""The convex lower bound: a valid under-estimator, lossless, and below real closed-loop runs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from energympc.cli import main
from energympc.errors import InputError
from energympc.simulation.manoeuvres import get_manoeuvre
from energympc.studies.bound import (
    BoundProblem,
    convex_underestimator,
    curve_underestimator,
    problem_for_manoeuvre,
    solve_bound,
)
from energympc.studies.measures import current_at, hover_use, thrust_at
from energympc.vehicle.parameters import load_params


def test_underestimator_is_below_the_curve_convex_and_nondecreasing():
    params = load_params()
    est = curve_underestimator(params, "charge", 100.0)
    d = np.linspace(0, 1, 50001)  # finer than the construction grid
    t, i = thrust_at(params, d), current_at(params, d)
    e = est(t)
    assert np.all(e <= i + 1e-12)
    assert np.max(i - e) < 0.05  # tight: within 50 mA of a 0.4-70 A curve
    assert np.all(np.diff(e) >= -1e-12)
    # convexity on an evenly spaced thrust grid (T(dF) is not linear: second differences over
    # the throttle grid say nothing about convexity in T)
    eu = est(np.linspace(t.min(), t.max(), 5001))
    assert np.all(np.diff(eu, 2) >= -1e-9)


def test_underestimator_of_a_nonconvex_curve_stays_below_it():
    t = np.linspace(0, 10, 2001)
    f = 2 + np.sin(t) + 0.1 * t**2  # neither convex nor monotone
    est = convex_underestimator(t, f)
    assert np.all(est(t) <= f + 1e-9)
    assert np.all(np.diff(est(t)) >= -1e-12)


def test_hover_bound_is_the_hover_draw_by_jensen():
    """At rest at start and end, the mean thrust is m g; with current convex in thrust the bound
    is the hover draw, up to the documented allowances (drag, final speed, curve shift)."""
    params = load_params()
    prob = BoundProblem((0, 0, -1), (0, 0, -1), 5.0)
    b = solve_bound(prob, params, v_cap_mps=0.5, end_speed_mps=0.0)  # allowances ~0
    hov = hover_use(params, 5.0)
    # energy: the power of a thrust does not depend on the pack state. (The charge bound uses a
    # rested pack, the highest voltage and so the lowest current; hover_use starts from the RC
    # voltages of steady hover, ~4 % more current: the charge bound sits that much lower.)
    assert 0.995 * hov["energy_wh"] < b["energy_wh"] <= hov["energy_wh"]
    assert b["charge_mah"] <= hov["charge_mah"]
    loose = solve_bound(prob, params)  # default class: v <= 4 m/s, final speed <= 0.2 m/s
    assert loose["charge_mah"] < b["charge_mah"]
    assert b["charge_mah_lossless_gap_n"] < 1e-4  # |F| = Gamma at the optimum: lossless


def test_a_tighter_tilt_cone_or_target_out_of_reach_is_reported():
    params = load_params()
    far = BoundProblem((0, 0, -1), (30, 0, -1), 2.0)  # 30 m in 2 s: beyond thrust/tilt/speed
    with pytest.raises(InputError, match="relaxation"):
        solve_bound(far, params)


def test_bound_is_below_closed_loop_runs_that_reach_the_target():
    """PID runs of the shipped manoeuvres (the NMPC ones are checked in test_pareto)."""
    from energympc.control.pid import CascadedPID
    from energympc.simulation import simulate

    params = load_params()
    for mid in ("relocate_2m", "climb_1m_wind"):
        man = get_manoeuvre(mid)
        res = simulate(CascadedPID(params), man.reference(), man.duration_s, params,
                       x0=man.x0(params), wind=man.wind_model())  # fmt: skip
        m = res.metrics
        assert m["final_position_error_m"] <= man.tolerance_m and not m["ground_contact"]
        vz = res.df["vd_mps"].to_numpy()  # the runs are in the class the bound covers
        assert np.max(np.abs(vz)) <= 1.0 and abs(vz[-1]) <= 0.05
        b = solve_bound(problem_for_manoeuvre(man, params), params)
        assert b["charge_mah"] < m["charge_used_mah"]
        assert b["energy_wh"] < m["energy_used_wh"]


def test_bound_cli_json(capsys):
    assert main(["bound", "--manoeuvre", "hover", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["manoeuvre"] == "hover" and out["charge_mah"] > 0 and out["energy_wh"] > 0


def test_bound_cli_unknown_manoeuvre_is_one_line_exit_2(capsys):
    assert main(["bound", "--manoeuvre", "nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert "unknown manoeuvre 'nope'" in err and "\n" not in err


def test_bound_reaches_hover_without_drag_and_says_why_it_does_not_with_it():
    """Start and end at rest at the same height: the average upward thrust is the weight less
    what the relaxation may carry otherwise (upward drag, a final vertical speed). Without both
    the bound is the hover energy (Jensen, up to the under-estimator's gap at m g)."""
    params = load_params()
    prob = BoundProblem((0, 0, -1), (0, 0, -1), 5.0)
    still = solve_bound(prob, params.replace(**{"aero.drag_area_m2": 0.0}), end_speed_mps=0.0)
    hf = still["hover_floor"]
    assert hf["at_least_hover"] and hf["reason"] is None and hf["weight_relief_n"] == 0
    assert still["energy_wh"] == pytest.approx(still["hover_energy_wh"], rel=5e-4)
    b = solve_bound(problem_for_manoeuvre(get_manoeuvre("relocate_2m"), params), params)
    hf = b["hover_floor"]
    assert hf["starts_and_ends_at_rest_same_height"] and not hf["at_least_hover"]
    assert "drag" in hf["reason"] and hf["weight_relief_drag_n"] > 0
    # tight: the allowances (0.06 N of 10.2 N) cost < 1.5 % of the hover energy
    assert 0.985 * b["hover_energy_wh"] < b["energy_wh"] < b["hover_energy_wh"]
    climb = solve_bound(problem_for_manoeuvre(get_manoeuvre("climb_1m"), params), params)
    assert "does not start at rest" in climb["hover_floor"]["reason"]


def test_bound_uses_the_initial_soc():
    params = load_params().replace(**{"battery.initial_soc_pct": 30.0})
    prob = problem_for_manoeuvre(get_manoeuvre("hover"), params)
    low = solve_bound(prob, params)
    high = solve_bound(prob, load_params())
    assert low["initial_soc_pct"] == 30.0
    assert low["charge_mah"] > high["charge_mah"]  # lower voltage: more current, same power
    assert low["hover_charge_mah"] > high["hover_charge_mah"]
    assert low["energy_wh"] == pytest.approx(high["energy_wh"], rel=1e-3)
