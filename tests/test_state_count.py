"""The OCP's battery state count (NMPCConfig.battery_rc_states): the report's 14-state OCP on the
16-state plant, the default unchanged, and the bench's side-by-side keys."""

import json

import numpy as np
import pytest

from energympc.bench.case import benchmark_case, recovery_time_s
from energympc.control.nmpc import NMPCConfig, NMPCController
from energympc.errors import InputError
from energympc.simulation import simulate
from energympc.simulation.compiled import simulate_compiled
from energympc.simulation.manoeuvres import get_manoeuvre
from energympc.vehicle import model as M
from energympc.vehicle.parameters import load_params


@pytest.fixture(scope="module")
def case():
    params = load_params()
    x0, ref = benchmark_case(params)
    return x0, ref, NMPCConfig.from_constraints(), params


def test_config_option_is_structural_and_checked(case):
    cfg = case[2]
    assert cfg.battery_rc_states == M.MAX_RC and cfg.nx == M.NX == 16
    assert cfg.replace(battery_rc_states=0).nx == 14
    assert "battery_rc_states" in NMPCConfig.STRUCTURAL
    for bad in (-1, 3, 1.5, True, "2"):
        with pytest.raises(InputError, match="battery_rc_states"):
            cfg.replace(battery_rc_states=bad)
    ctrl = NMPCController(cfg, params=case[3])
    assert ctrl.ocp.nx == 16
    ctrl.update_tuning(battery_rc_states=0)  # structural: rebuilt on the 14-state model
    assert ctrl.ocp.nx == 14 and ctrl.ocp.nw == 26 * 14 + 25 * 4


def test_reduced_model_is_the_full_one_with_rc_voltages_at_zero(case):
    """What the padding of a reduced plan claims: get_model(0) is get_model(2) at V_RC = 0."""
    x0, _, _, params = case
    pv = M.param_vector(params)
    u = M.hover_trim(pv, x0) + np.array([0.1, -0.05, 0.1, 0.02])
    full, red = M.get_model(M.MAX_RC), M.get_model(0)
    assert red.nx == 14
    x16 = x0.copy()
    x16[M.IRC] = 0.0
    f16 = np.asarray(full.f(x16, u, pv, np.zeros(3))).ravel()
    f14 = np.asarray(red.f(x16[:14], u, pv, np.zeros(3))).ravel()
    assert np.array_equal(f14, f16[:14])
    assert f16[M.IRC].min() > 0  # ... while the full pack's RC voltages charge under load
    assert float(red.voltage(x16[:14], u, pv)) == float(full.voltage(x16, u, pv))


@pytest.mark.parametrize("mode", ["rti", "converged"])  # the C loop; the Python SQP on the QP
def test_default_is_the_full_state_path(case, mode):
    """The default config and an explicit full battery state give bit-identical inputs and
    plans (the same solver); the 14-state OCP plans differently, on 14 states padded to 16."""
    x0, ref, cfg, params = case
    runs = {}
    for key, c in (("default", cfg), ("full", cfg.replace(battery_rc_states=M.MAX_RC)),
                   ("14", cfg.replace(battery_rc_states=0))):  # fmt: skip
        ctrl = NMPCController(c, solver="embedded", mode=mode, params=params)
        x = x0.copy()
        us, plans = [], []
        for k in range(3):
            u, info = ctrl.step(0.02 * k, x, ref)
            assert info["ok"], info["status"]
            us.append(u)
            plans.append(info["predicted_x"])
            x[3] += 0.01  # a roll rate appears
        runs[key] = (np.array(us), np.array(plans), info["ocp_nx"])
    assert np.array_equal(runs["default"][0], runs["full"][0])
    assert np.array_equal(runs["default"][1], runs["full"][1])
    assert runs["default"][2] == 16 and runs["14"][2] == 14
    assert runs["14"][1].shape == runs["default"][1].shape == (3, 26, 16)
    assert np.all(runs["14"][1][:, :, M.IRC] == 0.0)
    assert np.any(runs["default"][1][:, 1:, M.IRC] != 0.0)
    # same problem up to the RC polarisation: close, not equal
    du = np.max(np.abs(runs["14"][0] - runs["default"][0]))
    assert 0.0 < du < 0.05


def test_14_state_controller_flies_the_benchmark_case_on_the_16_state_plant(case):
    x0, ref, cfg, params = case
    ctrl = NMPCController(cfg.replace(battery_rc_states=0), params=params)
    res = simulate(ctrl, ref, 2.5, params, x0=x0)
    m = res.metrics
    assert m["controller_failures"] == 0
    assert m["final_position_error_m"] < 0.05
    assert recovery_time_s(res.df) < 1.5
    assert res.df["v_rc1_v"].abs().max() > 1e-3  # the plant's RC voltages are real ...
    assert res.steps[5]["ocp_nx"] == 14  # ... and the controller does without them
    # the compiled loop (plant state EMS_NX_PLANT = 16, controller EMS_NX = 14) is the same run
    b = simulate_compiled(ctrl, ref, 2.5, params, x0=x0)
    cols = [c for c in res.df.columns if c != "ground_contact"]
    assert np.max(np.abs(res.df[cols].to_numpy() - b.df[cols].to_numpy())) < 1e-9
    assert np.max(np.abs(res.steps[10]["predicted_x"] - b.steps[10]["predicted_x"])) < 1e-9


def test_14_state_controller_relocates_to_the_target(case):
    params = case[3]
    man = get_manoeuvre("relocate_2m")
    ctrl = NMPCController(case[2].replace(battery_rc_states=0), params=params)
    res = simulate_compiled(ctrl, man.reference(), man.duration_s, params, x0=man.x0(params))
    assert res.metrics["controller_failures"] == 0
    assert res.metrics["final_position_error_m"] < man.tolerance_m
    assert res.df["pn_m"].iloc[-1] == pytest.approx(2.0, abs=man.tolerance_m)


def test_bench_battery_states_json_has_the_side_by_side_keys(capsys):
    from energympc.cli import main

    assert main(["bench", "--battery-states", "--quick", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    c = r["battery_state_count"]
    assert (c["nx_full"], c["nx_reduced"], r["embedded_rti_nx"]) == (16, 14, 16)
    assert set(c["variants"]) == {"16", "14"}
    for nx, v in c["variants"].items():
        assert v["nx"] == int(nx) and v["steps"] == 48  # 2 closed loops x 24 warm steps
        for k in ("median_ms", "p90_ms", "p99_ms", "prep_median_ms", "feedback_median_ms"):
            assert np.isfinite(v[k]) and v[k] > 0
        assert v["median_ms"] <= v["p90_ms"] <= v["p99_ms"]
        assert v["failures"] == 0
    a, b = c["variants"]["16"], c["variants"]["14"]
    assert c["ratio"]["median"] == pytest.approx(a["median_ms"] / b["median_ms"], rel=1e-12)
    assert r["rti_state_ratio_median"] == c["ratio"]["median"]
    assert r["rti_full_state_median_ms"] == a["median_ms"]
    assert r["rti_14_state_median_ms"] == b["median_ms"]
    rows = c["battery_rows"]  # the 16-state OCP with its battery rows active, alongside
    assert (rows["nx"], rows["steps"], rows["failures"]) == (16, 48, 0)
    assert 0 < rows["rows_active_steps"] <= rows["steps"]
    assert rows["ratio"]["median"] == pytest.approx(rows["median_ms"] / b["median_ms"], rel=1e-12)
    assert r["rti_battery_rows_ratio_median"] == rows["ratio"]["median"]
    assert r["rti_battery_rows_median_ms"] == rows["median_ms"]


@pytest.mark.parametrize("rc", [2, 0])
def test_the_c_rti_step_reports_the_unpacked_plan(case, rc):
    """The C RTI's predicted_x/u/t (views of one copy of the plan) are ocp.unpack's, padded to
    the plant's 16 columns, and keep their values when the next step overwrites the plan."""
    x0, ref, cfg, params = case
    ctrl = NMPCController(cfg.replace(battery_rc_states=rc), params=params)
    first = ctrl.step(0.0, x0, ref)[1]
    kept = first["predicted_x"].copy(), first["predicted_u"].copy()
    infos = [first] + [ctrl.step(0.02 * k, x0, ref)[1] for k in (1, 2)]
    X, U = ctrl.ocp.unpack(ctrl.solver.plan)
    assert np.array_equal(infos[-1]["predicted_x"], ctrl.pad_plan_states(X))
    assert np.array_equal(infos[-1]["predicted_u"], U)
    assert infos[-1]["predicted_x"].shape == (ctrl.ocp.N + 1, M.NX)
    assert np.allclose(infos[-1]["predicted_t"], 0.04 + ctrl.ocp.node_times(cfg.h), atol=0)
    assert np.array_equal(first["predicted_x"], kept[0])  # not the C loop's buffer
    assert np.array_equal(first["predicted_u"], kept[1])


def test_the_battery_rows_of_the_full_state_see_the_rc_sag_that_the_14_state_does_not(case):
    """The QP's voltage rows use the OCP's own model: the 16-state plan predicts the measured RC
    voltages' sag (a lower loaded cell voltage at the same hover state), the 14-state plan the
    pack without them (its model holds V_RC at 0); both hold their rows."""
    _, ref, cfg, params = case
    x = M.hover_state(params, 40.0, (0.0, 0.0, -1.0))  # RC voltages of steady hover
    assert x[M.IRC].min() > 0
    v = {}
    for n in (M.MAX_RC, 0):
        ctrl = NMPCController(cfg.replace(battery_rc_states=n, v_min_cell_v=3.5), params=params)
        _, info = ctrl.step(0.0, x, ref)
        assert info["ok"] and "throttle_cap" not in info  # rows, not a throttle bound
        v[n] = info["v_cell_plan_min"]
        assert v[n] + info["battery_slack_v"] >= 3.5 - 1e-9
    sag = float(np.sum(x[M.IRC])) / float(params.battery["cells"])
    assert v[M.MAX_RC] < v[0] - 0.5 * sag
