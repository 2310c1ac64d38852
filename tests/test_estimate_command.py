"""Issue 19, Build 5 and "It must show" 1, 3 and 5: ``energympc estimate`` over a flight log and
over simulated draws, and its bad-input cases.

Every log here is SYNTHETIC, written by energympc's own writers (write_dataflash, write_ulog) into
tmp_path, with voltages from the battery package's model (the default cell).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from energympc.battery import BatteryParams, simulate_current_profile
from energympc.cli import main
from energympc.estimation import Estimate
from energympc.estimation.remaining import remaining_from_estimate, remaining_time_s
from energympc.io.dataflash import write_dataflash
from energympc.io.ulog import write_ulog

SOC0_PCT, CAP_AH, CELLS = 95.0, 3.0, 3


def _series(t_end=400.0, rest_s=30.0):
    """A synthetic flight: rest, then 40 s at 12 A / 20 s at 2 A, from SOC0_PCT (default cell)."""
    bp = BatteryParams.default().replace(n_series=CELLS, capacity_ah=CAP_AH)
    t = np.arange(0.0, t_end, 0.5)
    i = np.where(t < rest_s, 0.0, np.where(((t - rest_s) % 60) < 40, 12.0, 2.0))
    truth = simulate_current_profile(bp, t, i, soc0_pct=SOC0_PCT)
    return t, i, truth["voltage_v"].to_numpy(), truth["soc_pct"].to_numpy()


def _dataflash(path, params=None, *, current=True, battery=True):
    t, i, v, _ = _series()
    parm = [(0, k, float(x)) for k, x in (params or {}).items()]
    msgs = {"PARM": ("QNf", ["TimeUS", "Name", "Value"], parm)}
    us = [int(1e6 * (tk + 1)) for tk in t]
    if battery and current:
        msgs["BAT"] = ("Qff", ["TimeUS", "Volt", "Curr"], list(zip(us, v, i, strict=True)))
    elif battery:
        msgs["BAT"] = ("Qf", ["TimeUS", "Volt"], list(zip(us, v, strict=True)))
    else:
        msgs["ATT"] = ("Qff", ["TimeUS", "Roll", "Pitch"], [(u, 0.0, 0.0) for u in us])
    return write_dataflash(path, msgs)


def _ulog(path, params, current=None):
    t, i, v, _ = _series()
    cur = i if current is None else np.full_like(i, current)
    topic = {"timestamp": (1e6 * (t + 1)).astype(np.uint64), "voltage_v": v, "current_a": cur}
    return write_ulog(path, {"battery_status": topic}, params=params)


def _json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def _one_line_error(capsys, argv, *needles):
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's errors (energympc's parser: one line, status 2)
        code = e.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    for n in needles:
        assert n in err, err
    return err


# the log -------------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".log", ".bin"])
def test_ardupilot_log_capacity_from_the_log_and_traces(tmp_path, capsys, suffix):
    p = _dataflash(tmp_path / f"flight{suffix}", {"BATT_CAPACITY": 1000 * CAP_AH})
    out = tmp_path / "rep"
    d = _json(capsys, ["estimate", str(p), "--cells", str(CELLS), "--json", "--out", str(out)])
    assert f"capacity {CAP_AH:.1f} Ah from the log's BATT_CAPACITY" in d["notes"]
    assert d["from_log"]["capacity_ah"]["value"] == pytest.approx(CAP_AH)
    # the coulomb reference starts from the rest: the model's own OCV gives the true SOC back
    assert d["reference"]["initial_soc_pct"] == pytest.approx(SOC0_PCT, abs=0.5)
    assert set(d["estimators"]) == {"ekf", "px4", "ardupilot"}
    for f in d["estimators"].values():
        for k in ("max_soc_error_after_60s_pct", "innovation_rms_mv_per_cell", "resistance_ohm",
                  "remaining_time_to_reserve_s"):  # fmt: skip
            assert f[k] is not None and math.isfinite(f[k]), (k, f)
    ekf = pd.read_csv(out / "estimate_ekf.csv")
    assert {"t_s", "soc_pct", "soc_ref_pct", "v_rc1_v", "v_rc2_v", "innovation_v"} <= set(ekf)
    assert len(ekf) == d["samples"]
    assert "v_rc1_v" not in pd.read_csv(out / "estimate_px4.csv")  # no RC states there
    assert json.loads((out / "estimate.json").read_text())["estimators"] == d["estimators"]
    names = ("estimate_ekf.csv", "estimate_px4.csv", "estimate_ardupilot.csv", "estimate.json")
    assert sorted(d["written"]) == sorted(str(out / f) for f in names)


def test_coulomb_reference_follows_the_true_soc(tmp_path, capsys):
    p = _dataflash(tmp_path / "f.log", {"BATT_CAPACITY": 1000 * CAP_AH})
    _json(capsys, ["estimate", str(p), "--cells", "3", "--json", "--out", str(tmp_path / "o")])
    tr = pd.read_csv(tmp_path / "o" / "estimate_ardupilot.csv")
    t, _, _, soc = _series()
    true = np.interp(tr["t_s"], t - t[0], soc)
    assert np.max(np.abs(tr["soc_ref_pct"] - true)) < 0.5


def test_user_capacity_wins_over_the_log(tmp_path, capsys):
    p = _dataflash(tmp_path / "f.log", {"BATT_CAPACITY": 1000 * CAP_AH})
    d = _json(capsys, ["estimate", str(p), "--cells", "3", "--capacity-ah", "5", "--json",
                       "--estimators", "ardupilot"])  # fmt: skip
    assert d["pack"]["capacity_ah"] == 5.0 and "capacity_ah" not in d["from_log"]
    assert not any("BATT_CAPACITY" in n for n in d["notes"])
    assert list(d["estimators"]) == ["ardupilot"]


def test_pack_model_from_a_parameter_file(tmp_path, capsys):
    """--params: the file's pack (its cells and capacity) is the estimators' model; an option
    still wins over it."""
    import yaml

    from energympc.vehicle.parameters import load_params

    pack = tmp_path / "pack.yaml"
    params = load_params().replace(**{"battery.cells": 3, "battery.capacity_ah": 3.3})
    pack.write_text(yaml.safe_dump(params.to_dict()))
    p = _dataflash(tmp_path / "f.log", {"BATT_CAPACITY": 1000 * CAP_AH})
    d = _json(capsys, ["estimate", str(p), "--params", str(pack), "--json"])
    assert d["pack"] == {**d["pack"], "cells": 3, "capacity_ah": 3.3}
    assert any(str(pack) in n for n in d["notes"])
    d = _json(capsys, ["estimate", str(p), "--params", str(pack), "--capacity-ah", "2", "--json"])
    assert d["pack"]["capacity_ah"] == 2.0


def test_initial_soc_offset_starts_every_estimator_off(tmp_path, capsys):
    p = _dataflash(tmp_path / "f.log", {"BATT_CAPACITY": 1000 * CAP_AH})
    d = _json(capsys, ["estimate", str(p), "--cells", "3", "--initial-soc-offset", "30",
                       "--json", "--estimators", "ardupilot,px4"])  # fmt: skip
    ref0 = d["reference"]["initial_soc_pct"]
    # 95 + 30 leaves 0-100 %: applied the other way, and said so
    assert any("applied the other way" in n for n in d["notes"])
    a = d["estimators"]["ardupilot"]  # coulomb counting only: it keeps its start error
    assert a["soc_after_first_sample_pct"] == pytest.approx(ref0 - 30.0, abs=1e-6)
    assert a["max_soc_error_after_60s_pct"] == pytest.approx(30.0, abs=0.01)


def test_px4_ulog_cells_and_capacity_from_its_parameters(tmp_path, capsys):
    p = _ulog(tmp_path / "f.ulg", {"BAT1_N_CELLS": CELLS, "BAT1_CAPACITY": 1000.0 * CAP_AH,
                                   "BAT1_V_EMPTY": 3.5, "BAT1_V_CHARGED": 4.1})  # fmt: skip
    d = _json(capsys, ["estimate", str(p), "--json"])
    assert d["pack"]["cells"] == CELLS and d["pack"]["capacity_ah"] == pytest.approx(CAP_AH)
    assert "cells 3 from the log's BAT1_N_CELLS" in d["notes"]
    assert f"capacity {CAP_AH:.1f} Ah from the log's BAT1_CAPACITY" in d["notes"]
    assert d["from_log"]["px4_v_empty_cell_v"]["value"] == pytest.approx(3.5)


def test_estimate_text_output(tmp_path, capsys):
    p = _dataflash(tmp_path / "f.log", {"BATT_CAPACITY": 1000 * CAP_AH})
    assert main(["estimate", str(p), "--cells", "3", "--estimators", "ekf"]) == 0
    out = capsys.readouterr().out
    assert "capacity 3.0 Ah from the log's BATT_CAPACITY" in out and "\nekf " in out


# bad input: one line, exit 2 ----------------------------------------------------------------
def test_no_battery_records(tmp_path, capsys):
    p = _dataflash(tmp_path / "f.log", {"BATT_CAPACITY": 3000}, battery=False)
    _one_line_error(capsys, ["estimate", str(p), "--cells", "3"], str(p), "no BAT or CURR")


def test_log_with_no_current(tmp_path, capsys):
    p = _dataflash(tmp_path / "f.log", {"BATT_CAPACITY": 3000}, current=False)
    _one_line_error(capsys, ["estimate", str(p), "--cells", "3"], str(p), "Curr")


def test_ulog_with_no_current_sensor(tmp_path, capsys):
    p = _ulog(tmp_path / "f.ulg", {"BAT1_N_CELLS": 3, "BAT1_CAPACITY": 3000.0}, current=-1.0)
    _one_line_error(capsys, ["estimate", str(p)], str(p), "current_a")


def test_empty_file(tmp_path, capsys):
    p = tmp_path / "empty.log"
    p.write_bytes(b"")
    _one_line_error(capsys, ["estimate", str(p), "--cells", "3"], str(p), "empty")


def test_missing_file(tmp_path, capsys):
    p = tmp_path / "nope.ulg"
    _one_line_error(capsys, ["estimate", str(p)], str(p), "not found")


def test_no_capacity_anywhere_asks_for_it(tmp_path, capsys):
    p = _dataflash(tmp_path / "f.log", {"BATT_CAPACITY": 0})
    _one_line_error(capsys, ["estimate", str(p), "--cells", "3"], str(p), "--capacity-ah")


def test_no_cell_count_asks_for_it(tmp_path, capsys):
    p = _dataflash(tmp_path / "f.log", {"BATT_CAPACITY": 3000})
    _one_line_error(capsys, ["estimate", str(p)], str(p), "--cells")


@pytest.mark.parametrize("extra, needle", [
    (["--estimators", "ekf,kalman"], "--estimators"),
    (["--initial-soc-offset", "150"], "--initial-soc-offset"),
    (["--capacity-ah", "-1"], "--capacity-ah"),
    (["--capacity-ah", "nan"], "--capacity-ah"),
    (["--reserve-pct", "100"], "--reserve-pct"),
    (["--cells", "0"], "--cells"),
    (["--monte-carlo", "2"], "--monte-carlo"),
])  # fmt: skip
def test_bad_option_values(tmp_path, capsys, extra, needle):
    p = _dataflash(tmp_path / "f.log", {"BATT_CAPACITY": 3000})
    _one_line_error(capsys, ["estimate", str(p), "--cells", "3", *extra], needle)


def test_neither_log_nor_monte_carlo(capsys):
    _one_line_error(capsys, ["estimate"], "LOG")


def test_monte_carlo_refuses_log_options(capsys):
    _one_line_error(capsys, ["estimate", "--monte-carlo", "1", "--cells", "3"], "--cells")


# the remaining time --------------------------------------------------------------------------
def test_remaining_time_to_the_reserve():
    # (60 - 20) % of 2.2 Ah x 0.9 at (11 - 1) A: 0.4 x 1.98 Ah x 3600 / 10 A
    bp = BatteryParams.default()
    est = Estimate(t_s=0.0, soc_pct=60.0, capacity_scale=0.9, current_bias_a=1.0)
    assert remaining_from_estimate(est, bp, 11.0, 20.0) == pytest.approx(285.12)
    row = {"soc_pct": 60.0, "capacity_scale": math.nan, "current_bias_a": 0.0}  # a run() row
    assert remaining_from_estimate(row, bp, 11.0, 20.0) == pytest.approx(0.4 * 2.2 * 3600 / 11)
    assert remaining_time_s(15.0, 20.0, 2.2, 10.0) == 0.0
    assert remaining_time_s(50.0, 20.0, 2.2, 0.0) == math.inf


# the Monte Carlo ------------------------------------------------------------------------------
def test_monte_carlo_same_bytes_and_resume(tmp_path, capsys):
    argv = ["estimate", "--monte-carlo", "1", "--seed", "4", "--json"]
    assert main(argv) == 0
    fresh = capsys.readouterr().out
    out = tmp_path / "mc"
    d = _json(capsys, [*argv, "--out", str(out)])  # computed again, stored
    store = json.loads((out / "estimate_monte_carlo_store.json").read_text())
    assert [r["seed"] for r in store["draws"]] == [4]
    resumed = _json(capsys, [*argv, "--out", str(out)])  # taken from the store
    d.pop("written"), resumed.pop("written")
    assert json.loads(fresh) == {**d, "written": []} and resumed == d
    assert set(d["estimators"]) == {"ekf", "px4", "ardupilot"}
    for t in d["targets"]:
        assert t["holds"] == (t["value"] <= t["limit"])
    rows = pd.read_csv(out / "estimate_monte_carlo_draws.csv")
    assert sorted(rows["estimator"]) == ["ardupilot", "ekf", "px4"]
    rmse = rows.set_index("estimator")["soc_rmse_after_60s_pct"]
    assert d["estimators"]["ekf"]["soc_rmse_after_60s_pct"]["max"] == pytest.approx(rmse["ekf"])
