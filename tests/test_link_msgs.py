"""The px4_msgs tables (energympc/link/px4_msgs.py) against a px4_msgs v1.15 .msg layout sample,
the DDS types against the bag's CDR, and the samples' conversions and checks."""

import math

import numpy as np
import pytest

from energympc.link import px4_msgs as P
from energympc.link import samples as S
from energympc.link.bag import typestore
from energympc.link.offboard import FAILSAFE, OFFBOARD, WAITING, OffboardState

# The field lines of the px4_msgs v1.15 .msg files (type, name, in order), as a ROS 2 build would
# read them; constants (NAME = value) and comments take no room in the layout.
MSG_V115 = {
    "VehicleOdometry": """
uint64 timestamp  # time since system start
uint64 timestamp_sample
uint8 POSE_FRAME_NED = 1
uint8 pose_frame
float32[3] position
float32[4] q
uint8 velocity_frame
float32[3] velocity
float32[3] angular_velocity
float32[3] position_variance
float32[3] orientation_variance
float32[3] velocity_variance
uint8 reset_counter
int8 quality
""",
    "BatteryStatus": """
uint64 timestamp
bool connected
float32 voltage_v
float32 voltage_filtered_v
float32 current_a
float32 current_filtered_a
float32 current_average_a
float32 discharged_mah
float32 remaining
float32 scale
float32 time_remaining_s
float32 temperature
uint8 cell_count
uint8 BATTERY_SOURCE_POWER_MODULE = 0
uint8 source
uint8 priority
uint16 capacity
uint16 cycle_count
uint16 average_time_to_empty
uint16 serial_number
uint16 manufacture_date
uint16 state_of_health
uint16 max_error
uint8 id
uint16 interface_error
float32[14] voltage_cell_v
float32 max_cell_voltage_delta
bool is_powering_off
bool is_required
uint8 BATTERY_WARNING_NONE = 0
uint16 faults
uint32 custom_faults
uint8 warning
uint8 mode
uint8 MAX_INSTANCES = 4
float32 average_power
float32 available_energy
float32 full_charge_capacity_wh
float32 remaining_capacity_wh
float32 design_capacity
uint16 average_time_to_full
uint16 over_discharge_count
float32 nominal_voltage
""",
    "OffboardControlMode": """
uint64 timestamp
bool position
bool velocity
bool acceleration
bool attitude
bool body_rate
bool thrust_and_torque
bool direct_actuator
""",
    "ActuatorMotors": """
uint64 timestamp
uint64 timestamp_sample
uint16 reversible_flags
uint8 ACTUATOR_FUNCTION_MOTOR1 = 101
uint8 NUM_CONTROLS = 12
float32[12] control
""",
    "ActuatorServos": """
uint64 timestamp
uint64 timestamp_sample
uint8 NUM_CONTROLS = 8
float32[8] control
""",
}


def _layout(text: str) -> list[tuple[str, str]]:
    out = []
    for line in text.splitlines():
        line = line.split("#")[0].strip()
        if line and "=" not in line:
            ftype, name = line.split()
            out.append((name, ftype))
    return out


@pytest.mark.parametrize("name", sorted(MSG_V115))
def test_tables_follow_the_v1_15_msg_layout(name):
    msg = P.MESSAGES[name]
    assert list(msg.fields) == _layout(MSG_V115[name])
    assert msg.field_names() == tuple(n for n, _ in _layout(MSG_V115[name]))


def test_ros2_names_on_dds():
    m = P.BATTERY_STATUS
    assert (m.dds_topic, m.dds_type, m.ros_type) == (
        "rt/fmu/out/battery_status", "px4_msgs::msg::dds_::BatteryStatus_",
        "px4_msgs/msg/BatteryStatus")  # fmt: skip
    assert P.dds_type("ActuatorMotors").__idl_typename__ == "px4_msgs::msg::dds_::ActuatorMotors_"
    assert {m.topic for m in P.MESSAGES.values()} == {
        "/fmu/out/vehicle_odometry", "/fmu/out/battery_status", "/fmu/in/offboard_control_mode",
        "/fmu/in/actuator_motors", "/fmu/in/actuator_servos"}  # fmt: skip


def _samples():
    x = np.zeros(16)
    x[0:3], x[3:6], x[6:9] = [0.5, -0.25, 0.1], [0.01, 0.02, -0.03], [1.0, 2.0, -1.0]
    x[9:13] = [math.cos(0.2), 0.0, 0.0, math.sin(0.2)]
    sv, mo = S.actuators([0.1, -0.2, 0.55, 0.1], 1_000_123, 1_000_000)
    return {"VehicleOdometry": S.odometry(x, 987_654_321),
            "BatteryStatus": S.battery(123_456_789, 16.2254, 17.893, 12.5, 4, 2200.0),
            "OffboardControlMode": S.offboard(5), "ActuatorServos": sv,
            "ActuatorMotors": mo}  # fmt: skip


def test_dds_bytes_are_the_bags_cdr():
    """A DDS sample's serialisation (XCDR1, little endian) is byte for byte what rosbags makes
    of the same values with the .msg definition: the wire layout and the bag's agree."""
    ts = typestore()
    for name, s in _samples().items():
        raw = s.serialize()
        assert raw[:4] == b"\x00\x01\x00\x00"  # CDR little endian, ROS 2's encapsulation
        msg = ts.deserialize_cdr(raw, P.MESSAGES[name].ros_type)
        back = type(s).deserialize(raw)  # the float32 values on the wire
        for fname, _ in P.MESSAGES[name].fields:
            np.testing.assert_array_equal(np.asarray(getattr(msg, fname), float),
                                          np.asarray(getattr(back, fname), float))  # fmt: skip
        assert bytes(ts.serialize_cdr(msg, P.MESSAGES[name].ros_type)) == raw


def test_odometry_round_trip_and_malformed_samples():
    s = _samples()["VehicleOdometry"]
    x, why = S.state_of(s)
    assert why == "" and np.isnan(x[13:]).all()  # the pack's entries: the estimate's
    np.testing.assert_allclose(x[6:9], [1.0, 2.0, -1.0], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(x[9:13]), 1.0, atol=1e-15)
    frd = P.zero_sample("VehicleOdometry", **{**_fields(s), "pose_frame": 2})
    assert S.state_of(frd)[0] is None and "NED" in S.state_of(frd)[1]
    nanq = P.zero_sample("VehicleOdometry", **{**_fields(s), "q": [math.nan, 0, 0, 0]})
    assert "'q'" in S.state_of(nanq)[1]
    long = P.zero_sample("VehicleOdometry", **{**_fields(s), "q": [1.1, 0, 0, 0]})
    assert "unit quaternion" in S.state_of(long)[1]


def _fields(s) -> dict:
    return {n: getattr(s, n) for n in P.MESSAGES[type(s).__name__[:-1]].field_names()}


def test_battery_readings_and_malformed_ones():
    s = _samples()["BatteryStatus"]
    (t_us, v, i), why = S.reading_of(s)
    assert why == "" and t_us == 123_456_789
    assert v == pytest.approx(16.2254, abs=1e-5) and i == pytest.approx(17.893, abs=1e-5)
    for change, word in (({"voltage_v": 0.0}, "voltage_v"), ({"current_a": -1.0}, "current_a"),
                         ({"connected": False}, "connected")):  # fmt: skip
        bad = P.zero_sample("BatteryStatus", **{**_fields(s), **change})
        assert S.reading_of(bad)[0] is None and word in S.reading_of(bad)[1]


def test_offboard_engages_only_above_2_hz_and_holds_after_the_loss_timeout():
    s = OffboardState(loss_timeout_s=1.0)
    for t in (0.0, 1.0, 2.0, 3.0):  # 1 Hz: refused
        s.heartbeat(t)
        s.setpoint(t)
        assert s.update(t + 0.01) == WAITING
    assert any("refused" in e for _, e in s.events)
    s.heartbeat(3.3)
    assert s.update(3.31) == OFFBOARD  # two beats 0.3 s apart: above 2 Hz, a setpoint came
    assert s.update(4.29) == OFFBOARD  # the last setpoint is held until the timeout
    assert s.update(4.31) == FAILSAFE
    s.heartbeat(5.0)
    s.heartbeat(5.02)
    assert s.update(5.03) == FAILSAFE  # back above 2 Hz, but no new setpoint yet
    s.setpoint(5.04)
    assert s.update(5.05) == OFFBOARD


def test_drop_stream_option():
    from energympc.errors import InputError
    from energympc.link.sitl import parse_drop

    assert parse_drop("2.0:0.5") == (2.0, 0.5) and parse_drop(None) is None
    for bad in ("x", "2:", "1:2:3", "-1:1", "1:0", "nan:1"):
        with pytest.raises(InputError, match="--drop-stream: expected START:LEN"):
            parse_drop(bad)
