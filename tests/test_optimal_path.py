"""The open-loop optimum as the NMPC's reference (planner + tracker, issue 10 item 4): the
trajectory reference, the optimum's cache in a study folder, and the closed loop along it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from energympc.control.reference import Trajectory
from energympc.errors import InputError
from energympc.simulation.manoeuvres import get_manoeuvre
from energympc.studies import optimum as optimum_module
from energympc.studies.comparisons import cached_optimum, optimal_path_point
from energympc.studies.optimum import OptimumNLP, optimum_for_manoeuvre
from energympc.studies.spec import StudySpec
from energympc.vehicle.parameters import load_params


def _line(n=6, T=5.0):
    t = np.linspace(0.0, T, n)
    X = np.zeros((n, 16))
    X[:, 6] = np.linspace(0.0, 2.0, n)  # north, at 0.4 m/s
    X[:, 0] = 2.0 / T
    X[:, 8] = -1.0
    X[:, 9] = 1.0
    X[-1, 9:13] = [np.cos(0.2), 0.0, 0.0, np.sin(0.2)]  # a yaw at the end
    return t, X


def test_trajectory_reference_interpolates_and_rests_after_the_end():
    t, X = _line()
    ref = Trajectory(t, X)
    S = ref.states(t)
    assert np.allclose(S, X[:, :13])  # exact at the samples (battery columns dropped)
    mid = ref.states(np.linspace(0, 5, 101))
    assert np.allclose(np.linalg.norm(mid[:, 9:13], axis=1), 1.0)  # unit quaternions between
    after = ref.states([7.0])[0]
    assert np.allclose(after[0:6], 0.0) and np.allclose(after[6:13], X[-1, 6:13])
    assert np.allclose(ref.states([-1.0])[0], X[0, :13])


@pytest.mark.parametrize("bad", ["times", "shape", "nan"])
def test_trajectory_reference_refuses_bad_input(bad):
    t, X = _line()
    if bad == "times":
        t = t[::-1]
    elif bad == "shape":
        X = X[:, :10]
    else:
        X[2, 7] = np.nan
    with pytest.raises(InputError):
        Trajectory(t, X, source="test")


def test_optimum_is_cached_in_the_study_folder(tmp_path, monkeypatch):
    calls = []
    t, X = _line()

    def fake(man, params, soc, nodes=25):  # counts the solves; a labelled fake optimum
        calls.append(soc)
        return {"energy_wh": 0.3 + 1e-3 * len(calls), "t_s": t, "X": X, "U": np.zeros((5, 4))}

    monkeypatch.setattr(optimum_module, "optimum_for_manoeuvre", fake)
    man, params = get_manoeuvre("relocate_2m"), load_params()
    a = cached_optimum(man, params, 100.0, 25, tmp_path)
    b = cached_optimum(man, params, 100.0, 25, tmp_path)
    assert len(calls) == 1 and b["energy_wh"] == a["energy_wh"]
    assert np.array_equal(b["X"], X)
    (f,) = tmp_path.glob("optimum-*.json")  # the 100 % one
    cached_optimum(man, params, 60.0, 25, tmp_path)  # another SOC: another key
    assert len(calls) == 2 and len(list(tmp_path.glob("optimum-*.json"))) == 2
    f.write_text("{not json")  # damaged: solved again
    cached_optimum(man, params, 100.0, 25, tmp_path)
    assert len(calls) == 3 and json.loads(f.read_text())["energy_wh"] > 0


def test_nmpc_along_the_optimum_path_gets_close_to_the_optimum_above_hover():
    """relocate_2m at 100 % SOC: the tracking NMPC flown along the open-loop optimum (a coarse
    one here, 10 intervals) reaches the target, spends more than the optimum (it is a feedback
    loop on the same model) and less than the optimum plus half its use above hover."""
    params = load_params()
    man = get_manoeuvre("relocate_2m")
    opt = optimum_for_manoeuvre(man, params, nlp=OptimumNLP(10))
    assert opt["energy_wh"] is not None
    p = optimal_path_point(StudySpec("relocate_2m"), opt, man)
    above = opt["energy_wh"] - opt["hover_energy_wh"]
    assert p["reached"] and p["final_position_error_m"] < man.tolerance_m
    assert opt["energy_wh"] - 1e-6 < p["energy_wh"] < opt["energy_wh"] + 0.5 * above
    assert p["tracking_rms_m"] > 0.5  # far from the manoeuvre's step: the price in tracking
