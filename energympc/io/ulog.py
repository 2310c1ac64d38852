"""PX4 ULog (.ulg) through ``pyulog``: pack current and voltage against motor throttle.

Default mapping (PX4 topics; the report's autopilot is a Pixhawk 4):

    battery_status.current_a, battery_status.voltage_v     -> current_a, voltage_v
    actuator_motors.control[i]   (normalised [0, 1]; NaN = disarmed -> 0)   -> dF
    or actuator_outputs.output[i] (PWM us, mapped with the ESC range)       -> dF

:func:`write_ulog` writes a minimal, valid ULog (file header, flag bits, formats, subscriptions,
data messages; format version 1 of the PX4 ULog specification) so that tests and demos can build
small logs from code without an autopilot.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from .csv_reader import esc_to_throttle

_MAGIC = b"ULog\x01\x12\x35"
_TYPES = {"uint64_t": "Q", "float": "f", "double": "d", "int32_t": "i", "uint8_t": "B"}


def _sel(ulog, topic: str, src):
    hits = [d for d in ulog.data_list if d.name == topic]
    if not hits:
        names = sorted({d.name for d in ulog.data_list})
        raise InputError(f"{src}: topic '{topic}' not in the log; it has {', '.join(names)}")
    return min(hits, key=lambda d: d.multi_id)


def _field(d, field: str, src):
    if field not in d.data:
        raise InputError(f"{src}: topic '{d.name}' has no field '{field}'")
    return np.asarray(d.data[field], dtype=float)


def read_ulog(
    path: str | Path,
    *,
    motor: int = 0,
    throttle_topic: str | None = None,
    esc_range_us: tuple[float, float] = (1000.0, 2000.0),
) -> pd.DataFrame:
    """DataFrame (t_s, current_a, voltage_v, dF) on the battery_status timestamps.

    Throttle is held from the last actuator sample (zero-order hold: a command holds until the
    next one). ``throttle_topic`` is 'actuator_motors' or 'actuator_outputs' (auto when None).
    """
    from pyulog import ULog

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: file not found")
    try:
        ulog = ULog(str(p), ["battery_status", "actuator_motors", "actuator_outputs"])
    except Exception as e:  # pyulog raises plain exceptions on malformed files
        raise InputError(f"{p}: cannot read as a PX4 ULog ({e.__class__.__name__})") from None
    bat = _sel(ulog, "battery_status", p)
    t = _field(bat, "timestamp", p) * 1e-6
    cur = _field(bat, "current_a", p)
    volt = _field(bat, "voltage_v", p)
    names = {d.name for d in ulog.data_list}
    topic = throttle_topic or ("actuator_motors" if "actuator_motors" in names else None)
    topic = topic or "actuator_outputs"
    act = _sel(ulog, topic, p)
    ta = _field(act, "timestamp", p) * 1e-6
    if topic == "actuator_motors":
        thr = _field(act, f"control[{motor}]", p)
        thr = np.where(np.isnan(thr), 0.0, thr)  # PX4: NaN means disarmed (motor stopped)
    else:
        pwm = _field(act, f"output[{motor}]", p)
        thr = esc_to_throttle(pwm, *esc_range_us, p, f"{topic}.output[{motor}]")
    idx = np.searchsorted(ta, t, side="right") - 1
    keep = idx >= 0  # battery samples before the first actuator sample have no throttle
    if not keep.any():
        raise InputError(f"{p}: topic 'battery_status' has no sample after the first {topic}")
    t0 = t[keep][0]
    df = pd.DataFrame(
        {
            "t_s": t[keep] - t0,
            "current_a": cur[keep],
            "voltage_v": volt[keep],
            "dF": thr[idx[keep]],
        }
    )
    for col in ("current_a", "voltage_v"):
        bad = ~np.isfinite(df[col].to_numpy())
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f"{p}: topic 'battery_status' field '{col}' sample {i}: NaN")
    df.attrs["source"] = str(p)
    return df


# --------------------------------------------------------------------------------------------
def _msg(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def write_ulog(
    path: str | Path, topics: dict[str, dict[str, np.ndarray]], params: dict | None = None
) -> Path:
    """Write a minimal ULog: ``topics`` maps name -> {field: array}; ``timestamp`` (uint64, us)
    is required; fields named ``name[i]`` become one float array ``float[n] name``. A key
    ``name#k`` is instance (multi id) k of topic ``name`` (same fields as the first).
    ``params`` (name -> int or float) become the initial parameters (int32_t / float)."""
    out = bytearray(_MAGIC + bytes([1]) + struct.pack("<Q", 0))
    out += _msg("B", bytes(16) + struct.pack("<3Q", 0, 0, 0))  # no compat/incompat flags
    for name, val in (params or {}).items():
        kind, code = ("int32_t", "<i") if isinstance(val, int) else ("float", "<f")
        key = f"{kind} {name}".encode()
        out += _msg("P", bytes([len(key)]) + key + struct.pack(code, val))
    layouts = []
    formats_done = set()
    for msg_id, (key, fields) in enumerate(topics.items()):
        name, _, multi = key.partition("#")
        arrays = {}
        for key, val in fields.items():
            base = key.split("[")[0]
            arrays.setdefault(base, []).append(np.asarray(val))
        defs, fmt = ["uint64_t timestamp"], "<Q"
        for base, cols in arrays.items():
            if base == "timestamp":
                continue
            if len(cols) == 1 and f"{base}[0]" not in fields:
                defs.append(f"float {base}")
            else:
                defs.append(f"float[{len(cols)}] {base}")
            fmt += "f" * len(cols)
        if name not in formats_done:
            out += _msg("F", f"{name}:{';'.join(defs)};".encode())
            formats_done.add(name)
        cols = [np.asarray(fields["timestamp"], dtype=np.uint64)]
        cols += [c for b, cs in arrays.items() if b != "timestamp" for c in cs]
        layouts.append((msg_id, name, fmt, cols, int(multi or 0)))
    for msg_id, name, _, _, multi in layouts:
        out += _msg("A", struct.pack("<BH", multi, msg_id) + name.encode())
    events = []
    for msg_id, _, fmt, cols, _ in layouts:
        for k in range(len(cols[0])):
            row = [int(cols[0][k])] + [float(c[k]) for c in cols[1:]]
            events.append((row[0], msg_id, struct.pack(fmt, *row)))
    for _, msg_id, payload in sorted(events, key=lambda e: (e[0], e[1])):
        out += _msg("D", struct.pack("<H", msg_id) + payload)
    p = Path(path)
    p.write_bytes(bytes(out))
    return p
