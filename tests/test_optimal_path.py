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
from energympc.studies.comparisons import (
    cached_optimum,
    optimal_path_point,
    optimal_path_reference,
)
from energympc.studies.optimum import OptimumNLP, optimum_for_manoeuvre
from energympc.studies.spec import StudySpec
from energympc.vehicle import quaternion as quat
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


@pytest.fixture(scope="module")
def coarse_optimum():
    """relocate_2m at 100 % SOC: the open-loop optimum of 10 intervals (one IPOPT solve)."""
    man = get_manoeuvre("relocate_2m")
    opt = optimum_for_manoeuvre(man, load_params(), nlp=OptimumNLP(10))
    assert opt["energy_wh"] is not None
    return man, opt


def test_nmpc_along_the_optimum_path_gets_close_to_the_optimum_above_hover(coarse_optimum):
    """relocate_2m at 100 % SOC: the tracking NMPC flown along the open-loop optimum (a coarse
    one here, 10 intervals) reaches the target, spends more than the optimum (it is a feedback
    loop on the same model) and less than the optimum plus half its use above hover."""
    man, opt = coarse_optimum
    p = optimal_path_point(StudySpec("relocate_2m"), opt, man)
    above = opt["energy_wh"] - opt["hover_energy_wh"]
    assert p["reached"] and p["final_position_error_m"] < man.tolerance_m
    assert opt["energy_wh"] - 1e-6 < p["energy_wh"] < opt["energy_wh"] + 0.5 * above
    assert p["tracking_rms_m"] > 0.5  # far from the manoeuvre's step: the price in tracking


@pytest.mark.parametrize(("mass_factor", "plant_rate_hz"),
                         [(0.99, None), (1.01, None), (1.0, 400.0)],
                         ids=["mass_x0.99", "mass_x1.01", "plant_400hz"])  # fmt: skip
def test_the_optimum_path_flight_is_robust_to_the_plant(coarse_optimum, mass_factor,
                                                        plant_rate_hz):  # fmt: skip
    """Issue 18, must-show 7: the same path, controller and optimum flown on a plant 1 % lighter
    or heavier than the model, or stepped at 400 Hz instead of 200: the target is reached and the
    energy above the flown plant's hover stays within the optimum's use above hover plus half of
    it, (E - E_hover) < 1.5 (E_opt - E_hover), as in the nominal test above."""
    man, opt = coarse_optimum
    params = load_params()
    plant = params.replace(mass_kg=params.mass_kg * mass_factor) if mass_factor != 1.0 else None
    p = optimal_path_point(StudySpec("relocate_2m"), opt, man, plant_params=plant,
                           plant_rate_hz=plant_rate_hz)  # fmt: skip
    above = opt["energy_wh"] - opt["hover_energy_wh"]
    assert p["reached"] and p["final_position_error_m"] < man.tolerance_m
    assert p["energy_wh_above_hover"] < 1.5 * above
    if plant is not None:  # the mismatch is real: the heavier plant draws more, the lighter less
        assert (p["energy_wh"] - opt["energy_wh"]) * (mass_factor - 1.0) > 0


def test_the_path_reference_tilts_the_thrust_along_the_paths_acceleration():
    """The path reference's attitude is the path's own: at the manoeuvre's yaw (0 here), the body
    z axis along g - a (a = dv/dt of the path), level at both ends, whatever attitude the
    optimum carried (here a yaw spin); the body pitch rate is d(theta)/dt."""
    man = get_manoeuvre("relocate_2m")
    t = np.linspace(0.0, 5.0, 21)
    s, ds = 3 * (t / 5) ** 2 - 2 * (t / 5) ** 3, (6 * t / 25 - 6 * t**2 / 125)
    X = np.zeros((t.size, 16))
    X[:, 6], X[:, 0], X[:, 8] = 2.0 * s, 2.0 * ds, -1.0
    X[:, 9], X[:, 12], X[:, 5] = np.cos(t), np.sin(t), 2.0  # the optimum's attitude: ignored
    ref, offset = optimal_path_reference({"t_s": t, "X": X}, man, 9.81)
    S = ref.states(t)
    assert np.allclose(offset, 0.0) and np.allclose(S[:, 6:9], X[:, 6:9])
    acc = np.gradient(S[:, 0:3], t, axis=0)
    acc[[0, -1]] = 0.0
    for k in range(t.size):
        z_b = quat.rotation_matrix(S[k, 9:13])[:, 2]
        want = np.array([0.0, 0.0, 9.81]) - acc[k]
        assert np.allclose(z_b, want / np.linalg.norm(want), atol=1e-12)
    assert np.allclose(S[[0, -1], 9:13], [1.0, 0.0, 0.0, 0.0])
    assert np.abs(quat.to_euler(S[:, 9:13])[:, 2]).max() < 1e-12  # the manoeuvre's yaw
    pitch = quat.to_euler(S[:, 9:13])[:, 1]
    assert pitch[3] < -0.01 and pitch[-4] > 0.01  # nose down to speed up north, up to stop
    assert np.allclose(S[:, 4], np.gradient(pitch, t), atol=1e-12)


def test_the_optimum_path_flight_ignores_the_optimums_free_yaw(coarse_optimum):
    """The optimum's energy does not fix its yaw (a flat valley: IPOPT's yaw is where its
    iterates went; a plan spinning 180 deg in 0.5 s is found from another start and flew at
    69 A). The path flight tracks the optimum's positions and velocities with their own tilt at
    the manoeuvre's yaw: the same optimum with a yaw excursion through 180 deg flies the same."""
    man, opt = coarse_optimum
    spun = dict(opt)
    t_s, X = np.asarray(opt["t_s"], float), np.array(opt["X"], float)
    T = t_s[-1]
    yaw = np.pi * np.sin(np.pi * t_s / T) ** 2  # 0 -> 180 deg -> 0
    X[:, 9:13] = np.column_stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)])
    X[:, 5] = np.pi**2 / T * np.sin(2 * np.pi * t_s / T)  # its yaw rate [rad/s]
    spun["X"] = X
    spec = StudySpec("relocate_2m")
    a, b = optimal_path_point(spec, opt, man), optimal_path_point(spec, spun, man)
    assert b["reached"] and b["peak_current_a"] < 1.2 * a["peak_current_a"]
    assert b["energy_wh"] == pytest.approx(a["energy_wh"], rel=1e-9, abs=0.0)
    above = opt["energy_wh"] - opt["hover_energy_wh"]
    assert b["energy_wh_above_hover"] < 1.5 * above
