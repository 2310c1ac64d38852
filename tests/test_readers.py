"""Readers: generic CSV mapping, Tyto/RCbenchmark exports, ROS 1/2 bags, PX4 ULog."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from energympc.errors import InputError
from energympc.io.csv_reader import read_csv
from energympc.io.readers import read_recording
from energympc.io.rosbag import read_bag
from energympc.io.tyto import is_tyto, read_tyto
from energympc.io.ulog import read_ulog, write_ulog

# The RCbenchmark GUI's export header, byte for byte as public exports show it (trailing comma).
TYTO_HEADER = (
    "Time (s),ESC signal (µs),Servo 1 (µs),Servo 2 (µs),Servo 3 (µs),AccX (g),AccY (g),AccZ (g),"
    "Torque (N·m),Thrust ({unit}),Voltage (V),Current (A),Motor Electrical Speed (RPM),"
    "Motor Optical Speed (RPM),Electrical Power (W),Mechanical Power (W),Motor Efficiency (%),"
    "Propeller Mech. Efficiency ({unit}/W),Overall Efficiency ({unit}/W),Vibration (g),"
    "App message,"
)


def _tyto(path, unit="gf", thrust=(0.157, 25.0, 48.5), encoding="utf-8", preamble=""):
    rows = [
        # the first two rows of a real export share t = 0 (kept: a static fit needs no time)
        f"0,1000,,,,-0.06,0.05,-0.96,-0.00013,{thrust[0]},16.80,0.40,0,0,6.7,0,0,0,0,0.06,,",
        f"0,1500,,,,-0.06,0.05,-0.96,-0.0020,{thrust[1]},16.50,12.1,0,0,199.6,0,0,0,0,0.1,,",
        f"0.0504,2000,,,,-0.06,0.05,-0.96,-0.0040,{thrust[2]},16.10,60.3,0,0,970.8,0,0,0,0,0.1,,",
    ]
    text = preamble + TYTO_HEADER.format(unit=unit) + "\n" + "\n".join(rows) + "\n"
    path.write_bytes(text.encode(encoding))
    return path


@pytest.mark.parametrize(
    "unit,thrust,factor",
    [("gf", (0.0, 1000.0, 2000.0), 9.80665e-3), ("kgf", (0.0, 1.0, 2.0), 9.80665),
     ("N", (0.0, 9.8, 19.6), 1.0)],
)  # fmt: skip
def test_tyto_units_and_esc_mapping(tmp_path, unit, thrust, factor):
    p = _tyto(tmp_path / "t.csv", unit, thrust)
    assert is_tyto(p)
    df = read_tyto(p)
    assert list(df["dF"]) == [0.0, 0.5, 1.0]
    np.testing.assert_allclose(df["thrust_n"], np.array(thrust) * factor)
    np.testing.assert_allclose(df["current_a"], [0.40, 12.1, 60.3])
    np.testing.assert_allclose(df["torque_nm"], [-0.00013, -0.002, -0.004])
    assert {"voltage_v", "power_w", "t_s"} <= set(df.columns)


def test_tyto_cp1252_preamble_and_custom_esc_range(tmp_path):
    # Windows exports may be cp1252 (µ as 0xB5, · as 0xB7) and carry a line above the header
    p = _tyto(tmp_path / "w.csv", encoding="cp1252", preamble="RCbenchmark export v1.2\n")
    df = read_tyto(p, esc_range_us=(950.0, 1950.0))
    np.testing.assert_allclose(df["dF"], [0.05, 0.55, 1.0])  # 2000 is within 5%: clipped to 1
    assert df.attrs["columns"]["current_a"] == "Current (A)"


def test_tyto_esc_far_outside_range_is_an_error(tmp_path):
    p = _tyto(tmp_path / "t.csv")
    with pytest.raises(InputError, match=r"t\.csv.*ESC signal.*row 1.*1000 us"):
        read_tyto(p, esc_range_us=(1200.0, 2000.0))


def test_generic_csv_units_scale_and_esc(tmp_path):
    p = tmp_path / "g.csv"
    p.write_text("# comment line\ntime_ms,pwm,I_mA,Fz\n0,1000,500,1\n10,1500,12000,2\n20,2000,"
                 "30000,3\n")  # fmt: skip
    df = read_csv(p, {"t_s": {"column": "time_ms", "unit": "ms"},
                      "dF": {"column": "pwm", "unit": "esc_us"},
                      "current_a": {"column": "I_mA", "unit": "mA"},
                      "fd_n": {"column": "Fz", "scale": -1.0, "offset": 0.5}})  # fmt: skip
    np.testing.assert_allclose(df["t_s"], [0, 0.01, 0.02])
    np.testing.assert_allclose(df["dF"], [0, 0.5, 1])
    np.testing.assert_allclose(df["current_a"], [0.5, 12, 30])
    np.testing.assert_allclose(df["fd_n"], [-0.5, -1.5, -2.5])


def test_generic_csv_misnamed_column_suggests(tmp_path):
    p = tmp_path / "g.csv"
    p.write_text("t_s,current\n0,1\n1,2\n")
    with pytest.raises(InputError, match=r"g\.csv: missing column 'curent'.*mean 'current'"):
        read_csv(p, {"t_s": "t_s", "current_a": "curent"})


# ------------------------------------------------------------------------------ ROS bags
def _wrench_bag(path: Path, ros1: bool, n=50, topic="/bota/wrench"):
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    Wmsg = T["geometry_msgs/msg/WrenchStamped"]
    Cmd = T["std_msgs/msg/Float32MultiArray"]
    Lay = T["std_msgs/msg/MultiArrayLayout"]
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    if ros1:
        from rosbags.rosbag1 import Writer

        w = Writer(path)
    else:
        from rosbags.rosbag2 import Writer

        w = Writer(path, version=8)
    t0 = 1_700_000_000 * 10**9
    with w:
        cw = w.add_connection(topic, Wmsg.__msgtype__, typestore=ts)
        cc = w.add_connection("/tvc/commands", Cmd.__msgtype__, typestore=ts)
        for k in range(n):
            t = t0 + k * 5_000_000  # 200 Hz
            sec, nsec = divmod(t, 10**9)
            hdr = dict(stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="ft")
            if ros1:
                hdr["seq"] = k
            V = T["geometry_msgs/msg/Vector3"]
            m = Wmsg(
                header=T["std_msgs/msg/Header"](**hdr),
                wrench=T["geometry_msgs/msg/Wrench"](
                    force=V(x=0.1 * k, y=0.0, z=-2.0 * k), torque=V(x=0.0, y=0.0, z=0.01 * k)
                ),
            )
            w.write(cw, t, ser(m, Wmsg.__msgtype__))
            if k % 4 == 0:
                c = Cmd(layout=Lay(dim=[], data_offset=0),
                        data=np.array([0.0, 0.0, k / n, 0.0], dtype=np.float32))  # fmt: skip
                w.write(cc, t, ser(c, Cmd.__msgtype__))
    return path


TOPICS = {
    "/bota/wrench": {"fn_n": "wrench.force.x", "fd_n": "wrench.force.z",
                     "tz_nm": "wrench.torque.z"},
    "/tvc/commands": {"dR": "data[0]", "dP": "data[1]", "dF": "data[2]", "dFdiff": "data[3]"},
}  # fmt: skip


@pytest.mark.parametrize("ros1", [True, False], ids=["ros1", "ros2"])
def test_bag_topics_and_fields(tmp_path, ros1):
    p = _wrench_bag(tmp_path / ("b.bag" if ros1 else "b2"), ros1)
    out = read_bag(p, TOPICS)
    ft, cmd = out["/bota/wrench"], out["/tvc/commands"]
    assert len(ft) == 50 and len(cmd) == 13
    np.testing.assert_allclose(ft["t_s"][:3], [0, 0.005, 0.010], atol=1e-9)
    np.testing.assert_allclose(ft["fd_n"], -2.0 * np.arange(50))
    np.testing.assert_allclose(cmd["dF"], np.arange(0, 50, 4) / 50, rtol=1e-6)
    frames = read_recording({"file": p.name, "topics": TOPICS}, tmp_path)  # format guessed
    assert len(frames) == 2


def test_bag_without_topic_names_it(tmp_path):
    p = _wrench_bag(tmp_path / "b.bag", True, topic="/ft_sensor")
    with pytest.raises(InputError, match=r"b\.bag: topic '/bota/wrench' not in the bag.*/ft_s"):
        read_bag(p, TOPICS)
    with pytest.raises(InputError, match=r"topic '/tvc/commands': message has no field 'force.x'"):
        read_bag(p, {"/tvc/commands": {"dF": "force.x"}})


# ------------------------------------------------------------------------------ ULog
def _ulog(path, *, outputs=False):
    t = np.arange(0.0, 6.0, 0.1)
    tm = (1e6 * (t + 10.0)).astype(np.uint64)
    thr = np.floor(t) / 5.0
    if outputs:
        act = {"timestamp": tm, **{f"output[{i}]": 1000 + 1000 * thr for i in range(2)}}
        topic = "actuator_outputs"
    else:
        ctl = np.where(t < 1.0, np.nan, thr)  # PX4: NaN = disarmed
        act = {"timestamp": tm, "control[0]": ctl, "control[1]": ctl}
        topic = "actuator_motors"
    bat = {"timestamp": tm + 2000, "current_a": 0.5 + 30 * thr**2, "voltage_v": 16.8 - thr}
    write_ulog(path, {topic: act, "battery_status": bat})
    return path


@pytest.mark.parametrize("outputs", [False, True], ids=["actuator_motors", "actuator_outputs"])
def test_ulog_current_against_throttle(tmp_path, outputs):
    df = read_ulog(_ulog(tmp_path / "log.ulg", outputs=outputs))
    assert len(df) == 60
    np.testing.assert_allclose(df["current_a"], 0.5 + 30 * df["dF"] ** 2, rtol=1e-5)
    assert df["dF"].iloc[0] == 0.0 and df["dF"].iloc[-1] == pytest.approx(1.0)
    assert df["t_s"].iloc[0] == 0.0


def test_ulog_missing_topic(tmp_path):
    p = tmp_path / "x.ulg"
    bat = {"timestamp": np.array([1, 2], np.uint64), "current_a": [1.0, 2.0], "voltage_v": [16, 16]}
    write_ulog(p, {"battery_status": bat})
    with pytest.raises(InputError, match=r"x\.ulg: topic 'actuator_outputs' not in the log"):
        read_ulog(p)
