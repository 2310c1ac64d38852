"""ROS 1 (.bag) and ROS 2 (folder with metadata.yaml, or .mcap/.db3) bags through ``rosbags``.

The report's bags hold the actuator commands and the Bota force/torque sensor
(``geometry_msgs/WrenchStamped``). A topic mapping says which fields become which channels:

    topics:
      /bota/wrench: {fn_n: wrench.force.x, fe_n: wrench.force.y, fd_n: wrench.force.z,
                     tx_nm: wrench.torque.x, ty_nm: wrench.torque.y, tz_nm: wrench.torque.z}
      /tvc/commands: {dR: data[0], dP: data[1], dF: data[2], dFdiff: data[3]}

Each topic gives one DataFrame with ``t_s`` (header stamp when the message has one, else the
bag receive time; ``time: bag`` forces the latter), in seconds from the first message of the bag.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError

_PART = re.compile(r"^(?P<name>[A-Za-z_]\w*)(?:\[(?P<idx>\d+)\])?$")


def _get(msg, path: str, src, topic: str) -> float:
    obj = msg
    for part in path.split("."):
        m = _PART.match(part)
        if not m or not hasattr(obj, m["name"]):
            raise InputError(f"{src}: topic '{topic}': message has no field '{path}'")
        obj = getattr(obj, m["name"])
        if m["idx"] is not None:
            try:
                obj = obj[int(m["idx"])]
            except (IndexError, TypeError):
                raise InputError(
                    f"{src}: topic '{topic}': field '{path}' index out of range"
                ) from None
    try:
        return float(obj)
    except (TypeError, ValueError):
        raise InputError(f"{src}: topic '{topic}': field '{path}' is not a number") from None


def read_bag(path: str | Path, topics: dict, *, time: str = "header") -> dict[str, pd.DataFrame]:
    """Read mapped fields of each topic; returns topic -> DataFrame (t_s + channels)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: file not found")
    if time not in ("header", "bag"):
        raise InputError(f"{p}: key 'time': expected 'header' or 'bag', got {time!r}")
    try:
        reader = AnyReader([p], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as e:  # rosbags raises its own types for every malformed bag
        raise InputError(f"{p}: cannot open as a ROS bag ({e.__class__.__name__}: {e})") from None
    try:
        available = sorted({c.topic for c in reader.connections})
        rows: dict[str, list] = {}
        for topic, fields in topics.items():
            conns = [c for c in reader.connections if c.topic == topic]
            if not conns:
                raise InputError(
                    f"{p}: topic '{topic}' not in the bag; it has {', '.join(available) or 'none'}"
                )
            if not isinstance(fields, dict) or not fields:
                raise InputError(f"{p}: topic '{topic}': expected a mapping channel -> field")
            data = []
            for conn, t_ns, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                t = int(t_ns)
                if time == "header" and hasattr(msg, "header"):
                    st = msg.header.stamp
                    t = int(st.sec) * 10**9 + int(st.nanosec)
                # integer nanoseconds until t0 is subtracted: epoch seconds in float64 would
                # keep only ~0.2 us, and jitter the 5 ms grid
                data.append((t, [_get(msg, f, p, topic) for f in fields.values()]))
            if not data:
                raise InputError(f"{p}: topic '{topic}' has no messages")
            rows[topic] = data
    finally:
        reader.close()
    t0 = min(min(r[0] for r in data) for data in rows.values())
    out = {}
    for topic, data in rows.items():
        t = np.array([(r[0] - t0) for r in data], dtype=float) * 1e-9
        df = pd.DataFrame(np.array([r[1] for r in data], dtype=float), columns=list(topics[topic]))
        df.insert(0, "t_s", t)
        df.attrs["source"] = f"{p}:{topic}"
        out[topic] = df
    return out
