"""Issue 20, Build 5: MAVLink telemetry (energympc/io/mavlink.py): a recorded (.tlog) or live
stream read as the other battery logs are, written back, and its bad inputs.

Every tlog here is SYNTHETIC, written by energympc's own writer (write_tlog) into tmp_path, with
voltages from the battery package's model (the default cell, 3S, 2.2 Ah). The encodings' steps,
which the round trips allow: BATTERY_STATUS / SYS_STATUS voltage 1 mV (uint16 mV entries),
current 10 mA (int16 cA), current_consumed 1 mAh (int32), tlog stamps 1 us (uint64),
SERVO_OUTPUT_RAW 1 us of PWM (1/1000 throttle over 1000-2000 us), ODOMETRY float32.
"""

from __future__ import annotations

import json
import socket
import threading

import numpy as np
import pandas as pd
import pytest

from energympc.battery import BatteryParams, simulate_current_profile
from energympc.cli import main
from energympc.errors import InputError
from energympc.io import read_battery_log
from energympc.io.mavlink import (
    ODOMETRY_COLUMNS,
    is_mavlink_url,
    read_mavlink_odometry,
    send_records,
    tlog_records,
    write_tlog,
)

CELLS, CAP_AH, SOC0_PCT = 3, 2.2, 95.0
MV, CA, MAH, US = 0.5e-3, 5e-3, 0.5, 1e-6  # half a step of each encoding
PX4_PARAMS = {"BAT1_N_CELLS": 3, "BAT1_CAPACITY": 2200.0, "BAT1_V_EMPTY": 3.5}


def _flight(t_end=400.0, dt=0.5) -> pd.DataFrame:
    """A synthetic flight: 30 s rest at 0.3 A, then 40 s near 8.7 A / 20 s near 2.1 A with a
    slow wobble (values off the encodings' grids), from SOC0_PCT."""
    bp = BatteryParams.default().replace(n_series=CELLS, capacity_ah=CAP_AH)
    t = np.arange(0.0, t_end, dt)
    base = np.where(((t - 30.0) % 60.0) < 40.0, 8.7, 2.1) + 0.337 * np.sin(t / 7.3)
    i = np.where(t < 30.0, 0.3, base)
    v = simulate_current_profile(bp, t, i, soc0_pct=SOC0_PCT)["voltage_v"].to_numpy()
    mah = np.concatenate([[0.0], np.cumsum(i[:-1] * np.diff(t))]) / 3.6
    thr = np.clip(0.15 + i / 20.0, 0.0, 1.0)
    return pd.DataFrame({"t_s": t, "voltage_v": v, "current_a": i, "discharged_mah": mah,
                         "throttle": thr})  # fmt: skip


def _odometry(n=200) -> pd.DataFrame:
    """A synthetic yawing, tilted climb (unit quaternions), 50 Hz."""
    t = np.arange(n) * 0.02
    yaw, tilt = 0.8 * t, 0.2 * np.sin(t)
    cy, sy, ct, st = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(tilt / 2), np.sin(tilt / 2)
    q = np.stack([cy * ct, cy * st, sy * st, sy * ct], 1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    d = {"t_s": t, "pn_m": 2.0 * np.sin(t), "pe_m": 0.5 * t, "pd_m": -1.0 - 0.1 * t}
    d.update(qw=q[:, 0], qx=q[:, 1], qy=q[:, 2], qz=q[:, 3])
    d.update(vn_mps=2.0 * np.cos(t), ve_mps=np.full(n, 0.5), vd_mps=np.full(n, -0.1))
    d.update(wx_radps=0.2 * np.cos(t), wy_radps=0.01 * t, wz_radps=np.full(n, 0.8))
    return pd.DataFrame(d)


@pytest.fixture(scope="module")
def flight():
    return _flight()


@pytest.fixture
def px4_tlog(tmp_path, flight):
    return write_tlog(tmp_path / "flight.tlog", battery=flight, params=PX4_PARAMS)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def _one_line_error(capsys, argv, *needles):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    for n in needles:
        assert n in err, err
    return err


# round trips ---------------------------------------------------------------------------------
def test_battery_round_trip_to_the_encoding_resolution(px4_tlog, flight):
    df = read_battery_log(px4_tlog)
    assert len(df) == len(flight)
    assert np.abs(df["t_s"] - flight["t_s"]).max() <= US
    assert np.abs(df["voltage_v"] - flight["voltage_v"]).max() <= MV + 1e-12
    assert np.abs(df["current_a"] - flight["current_a"]).max() <= CA + 1e-12
    assert np.abs(df["discharged_mah"] - flight["discharged_mah"]).max() <= MAH + 1e-9
    assert np.abs(df["throttle"] - flight["throttle"]).max() <= 0.5e-3 + 1e-12
    # the steps are met, not beaten: the values really went through the encoding
    assert np.abs(df["voltage_v"] - flight["voltage_v"]).max() > 0.1 * MV
    lp = df.attrs["log_params"]
    assert (lp.cells, lp.capacity_ah, lp.v_empty_cell_v) == (3, pytest.approx(2.2), 3.5)
    assert lp.sources["cells"] == "MAVLink PARAM_VALUE BAT1_N_CELLS = 3"


def test_sys_status_where_no_battery_status(tmp_path, flight):
    p = write_tlog(tmp_path / "s.tlog", battery=flight, messages=("SYS_STATUS",))
    df = read_battery_log(p)
    assert np.abs(df["voltage_v"] - flight["voltage_v"]).max() <= MV + 1e-12
    assert np.abs(df["current_a"] - flight["current_a"]).max() <= CA + 1e-12
    assert "discharged_mah" not in df  # SYS_STATUS has no charge counter
    assert any("used SYS_STATUS" in w for w in df.attrs["warnings"])
    both = read_battery_log(write_tlog(tmp_path / "b.tlog", battery=flight,
                                       messages=("SYS_STATUS", "BATTERY_STATUS")))  # fmt: skip
    assert "discharged_mah" in both and not any("SYS_STATUS" in w for w in both.attrs["warnings"])


def test_pack_above_one_uint16_is_split_over_cell_entries(tmp_path):
    """A 20S pack (~80 V) does not fit one uint16 mV entry: 65534 mV, then the rest."""
    t = np.arange(10.0)
    v = 80.1234 - 0.01 * t
    df = pd.DataFrame({"t_s": t, "voltage_v": v, "current_a": np.full(10, 3.0)})
    got = read_battery_log(write_tlog(tmp_path / "hv.tlog", battery=df))
    assert np.abs(got["voltage_v"] - v).max() <= MV + 1e-12


def test_ardupilot_parameters_and_pwm_range(tmp_path, flight):
    params = {"BATT_CAPACITY": 4000.0, "MOT_BAT_VOLT_MAX": 12.6, "MOT_PWM_MIN": 1100,
              "MOT_PWM_MAX": 1900}  # fmt: skip
    p = write_tlog(tmp_path / "ap.tlog", battery=flight, params=params, autopilot="ardupilot",
                   esc_range_us=(1100.0, 1900.0))  # fmt: skip
    df = read_battery_log(p)
    lp = df.attrs["log_params"].with_cells(3)
    assert lp.capacity_ah == pytest.approx(4.0) and lp.v_charged_cell_v == pytest.approx(4.2)
    assert any("1100-1900 us from the log's MOT_PWM_MIN/MOT_PWM_MAX" in w
               for w in df.attrs["warnings"])  # fmt: skip
    assert np.abs(df["throttle"] - flight["throttle"]).max() <= 0.5 / 800 + 1e-12


def test_the_battery_with_current_is_chosen(tmp_path, flight):
    """Two BATTERY_STATUS instances: the one without a current sensor (-1 cA) is skipped."""
    blind = flight.assign(current_a=np.nan).drop(columns=["discharged_mah", "throttle"])
    recs = sorted(tlog_records(battery=blind, battery_id=0)
                  + tlog_records(battery=flight, battery_id=1), key=lambda r: r[0])  # fmt: skip
    p = tmp_path / "two.tlog"
    p.write_bytes(b"".join(int(1e15 + t * 1e6).to_bytes(8, "big") + f for t, f in recs))
    df = read_battery_log(p)
    assert np.abs(df["current_a"] - flight["current_a"]).max() <= CA + 1e-12
    assert any("battery 1" in w for w in df.attrs["warnings"])


def test_odometry_round_trip_ned_and_body_velocity(tmp_path):
    odo = _odometry()
    for frame in ("ned", "body"):  # PX4 sends the velocity in the body frame
        p = write_tlog(tmp_path / f"o_{frame}.tlog", odometry=odo, velocity_frame=frame)
        got = read_mavlink_odometry(p)
        assert list(got.columns) == ["t_s", *ODOMETRY_COLUMNS]
        assert np.abs(got["t_s"] - odo["t_s"]).max() <= US
        tol = 1e-6 if frame == "ned" else 1e-5  # float32; the body one is rotated twice
        np.testing.assert_allclose(got[list(ODOMETRY_COLUMNS)], odo[list(ODOMETRY_COLUMNS)],
                                   atol=tol, rtol=0)  # fmt: skip
    with pytest.raises(InputError, match="no ODOMETRY"):
        read_mavlink_odometry(write_tlog(tmp_path / "bat.tlog", battery=_flight(20.0)))


def _record_offsets(raw: bytes, msg_id: int) -> list[int]:
    """Offsets of the tlog records of ``msg_id`` (8-byte stamp, then a MAVLink 2 frame)."""
    out, i = [], 0
    while i + 8 < len(raw):
        n = 12 + raw[i + 9]  # marker, length byte, ..., 2 CRC bytes (unsigned frames)
        if int.from_bytes(raw[i + 15 : i + 18], "little") == msg_id:
            out.append(i)
        i += 8 + n
    return out


def test_corrupt_record_skipped_and_resynchronised(px4_tlog, flight, tmp_path):
    raw = bytearray(px4_tlog.read_bytes())
    bat = _record_offsets(bytes(raw), 147)
    assert len(bat) == len(flight)
    raw[bat[-1] + 8 :] = raw[bat[-1] + 8 : bat[-1] + 20]  # the last record cut short
    raw[bat[300] + 8 + 14] ^= 0xFF  # a payload byte of sample 300: its CRC fails
    raw[bat[100] : bat[100]] = b"\x00garbage"  # junk before sample 100: the walker resyncs
    p = tmp_path / "corrupt.tlog"
    p.write_bytes(bytes(raw))
    df = read_battery_log(p)
    # samples 300 and the last are lost; 100 is found again after the junk
    assert len(df) == len(flight) - 2
    keep = np.r_[0:300, 301 : len(flight) - 1]
    assert np.abs(df["voltage_v"].to_numpy() - flight["voltage_v"].to_numpy()[keep]).max() <= MV
    warn = " ".join(df.attrs["warnings"])
    assert "2 unreadable records skipped" in warn and "truncated last record" in warn


# the commands --------------------------------------------------------------------------------
def test_estimate_on_a_tlog(px4_tlog, capsys):
    d = _json(capsys, ["estimate", str(px4_tlog), "--cells", "3", "--capacity-ah", "2.2",
                       "--json"])  # fmt: skip
    assert d["samples"] == 800 and d["pack"]["capacity_ah"] == 2.2
    assert d["reference"]["initial_soc_pct"] == pytest.approx(SOC0_PCT, abs=1.0)
    ekf = d["estimators"]["ekf"]
    assert ekf["max_soc_error_after_60s_pct"] < 2.0  # issue 19's target
    assert ekf["innovation_rms_mv_per_cell"] < 5.0
    # cells and capacity left out: the PARAM_VALUE messages give them
    d = _json(capsys, ["estimate", str(px4_tlog), "--estimators", "ekf", "--json"])
    assert d["pack"]["cells"] == 3 and d["pack"]["capacity_ah"] == pytest.approx(2.2)
    assert "capacity 2.2 Ah from the log's BAT1_CAPACITY" in d["notes"]


def test_fit_battery_on_a_tlog(tmp_path, capsys):
    p = write_tlog(tmp_path / "f.tlog", battery=_flight(dt=1.0), params=PX4_PARAMS)
    d = _json(capsys, ["fit-battery", str(p), "--cells", "3", "--capacity-ah", "2.2",
                       "--rc", "1", "--method", "knots", "--json"])  # fmt: skip
    r0 = BatteryParams.default().r0_ohm
    assert d["n_series"] == 3 and d["n_samples"] == 400
    assert d["r0_ohm"] == pytest.approx(r0, rel=0.1)
    assert d["rmse_mv_per_cell"] < 5.0


def test_fit_current_on_a_tlog(tmp_path, capsys):
    p = write_tlog(tmp_path / "c.tlog", battery=_flight(dt=1.0))
    d = _json(capsys, ["fit-current", str(p), "--order", "1", "--json"])
    # the synthetic throttle is 0.15 + I / 20: the current is 20 (throttle - 0.15)
    assert d["coefficients"]["a1"] == pytest.approx(20.0, rel=0.01)
    assert d["coefficients"]["a0"] == pytest.approx(-3.0, abs=0.05)


# live ----------------------------------------------------------------------------------------
def _sender(port, records, params=None, speed=1.0):
    stop = threading.Event()
    kw = {"speed": speed, "params": params, "stop": stop}
    th = threading.Thread(target=send_records, args=(f"udpout:127.0.0.1:{port}", records),
                          kwargs=kw, daemon=True)  # fmt: skip
    th.start()
    return stop, th


def test_live_loopback_read_and_parameter_request():
    """A sender thread plays a 100 Hz ramp (1 mV a sample: each sample known by its voltage)
    to a UDP port; the reader takes 60 samples. The parameters are not in the stream: the
    reader asks for them and the sender answers."""
    k = np.arange(1000)
    ramp = pd.DataFrame({"t_s": 0.01 * k, "voltage_v": 12.3 - 1e-3 * k,
                         "current_a": 5.0 + 2.0 * np.sin(0.1 * k)})  # fmt: skip
    port = _free_port()
    stop, th = _sender(port, tlog_records(battery=ramp), params=PX4_PARAMS)
    try:
        df = read_battery_log(f"udpin:127.0.0.1:{port}?samples=60&timeout_s=10")
    finally:
        stop.set()
        th.join(5)
    assert len(df) == 60 and (np.diff(df["t_s"]) > 0).all()
    # consecutive samples of the flight (loopback UDP neither drops nor reorders them)
    first = int(round((12.3 - df["voltage_v"].iloc[0]) / 1e-3))
    ref = ramp.iloc[first : first + 60].reset_index(drop=True)
    assert np.abs(df["current_a"] - ref["current_a"]).max() <= CA + 1e-12
    assert np.abs(df["voltage_v"] - ref["voltage_v"]).max() <= MV + 1e-12
    lp = df.attrs["log_params"]
    assert (lp.cells, lp.capacity_ah) == (3, pytest.approx(2.2))


def test_estimate_on_a_live_link(flight, capsys):
    port = _free_port()
    stop, th = _sender(port, tlog_records(battery=flight), params=PX4_PARAMS, speed=50.0)
    try:
        d = _json(capsys, ["estimate", f"udp:127.0.0.1:{port}?samples=100", "--estimators",
                           "ekf", "--json"])  # fmt: skip
    finally:
        stop.set()
        th.join(5)
    assert d["samples"] == 100 and d["pack"]["cells"] == 3
    assert d["file"] == f"udp:127.0.0.1:{port}?samples=100"


def test_url_forms():
    assert is_mavlink_url("udpin:0.0.0.0:14550") and is_mavlink_url("tcp:127.0.0.1:5760")
    assert is_mavlink_url("udp:localhost:14550?duration_s=30&samples=10")
    assert not is_mavlink_url("flight.tlog") and not is_mavlink_url("C:/logs/x.tlog")


# bad input -----------------------------------------------------------------------------------
def test_tlog_without_battery_messages(tmp_path, capsys):
    p = write_tlog(tmp_path / "odo.tlog", odometry=_odometry(20))
    for cmd in ("estimate", "fit-battery"):
        _one_line_error(capsys, [cmd, str(p), "--cells", "3", "--capacity-ah", "2.2"], str(p),
                        "no BATTERY_STATUS or SYS_STATUS", "ODOMETRY")  # fmt: skip


def test_tlog_without_current(tmp_path, capsys, flight):
    p = write_tlog(tmp_path / "nocur.tlog", battery=flight[["t_s", "voltage_v"]].assign(
        current_a=np.nan))  # fmt: skip
    _one_line_error(capsys, ["estimate", str(p), "--cells", "3", "--capacity-ah", "2.2"],
                    str(p), "current_battery", "-1")  # fmt: skip


def test_empty_and_non_tlog_files(tmp_path, capsys):
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    _one_line_error(capsys, ["estimate", str(empty), "--cells", "3", "--capacity-ah", "2.2"],
                    str(empty), "empty")  # fmt: skip
    text = tmp_path / "notes.tlog"
    text.write_text("t_s,voltage_v,current_a\n0,12,1\n")
    for cmd in ("estimate", "fit-battery"):
        _one_line_error(capsys, [cmd, str(text), "--cells", "3", "--capacity-ah", "2.2"],
                        str(text), "not a MAVLink telemetry log")  # fmt: skip


def test_live_url_without_data(capsys):
    url = f"udpin:127.0.0.1:{_free_port()}?timeout_s=0.5"
    _one_line_error(capsys, ["estimate", url, "--cells", "3", "--capacity-ah", "2.2"], url,
                    "no BATTERY_STATUS or SYS_STATUS message within 0.5 s",
                    "got nothing")  # fmt: skip


def test_live_url_with_other_messages_only(capsys):
    port = _free_port()
    stop, th = _sender(port, tlog_records(odometry=_odometry(400)))  # 8 s of ODOMETRY
    try:
        url = f"udpin:127.0.0.1:{port}?timeout_s=1"
        _one_line_error(capsys, ["fit-battery", url, "--cells", "3"], url, "ODOMETRY")
    finally:
        stop.set()
        th.join(5)


@pytest.mark.parametrize("url, needle", [
    ("udpin:127.0.0.1:14550?duration=5", "option 'duration'"),
    ("udpin:127.0.0.1:14550?samples=0", "option 'samples'"),
    ("udpin:127.0.0.1:14550?timeout_s=abc", "option 'timeout_s'"),
])  # fmt: skip
def test_bad_url_options(capsys, url, needle):
    _one_line_error(capsys, ["estimate", url, "--cells", "3", "--capacity-ah", "2.2"], url,
                    needle)  # fmt: skip
