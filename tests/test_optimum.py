"""The achievable optimum (open-loop minimum energy, IPOPT): hover is the hover energy, moving
costs more than hovering, and it is below a closed-loop run and above the convex lower bound."""

from __future__ import annotations

import numpy as np
import pytest

from energympc.simulation.manoeuvres import get_manoeuvre
from energympc.studies.optimum import OptimumNLP, optimum_for_manoeuvre
from energympc.vehicle.parameters import load_params

N = 10  # 0.5 s intervals over 5 s: coarse, fast; the CLI and studies use 50


@pytest.fixture(scope="module")
def nlp():
    return OptimumNLP(N)


def test_hover_manoeuvre_gives_the_hover_energy(nlp):
    params = load_params()
    for soc in (100.0, 40.0):
        o = optimum_for_manoeuvre(get_manoeuvre("hover"), params, soc, nlp=nlp)
        assert o["energy_wh"] is not None
        # the final-speed tolerance (0.01 m/s) and the 0.1 m position tolerance are the only
        # freedom: a few 1e-4 relative at most; never more than the hover energy
        assert o["energy_wh"] == pytest.approx(o["hover_energy_wh"], rel=1e-3)
        assert o["soc_pct"] == soc
        assert o["final_position_error_m"] <= 0.1 + 1e-6


def test_relocation_costs_more_than_hover_and_less_than_a_closed_loop_run(nlp):
    from energympc.control.pid import CascadedPID
    from energympc.simulation import simulate
    from energympc.studies.bound import problem_for_manoeuvre as bound_problem
    from energympc.studies.bound import solve_bound

    params = load_params()
    man = get_manoeuvre("relocate_2m")
    o = optimum_for_manoeuvre(man, params, nlp=nlp)
    hover = optimum_for_manoeuvre(get_manoeuvre("hover"), params, nlp=nlp)
    assert o["energy_wh"] > hover["energy_wh"]  # moving 2 m costs something
    assert o["energy_wh"] > o["hover_energy_wh"] - 1e-3 * o["hover_energy_wh"]
    assert np.linalg.norm(o["X"][-1, 6:9] - [2.0, 0.0, -1.0]) <= man.tolerance_m + 1e-6
    assert np.all(o["X"][:, 8] <= 1e-6)  # above the ground
    run = simulate(CascadedPID(params), man.reference(), man.duration_s, params,
                   x0=man.x0(params))  # fmt: skip
    assert run.metrics["final_position_error_m"] <= man.tolerance_m
    assert o["energy_wh"] < run.metrics["energy_used_wh"]
    b = solve_bound(bound_problem(man, params), params)
    assert b["energy_wh"] <= o["energy_wh"]


def test_a_previous_optimum_is_a_start(nlp):
    """A caller's trajectory (here the optimum at another SOC) is resampled as a start; from
    it IPOPT lands on the same optimum (the hover manoeuvre: already optimal)."""
    params = load_params()
    man = get_manoeuvre("hover")
    first = optimum_for_manoeuvre(man, params, 80.0, nlp=nlp)
    again = optimum_for_manoeuvre(
        man, params, 80.0, nlp=nlp, starts=[("previous", first["t_s"], first["X"], first["U"])]
    )
    names = [r["start"] for r in again["starts"]]
    assert "previous" in names and "previous_nodes" in names
    prev = next(r for r in again["starts"] if r["start"] == "previous_nodes")
    assert prev["feasible"] and prev["energy_wh"] == pytest.approx(first["energy_wh"], rel=1e-6)
