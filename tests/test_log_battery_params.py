"""The battery settings a log carries (issue 19): readers and fit-battery's use of them.

Every log here is SYNTHETIC: written by energympc's own writers (write_dataflash, write_ulog)
with voltages from the battery package's model.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from energympc.battery import BatteryParams, simulate_current_profile
from energympc.cli import main
from energympc.io import read_battery_log
from energympc.io.dataflash import write_dataflash
from energympc.io.ulog import write_ulog


def _series(q_ah=3.0, n_s=3, t_end=900.0):
    bp = BatteryParams.default().replace(n_series=n_s, capacity_ah=q_ah)
    t = np.arange(0.0, t_end, 1.0)
    i = np.where(t < 30, 0.0, np.where(((t - 30) % 60) < 40, 12.0, 2.0))
    v = simulate_current_profile(bp, t, i, soc0_pct=95.0)["voltage_v"].to_numpy()
    return t, i, v


def _dataflash(path, params: dict, **kw):
    t, i, v = _series(**kw)
    mah = np.concatenate([[0.0], np.cumsum(i[:-1])]) / 3.6
    rows = [(int(1e6 * (tk + 1)), vk, ik, qk) for tk, vk, ik, qk in zip(t, v, i, mah, strict=True)]
    parm = [(0, k, float(x)) for k, x in params.items()]
    msgs = {
        "PARM": ("QNf", ["TimeUS", "Name", "Value"], parm),
        "BAT": ("Qfff", ["TimeUS", "Volt", "Curr", "CurrTot"], rows),
    }
    return write_dataflash(path, msgs)


@pytest.mark.parametrize("suffix", [".log", ".bin"])
def test_ardupilot_parm_capacity_text_and_binary(tmp_path, suffix):
    p = _dataflash(tmp_path / f"a{suffix}", {"BATT_CAPACITY": 3000, "MOT_BAT_VOLT_MAX": 12.6})
    lp = read_battery_log(p).attrs["log_params"]
    assert lp.capacity_ah == pytest.approx(3.0) and lp.cells is None
    assert "BATT_CAPACITY" in lp.sources["capacity_ah"]
    assert lp.with_cells(3).v_charged_cell_v == pytest.approx(4.2)


def test_ardupilot_unset_capacity_is_none(tmp_path):
    lp = read_battery_log(_dataflash(tmp_path / "a.log", {"BATT_CAPACITY": 0})).attrs["log_params"]
    assert lp.capacity_ah is None and lp.as_dict() == {}


def test_px4_ulog_parameters(tmp_path):
    t, i, v = _series()
    p = write_ulog(
        tmp_path / "f.ulg",
        {
            "battery_status": {
                "timestamp": (1e6 * (t + 1)).astype(np.uint64),
                "voltage_v": v,
                "current_a": i,
            }
        },  # fmt: skip
        params={
            "BAT1_N_CELLS": 3,
            "BAT1_CAPACITY": 3000.0,
            "BAT1_R_INTERNAL": 0.01,
            "BAT1_V_EMPTY": 3.5,
            "BAT1_V_CHARGED": 4.05,
        },  # fmt: skip
    )
    lp = read_battery_log(p).attrs["log_params"]
    assert (lp.cells, lp.capacity_ah, lp.r_internal_ohm) == (
        3,
        pytest.approx(3.0),
        pytest.approx(0.01),
    )
    assert lp.v_empty_cell_v == pytest.approx(3.5) and lp.v_charged_cell_v == pytest.approx(4.05)
    # -1 = "estimated online" in PX4: not a resistance
    bs = {"timestamp": [1, 2], "voltage_v": [12, 12], "current_a": [1, 1]}
    p2 = write_ulog(tmp_path / "g.ulg", {"battery_status": bs}, params={"BAT1_R_INTERNAL": -1.0})
    from pyulog import ULog

    from energympc.io.log_params import px4_battery_params

    assert px4_battery_params(ULog(str(p2)).initial_parameters).r_internal_ohm is None
    # the whole fit reads cells and capacity from the log, and says so
    assert main(["fit-battery", str(p), "--rc", "1", "--method", "knots", "--json"]) == 0


def test_fit_battery_uses_the_log_capacity_and_the_user_wins(tmp_path, capsys):
    p = _dataflash(tmp_path / "a.log", {"BATT_CAPACITY": 3000})
    argv = ["fit-battery", str(p), "--cells", "3", "--rc", "1", "--method", "knots", "--json"]
    assert main(argv) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["capacity_ah"] == pytest.approx(3.0)
    assert d["from_log"]["capacity_ah"]["source"] == "PARM BATT_CAPACITY = 3000 mAh"
    assert main(argv + ["--capacity-ah", "2.5"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["capacity_ah"] == pytest.approx(2.5) and "capacity_ah" not in d["from_log"]
    assert main(argv[:-1]) == 0
    assert "from the log: capacity_ah = 3" in capsys.readouterr().out


def test_too_small_capacity_refuses_the_validation(tmp_path, capsys):
    """The pack is 3 Ah; told 1 Ah the coulomb count runs below 0 % SOC: no figure."""
    p = _dataflash(tmp_path / "a.log", {}, t_end=900.0)
    argv = ["fit-battery", str(p), "--cells", "3", "--capacity-ah", "1", "--rc", "1",
            "--method", "knots", "--validate-fraction", "0.5", "--json"]  # fmt: skip
    assert main(argv) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["validation"] == "refused" and "0-100 %" in d["validation_refused"]
    assert d["validation_rmse_mv_per_cell"] is None


def test_no_cells_anywhere_is_one_line(tmp_path, capsys):
    p = _dataflash(tmp_path / "a.log", {"BATT_CAPACITY": 3000})
    assert main(["fit-battery", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert "--cells" in err and str(p) in err and "\n" not in err


def test_no_capacity_anywhere_is_one_line(tmp_path, capsys):
    """With no capacity in the options, the log or --params the tool asks for it (a blind
    capacity fit is not identified: battery_options' docstring)."""
    p = _dataflash(tmp_path / "a.log", {})
    assert main(["fit-battery", str(p), "--cells", "3"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--capacity-ah" in err and str(p) in err and "\n" not in err
