"""What passed on the link, as a ROS 2 bag (rosbag2, sqlite3 storage, version 9) with the
px4_msgs types of :mod:`.px4_msgs`: one connection per topic, on its ROS 2 name
(``/fmu/out/battery_status``), typed ``px4_msgs/msg/BatteryStatus``, the ``.msg`` definition
stored in the bag (a reader needs nothing else: :mod:`energympc.io.px4_bag`, ``ros2 bag``).

The samples are kept in memory, as their CDR bytes (a sample's DDS serialisation is the bag's
message format), and written when the run ends: into a temporary folder beside the target,
renamed onto it (a crash or Ctrl-C leaves no half-written bag). Each message is stamped with
the host's clock [ns since the epoch] when it was sent or received.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from ..errors import InputError
from . import px4_msgs as P


def check_new_bag(path: str | Path, option: str = "--record") -> Path:
    """A path for a new bag (rosbag2 refuses to write into an existing one)."""
    p = Path(path)
    if p.exists():
        raise InputError(f"{option} {p}: exists; expected a new path for the bag (a folder)")
    return p


def typestore():
    """A rosbags type store holding the px4_msgs types of the link."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.EMPTY)
    for m in P.MESSAGES.values():
        ts.register(get_types_from_msg(P.msg_definition(m), m.ros_type))
    return ts


class Recorder:
    """The link's traffic for a bag at ``path`` (:meth:`add` per sample, :meth:`write` at the
    end)."""

    def __init__(self, path: str | Path):
        self.path = check_new_bag(path)
        self.rows: list[tuple[int, str, bytes]] = []

    def add(self, name: str, sample, t_ns: int | None = None) -> None:
        """Keep ``sample`` of message ``name`` (sent or received now, or at ``t_ns``)."""
        self.rows.append((time.time_ns() if t_ns is None else t_ns, name, sample.serialize()))

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for _, name, _ in self.rows:
            out[name] = out.get(name, 0) + 1
        return out

    def write(self) -> Path:
        """Write the bag (atomically) and return its path."""
        from rosbags.rosbag2 import Writer

        from ..io.atomic import staged_folder

        ts = typestore()
        with staged_folder(self.path) as tmp:
            inner = Path(tmp) / self.path.name  # rosbag2 names its files after the folder
            with Writer(inner, version=9) as w:
                names = {name for _, name, _ in self.rows}  # the topics that carried samples
                conns = {m.name: w.add_connection(m.topic, m.ros_type, typestore=ts)
                         for m in P.MESSAGES.values() if m.name in names}  # fmt: skip
                for t_ns, name, raw in sorted(self.rows, key=lambda r: r[0]):
                    w.write(conns[name], t_ns, raw)
            for entry in inner.iterdir():
                os.replace(entry, Path(tmp) / entry.name)
            inner.rmdir()
        return self.path
