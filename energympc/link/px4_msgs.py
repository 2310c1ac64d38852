"""The px4_msgs messages of the link, written once as field tables (PX4 v1.15: the ``.msg``
definitions of px4_msgs release v1.15.4), and everything derived from them:

- the Cyclone DDS types (:func:`dds_type`), named as ROS 2 names them on the wire:
  ``px4_msgs/msg/BatteryStatus`` is the IDL struct ``px4_msgs::msg::dds_::BatteryStatus_`` and
  the ROS 2 topic ``/fmu/out/battery_status`` is the DDS topic ``rt/fmu/out/battery_status``;
- the ROS 2 ``.msg`` text of each message (:func:`msg_definition`), with which a rosbag2 bag
  (:mod:`.bag`) and any ROS 2 tool decode the recorded samples.

A table lists the fields in the order of the ``.msg`` file, which is the order of the CDR
layout; constants take no room on the wire and are kept only where this package uses them.
Field types are ROS 2 primitive names, ``T[N]`` a fixed array. The DDS types serialise as
classic CDR (XCDR1, little endian: the encapsulation ROS 2 and rosbag2 use), so a sample's
bytes are a bag's message bytes as they are (``tests/test_link_msgs.py`` checks both).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache

PX4_RELEASE = "v1.15.4"  # the px4_msgs release (PX4 v1.15) whose .msg files the tables follow


@dataclass(frozen=True)
class Message:
    """One px4_msgs message: ``name`` (``VehicleOdometry``), the ROS 2 topic it travels on
    (``/fmu/out/vehicle_odometry``), its fields ((name, type), in .msg order) and the
    constants this package uses ((name, type, value))."""

    name: str
    topic: str
    fields: tuple[tuple[str, str], ...]
    constants: tuple[tuple[str, str, int], ...] = ()

    @property
    def ros_type(self) -> str:
        return f"px4_msgs/msg/{self.name}"

    @property
    def dds_type(self) -> str:
        return f"px4_msgs::msg::dds_::{self.name}_"

    @property
    def dds_topic(self) -> str:
        return "rt" + self.topic

    def field_names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.fields)


VEHICLE_ODOMETRY = Message(
    "VehicleOdometry", "/fmu/out/vehicle_odometry",
    (("timestamp", "uint64"), ("timestamp_sample", "uint64"), ("pose_frame", "uint8"),
     ("position", "float32[3]"), ("q", "float32[4]"), ("velocity_frame", "uint8"),
     ("velocity", "float32[3]"), ("angular_velocity", "float32[3]"),
     ("position_variance", "float32[3]"), ("orientation_variance", "float32[3]"),
     ("velocity_variance", "float32[3]"), ("reset_counter", "uint8"), ("quality", "int8")),
    (("POSE_FRAME_NED", "uint8", 1), ("VELOCITY_FRAME_NED", "uint8", 1)),
)  # fmt: skip

BATTERY_STATUS = Message(
    "BatteryStatus", "/fmu/out/battery_status",
    (("timestamp", "uint64"), ("connected", "bool"), ("voltage_v", "float32"),
     ("voltage_filtered_v", "float32"), ("current_a", "float32"),
     ("current_filtered_a", "float32"), ("current_average_a", "float32"),
     ("discharged_mah", "float32"), ("remaining", "float32"), ("scale", "float32"),
     ("time_remaining_s", "float32"), ("temperature", "float32"), ("cell_count", "uint8"),
     ("source", "uint8"), ("priority", "uint8"), ("capacity", "uint16"),
     ("cycle_count", "uint16"), ("average_time_to_empty", "uint16"),
     ("serial_number", "uint16"), ("manufacture_date", "uint16"),
     ("state_of_health", "uint16"), ("max_error", "uint16"), ("id", "uint8"),
     ("interface_error", "uint16"), ("voltage_cell_v", "float32[14]"),
     ("max_cell_voltage_delta", "float32"), ("is_powering_off", "bool"),
     ("is_required", "bool"), ("faults", "uint16"), ("custom_faults", "uint32"),
     ("warning", "uint8"), ("mode", "uint8"), ("average_power", "float32"),
     ("available_energy", "float32"), ("full_charge_capacity_wh", "float32"),
     ("remaining_capacity_wh", "float32"), ("design_capacity", "float32"),
     ("average_time_to_full", "uint16"), ("over_discharge_count", "uint16"),
     ("nominal_voltage", "float32")),
    (("BATTERY_SOURCE_POWER_MODULE", "uint8", 0),),
)  # fmt: skip

OFFBOARD_CONTROL_MODE = Message(
    "OffboardControlMode", "/fmu/in/offboard_control_mode",
    (("timestamp", "uint64"), ("position", "bool"), ("velocity", "bool"),
     ("acceleration", "bool"), ("attitude", "bool"), ("body_rate", "bool"),
     ("thrust_and_torque", "bool"), ("direct_actuator", "bool")),
)  # fmt: skip

ACTUATOR_MOTORS = Message(
    "ActuatorMotors", "/fmu/in/actuator_motors",
    (("timestamp", "uint64"), ("timestamp_sample", "uint64"), ("reversible_flags", "uint16"),
     ("control", "float32[12]")),
    (("NUM_CONTROLS", "uint8", 12),),
)  # fmt: skip

ACTUATOR_SERVOS = Message(
    "ActuatorServos", "/fmu/in/actuator_servos",
    (("timestamp", "uint64"), ("timestamp_sample", "uint64"), ("control", "float32[8]")),
    (("NUM_CONTROLS", "uint8", 8),),
)  # fmt: skip

MESSAGES = {m.name: m for m in (VEHICLE_ODOMETRY, BATTERY_STATUS, OFFBOARD_CONTROL_MODE,
                                ACTUATOR_MOTORS, ACTUATOR_SERVOS)}  # fmt: skip

_ARRAY = re.compile(r"^(?P<base>\w+)\[(?P<n>\d+)\]$")


def _split(ftype: str) -> tuple[str, int | None]:
    """('float32', 3) for 'float32[3]', ('uint8', None) for a scalar."""
    m = _ARRAY.match(ftype)
    return (m["base"], int(m["n"])) if m else (ftype, None)


def msg_definition(msg: Message) -> str:
    """The ROS 2 ``.msg`` text of ``msg`` (fields in order, then the constants kept)."""
    lines = [f"{ftype} {name}" for name, ftype in msg.fields]
    lines += [f"{ctype} {name}={value}" for name, ctype, value in msg.constants]
    return "\n".join(lines) + "\n"


@cache
def dds_type(name: str):
    """The Cyclone DDS struct of message ``name`` (an ``IdlStruct`` subclass, final, with the
    ROS 2 type name), built from its table on first use."""
    from cyclonedds.idl import make_idl_struct
    from cyclonedds.idl import types as T

    prim = {"bool": bool, "uint8": T.uint8, "int8": T.int8, "uint16": T.uint16,
            "uint32": T.uint32, "uint64": T.uint64, "float32": T.float32}  # fmt: skip
    msg = MESSAGES[name]
    fields = {}
    for fname, ftype in msg.fields:
        base, n = _split(ftype)
        fields[fname] = prim[base] if n is None else T.array[prim[base], n]
    return make_idl_struct(f"{msg.name}_", msg.dds_type, fields)


def zero_sample(name: str, **values):
    """A sample of message ``name``: every field 0 (false, arrays of zeros) but ``values``."""
    msg = MESSAGES[name]
    kw = {}
    for fname, ftype in msg.fields:
        base, n = _split(ftype)
        zero = False if base == "bool" else (0.0 if base.startswith("float") else 0)
        kw[fname] = zero if n is None else [zero] * n
    unknown = set(values) - set(kw)
    if unknown:
        raise KeyError(f"{name}: no field {', '.join(sorted(unknown))}")
    kw.update(values)
    return dds_type(name)(**kw)
