"""The battery series of a ROS 2 bag of the PX4 topics (``energympc fly --record``, ``energympc
sitl --record``, or ``ros2 bag record`` of a PX4 vehicle through its uXRCE-DDS agent), for
:func:`energympc.io.battery_log.read_battery_log`:

- ``/fmu/out/battery_status`` (``px4_msgs/msg/BatteryStatus``): ``timestamp`` [us] -> t_s,
  ``voltage_v``, ``current_a`` (PX4's -1: no current sensor), ``discharged_mah``; the pack's
  ``cell_count`` and ``capacity`` [mAh] are the log's battery settings;
- ``/fmu/in/actuator_motors`` (or ``/fmu/out/actuator_motors``): the throttle, the mean of the
  motor outputs in use (NaN = stopped, read as 0), held at the battery samples' times.

The message definitions are read from the bag itself (rosbag2 stores them; rosbags decodes with
them): no px4_msgs installation is needed. A bag is its folder (with ``metadata.yaml``) or, for
an MCAP bag, the ``.mcap`` file. :mod:`.rosbag` reads the report's bench bags by a topic mapping.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .log_params import LogBatteryParams

BATTERY_TOPIC = "/fmu/out/battery_status"
MOTOR_TOPICS = ("/fmu/in/actuator_motors", "/fmu/out/actuator_motors")
MCAP_MAGIC = b"\x89MCAP0\r\n"


def bag_root(p: Path) -> Path | None:
    """The bag ``p`` is or is in (its folder with metadata.yaml, or an .mcap file), else None."""
    if p.is_dir():
        return p if (p / "metadata.yaml").is_file() else None
    if p.suffix.lower() in (".db3", ".mcap") and (p.parent / "metadata.yaml").is_file():
        return p.parent
    return None


def is_mcap(head: bytes) -> bool:
    return head.startswith(MCAP_MAGIC)


def _messages(reader, conns, src, topic):
    try:
        for conn, _, raw in reader.messages(connections=conns):
            yield reader.deserialize(raw, conn.msgtype)
    except Exception as e:  # rosbags raises its own types for undecodable data
        raise InputError(f"{src}: topic '{topic}': cannot decode ({e.__class__.__name__}: "
                         f"{e}); expected px4_msgs messages with their definitions in the "
                         "bag") from None  # fmt: skip


def _battery(reader, src, warnings):
    conns = [c for c in reader.connections if c.topic == BATTERY_TOPIC]
    if not conns:
        have = ", ".join(sorted({c.topic for c in reader.connections})) or "none"
        raise InputError(f"{src}: topic '{BATTERY_TOPIC}' not in the bag; it has {have}")
    rows, packs = [], {}
    for m in _messages(reader, conns, src, BATTERY_TOPIC):
        rows.append((int(m.timestamp), float(m.voltage_v), float(m.current_a),
                     float(m.discharged_mah), int(getattr(m, "id", 0))))  # fmt: skip
        packs.setdefault(int(getattr(m, "id", 0)), (int(m.cell_count), int(m.capacity)))
    a = np.array(rows, float).reshape(-1, 5)
    ids = np.unique(a[:, 4])
    if ids.size > 1:  # several packs: the one with most samples
        best = max(ids, key=lambda i: int((a[:, 4] == i).sum()))
        warnings.append(f"battery_status: {ids.size} batteries (id); used id {int(best)}")
        a = a[a[:, 4] == best]
    cells, cap = packs.get(int(a[0, 4]), (0, 0)) if len(a) else (0, 0)
    no_cur = a[:, 2] == -1.0
    if len(a) and no_cur.all():
        raise InputError(f"{src}: topic '{BATTERY_TOPIC}' field 'current_a' is -1 throughout "
                         "(no current sensor); expected a measured current")  # fmt: skip
    if no_cur.any():
        warnings.append(f"battery_status: {int(no_cur.sum())} samples with current -1 dropped")
        a[no_cur, 2] = np.nan
    mah = a[:, 3] if len(a) and (a[:, 3] >= 0).all() else None
    return a[:, 0] * 1e-6, a[:, 1], a[:, 2], mah, (cells, cap)


def _throttle(reader, src, warnings):
    for topic in MOTOR_TOPICS:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            continue
        t, ctl = [], []
        for m in _messages(reader, conns, src, topic):
            t.append(int(m.timestamp) * 1e-6)
            ctl.append(np.asarray(m.control, float))
        if not ctl:
            continue
        c = np.vstack(ctl)
        used = np.isfinite(c).any(axis=0)
        if not used.any():
            continue
        thr = np.nan_to_num(c[:, used], nan=0.0).mean(axis=1)
        chans = ", ".join(map(str, np.flatnonzero(used)))
        warnings.append(f"throttle: mean of {topic} control[{chans}] (NaN = stopped read as 0)")
        return np.asarray(t), np.clip(thr, 0.0, 1.0)
    warnings.append("no actuator_motors: no throttle column")
    return None


def _pack_params(cells: int, capacity_mah: int) -> LogBatteryParams:
    kw, src = {}, {}
    if cells > 0:
        kw["cells"], src["cells"] = cells, f"battery_status.cell_count = {cells}"
    if capacity_mah > 0:
        kw["capacity_ah"] = capacity_mah / 1000.0
        src["capacity_ah"] = f"battery_status.capacity = {capacity_mah} mAh"
    return LogBatteryParams(**kw, sources=src)


def read_bag_battery(p: Path, src) -> dict:
    """The battery series of bag ``p``: t_s [s], voltage_v, current_a, discharged_mah (or
    None), throttle (t, values) or None, log_params and warnings (module docstring)."""
    from rosbags.highlevel import AnyReader

    root = bag_root(p) or p
    warnings: list[str] = []
    try:
        reader = AnyReader([root])
        reader.open()
    except Exception as e:  # rosbags raises its own types for every malformed bag
        raise InputError(f"{src}: cannot open as a ROS 2 bag ({e.__class__.__name__}: {e})"
                         ) from None  # fmt: skip
    try:
        t, volt, cur, mah, pack = _battery(reader, src, warnings)
        th = _throttle(reader, src, warnings)
    finally:
        reader.close()
    return {"t_s": t, "voltage_v": volt, "current_a": cur, "discharged_mah": mah,
            "throttle": th, "log_params": _pack_params(*pack), "warnings": warnings}  # fmt: skip
