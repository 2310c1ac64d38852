"""MAVLink telemetry, recorded (.tlog) or live (a ``udpin:``/``udp:``/``tcp:`` URL), through
pymavlink's MAVLink 2 ``common`` dialect (it also decodes MAVLink 1 frames).

A tlog is what a ground station records: each message preceded by its receive time, a 64-bit
big-endian count of microseconds since 1970. A live URL is read for ``duration_s`` after the
first battery message, or until ``samples`` battery messages; options follow a ``?``:
``udpin:0.0.0.0:14550?duration_s=120&samples=3000&timeout_s=10`` (defaults 60 s, no sample
limit, 10 s for the first battery message). On a live link the battery parameters are asked for
(PARAM_REQUEST_READ, once, on the first message from the vehicle).

Read (:func:`read_mavlink`, the battery series :func:`.battery_log.read_battery_log` finishes):

    BATTERY_STATUS voltages[10] + voltages_ext[4]  uint16 mV per cell (UINT16_MAX / 0 unused; a
                   pack without cell sensing sends its voltage split in 65534 mV entries): their
                   sum -> voltage_v, 1 mV
                   current_battery    int16 cA, -1 = not measured -> current_a, 10 mA
                   current_consumed   int32 mAh, -1 = not given   -> discharged_mah, 1 mAh
    SYS_STATUS     voltage_battery    uint16 mV, UINT16_MAX = not sent; current_battery int16 cA:
                   used only where no BATTERY_STATUS is in the stream
    SERVO_OUTPUT_RAW servo1..16_raw   uint16 us -> throttle (mean of the moving outputs, 1 us)
    PARAM_VALUE    BATT_CAPACITY, MOT_BAT_VOLT_* (ArduPilot), BAT1_* (PX4) -> log_params
    HEARTBEAT      autopilot (PX4 / ArduPilot: which parameter names apply)
    ODOMETRY       (:func:`read_mavlink_odometry`) float32 position, quaternion [qw, qx, qy, qz],
                   velocity (local NED, or body FRD rotated to NED), body rates

Times are the tlog stamps (1 us), or the receive time on a live link. Write: :func:`write_tlog`
(a battery table and an odometry table -> tlog with the encodings above), :func:`send_records`
(the same messages to a URL in real time or faster, answering parameter requests: the sender of
the loopback tests).
"""

from __future__ import annotations

import re
import struct
import time
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd

from ..errors import InputError
from .files import read_input_bytes
from .log_params import LogBatteryParams, ardupilot_battery_params, px4_battery_params

HEARTBEAT, SYS_STATUS, PARAM_VALUE, SERVO_OUTPUT_RAW = 0, 1, 22, 36
BATTERY_STATUS, ODOMETRY = 147, 331
PARAM_REQUEST_READ, PARAM_REQUEST_LIST = 20, 21
U16_NONE, CURRENT_NONE = 65535, -1  # "not sent" markers of the voltage and current fields
U16_CHUNK_MV = 65534  # a voltage above this goes on in the next cell entry
AUTOPILOTS = {"px4": 12, "ardupilot": 3}  # MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_ARDUPILOTMEGA
INT_TYPES = (1, 2, 3, 4, 5, 6)  # MAV_PARAM_TYPE_UINT8 .. INT32
FRAME_LOCAL_NED, FRAME_BODY_FRD = 1, 12
PARAM_NAMES = ("BATT_CAPACITY", "MOT_BAT_VOLT_MAX", "MOT_BAT_VOLT_MIN", "MOT_PWM_MIN",
               "MOT_PWM_MAX", "BAT1_N_CELLS", "BAT1_CAPACITY", "BAT1_R_INTERNAL",
               "BAT1_V_EMPTY", "BAT1_V_CHARGED")  # fmt: skip
GCS_SYSTEM, GCS_COMPONENT = 255, 190  # our own ids on a live link (MAV_COMP_ID_MISSIONPLANNER)
T0_US = 1_700_000_000_000_000  # the writer's first stamp (2023-11-14), fixed: same bytes each run
LIVE = {"duration_s": 60.0, "samples": None, "timeout_s": 10.0}
PARAM_WAIT_S = 1.0  # a live read waits this long after asking for the parameters
_URL = re.compile(r"^(udpin|udpout|udp|tcpin|tcp):([^:?/]+):(\d{1,5})(?:\?(.*))?$")
BATTERY_IDS = (BATTERY_STATUS, SYS_STATUS, PARAM_VALUE, HEARTBEAT, SERVO_OUTPUT_RAW)
ODOMETRY_COLUMNS = ("pn_m", "pe_m", "pd_m", "qw", "qx", "qy", "qz", "vn_mps", "ve_mps", "vd_mps",
                    "wx_radps", "wy_radps", "wz_radps")  # fmt: skip


def _dialect():
    from pymavlink.dialects.v20 import common

    return common


def _parser(system: int = GCS_SYSTEM, component: int = GCS_COMPONENT):
    mav = _dialect().MAVLink(None, srcSystem=system, srcComponent=component)
    mav.robust_parsing = True  # bad bytes on a live link become bad-data messages, not raises
    return mav


def is_mavlink_url(text) -> bool:
    """True for a live MAVLink connection string (``udpin:HOST:PORT[?options]``, udp, udpout,
    tcp, tcpin)."""
    return isinstance(text, str) and _URL.match(text) is not None


def parse_url(url: str) -> tuple[str, dict]:
    """(pymavlink connection string, options) of a live URL (module docstring)."""
    m = _URL.match(url)
    if m is None:
        raise InputError(f"{url}: expected a MAVLink URL like udpin:0.0.0.0:14550[?duration_s=60]")
    opts = dict(LIVE)
    for part in filter(None, (m[4] or "").split("&")):
        key, _, val = part.partition("=")
        if key not in LIVE:
            raise InputError(f"{url}: option '{key}': expected one of {', '.join(LIVE)}")
        try:
            v = int(val) if key == "samples" else float(val)
        except ValueError:
            v = -1
        if not v > 0 or v == float("inf"):
            raise InputError(f"{url}: option '{key}': expected a number > 0, got {val!r}")
        opts[key] = v
    return f"{m[1]}:{m[2]}:{m[3]}", opts


# -------------------------------------------------------------------------------------------- tlog
def _frame_len(buf, i: int) -> int | None:
    """Bytes of the MAVLink frame starting at ``buf[i]`` (v1 0xFE, v2 0xFD), None if no marker."""
    if i + 3 > len(buf):
        return None
    if buf[i] == 0xFE:
        return 8 + buf[i + 1]
    if buf[i] == 0xFD:
        return 12 + buf[i + 1] + (13 if buf[i + 2] & 1 else 0)  # 13 signature bytes when signed
    return None


def _msg_id(buf, i: int) -> int:
    if buf[i] == 0xFE:
        return buf[i + 5]
    return buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16


def is_tlog(head: bytes) -> bool:
    """True when ``head`` starts like a tlog: a stamp, a MAVLink frame, then the same again."""
    size = _frame_len(head, 8)
    if size is None or len(head) < 8 + 6:
        return False
    nxt = 8 + size
    return len(head) <= nxt + 8 or _frame_len(head, nxt + 8) is not None


def _tlog_records(path: Path, src, wanted, warnings) -> tuple[list, dict]:
    """((t [s, from the first stamp], message) of the ``wanted`` message ids, counts by id)."""
    buf = read_input_bytes(path, src)
    if not is_tlog(buf[:4096]):
        raise InputError(
            f"{src}: not a MAVLink telemetry log (expected a .tlog: each MAVLink frame preceded "
            "by a 64-bit big-endian microsecond timestamp)"
        )
    mav, out, bad, seen = _parser(), [], 0, {}
    i, n, t0 = 0, len(buf), int.from_bytes(buf[:8], "big")
    while i + 8 < n:
        size = _frame_len(buf, i + 8)
        if size is None or i + 8 + size > n:
            if size is not None:  # the last frame cut short (recording stopped mid-write)
                warnings.append(f"tlog: truncated last record at byte {i} ignored")
                break
            bad += 1  # resynchronise: the next offset where a stamp and a frame marker line up
            i = next((k for k in range(i + 1, n - 8) if _frame_len(buf, k + 8) is not None), n)
            continue
        frame, mid = buf[i + 8 : i + 8 + size], _msg_id(buf, i + 8)
        seen[mid] = seen.get(mid, 0) + 1
        if mid in wanted:
            try:
                msg = mav.decode(bytearray(frame))
            except Exception:  # pymavlink raises MAVError (CRC, length) and struct errors
                bad += 1
            else:
                out.append(((int.from_bytes(buf[i : i + 8], "big") - t0) * 1e-6, msg))
        i += 8 + size
    if bad:
        warnings.append(f"tlog: {bad} unreadable records skipped (bad CRC or framing)")
    return out, seen


# ------------------------------------------------------------------------------------------- live
def _live_records(url: str, wanted, warnings, *, stop_on=None) -> tuple[list, dict]:
    """Messages from a live link (module docstring) -> ((t [s], message) list, counts by id)."""
    from pymavlink import mavutil

    base, o = parse_url(url)
    try:
        conn = mavutil.mavlink_connection(base, source_system=GCS_SYSTEM,
                                          source_component=GCS_COMPONENT, retries=1)  # fmt: skip
    except Exception as e:  # OSError (address in use, refused) and pymavlink's own
        why = f"{e.__class__.__name__}: {e}"
        raise InputError(f"{url}: cannot open the MAVLink link ({why})") from None
    mav, out, seen = _parser(), [], {}
    t_open, first, asked = time.monotonic(), None, None
    stop_on = stop_on or (BATTERY_STATUS, SYS_STATUS)
    try:
        while True:
            now = time.monotonic()
            count = max((seen.get(k, 0) for k in stop_on), default=0)
            if first is None and now - t_open > o["timeout_s"]:
                got = ", ".join(_names(seen)) or "nothing"
                raise InputError(
                    f"{url}: no {' or '.join(_names(dict.fromkeys(stop_on, 1)))} message within "
                    f"{o['timeout_s']:g} s (got {got}); expected a MAVLink vehicle sending to "
                    "this address"
                )
            waited = asked is None or now - asked >= PARAM_WAIT_S
            if first is not None and (now - first >= o["duration_s"] or (
                    o["samples"] is not None and count >= o["samples"] and waited)):  # fmt: skip
                break
            data = conn.recv() if conn.select(0.02) else b""
            for msg in mav.parse_buffer(data or b"") or []:
                mid = msg.get_msgId()
                if mid < 0 or msg.get_srcSystem() == GCS_SYSTEM:
                    continue  # bad data, or another ground station
                seen[mid] = seen.get(mid, 0) + 1
                if asked is None:
                    asked = time.monotonic()
                    _request_params(conn, mav, msg.get_srcSystem(), msg.get_srcComponent())
                if mid in stop_on and first is None:
                    first = time.monotonic()
                if mid in wanted and (o["samples"] is None or mid not in stop_on
                                      or seen[mid] <= o["samples"]):  # fmt: skip
                    out.append((time.time(), msg))
    finally:
        conn.close()
    warnings.append(f"live MAVLink {url}: {time.monotonic() - t_open:.1f} s read")
    return out, seen


def _request_params(conn, mav, system: int, component: int) -> None:
    for name in PARAM_NAMES:
        req = _dialect().MAVLink_param_request_read_message(system, component, name.encode(), -1)
        conn.write(_pack(req, mav))


def _names(seen: dict) -> list[str]:
    m = _dialect().mavlink_map
    return [m[k].msgname if k in m else f"#{k}" for k in sorted(seen, key=lambda k: -seen[k])][:8]


def _records(source, src, wanted, warnings, stop_on=None):
    if is_mavlink_url(source):
        return _live_records(source, wanted, warnings, stop_on=stop_on)
    return _tlog_records(Path(source), src, wanted, warnings)


# ------------------------------------------------------------------------------------------ read
def _param_value(msg, autopilot: str | None) -> float:
    """PX4 sends integer parameters bit for bit in the float field (param encode bytewise); a
    denormal float of an integer type says so when the heartbeat is missing."""
    v = float(msg.param_value)
    bytewise = autopilot == "px4" or (v != 0.0 and abs(v) < 1e-30)
    if msg.param_type in INT_TYPES and bytewise:
        return float(struct.unpack("<i", struct.pack("<f", v))[0])
    return v


def _autopilot(recs, system: int, params_names) -> str | None:
    kinds = {m.autopilot for _, m in recs if m.get_msgId() == HEARTBEAT
             and m.get_srcSystem() == system}  # fmt: skip
    for name, code in AUTOPILOTS.items():
        if code in kinds:
            return name
    if any(k.startswith(("BATT", "MOT_")) for k in params_names):
        return "ardupilot"
    return "px4" if any(k.startswith("BAT") for k in params_names) else None


def _battery_arrays(m) -> tuple[float, float, float]:
    """(voltage [V], current [A], discharged [mAh]) of one BATTERY_STATUS / SYS_STATUS."""
    if m.get_msgId() == SYS_STATUS:
        v = np.nan if m.voltage_battery == U16_NONE else m.voltage_battery * 1e-3
        i = np.nan if m.current_battery == CURRENT_NONE else m.current_battery * 1e-2
        return v, i, np.nan
    cells = [c for c in m.voltages if c != U16_NONE] + [c for c in (m.voltages_ext or []) if c]
    v = sum(cells) * 1e-3 if cells else np.nan
    i = np.nan if m.current_battery == CURRENT_NONE else m.current_battery * 1e-2
    return v, i, (np.nan if m.current_consumed < 0 else float(m.current_consumed))


def _pick_battery(recs, src, seen, warnings):
    """The battery messages used: BATTERY_STATUS of the (system, component, id) with voltage and
    current and the most samples; SYS_STATUS where no BATTERY_STATUS came."""
    groups: dict = {}
    for t, m in recs:
        mid = m.get_msgId()
        if mid in (BATTERY_STATUS, SYS_STATUS):
            key = (mid == SYS_STATUS, m.get_srcSystem(), m.get_srcComponent(),
                   getattr(m, "id", 0))  # fmt: skip
            groups.setdefault(key, []).append((t, *_battery_arrays(m)))
    if not groups:
        has = ", ".join(_names(seen)) or "no MAVLink messages"
        raise InputError(f"{src}: no BATTERY_STATUS or SYS_STATUS battery messages in the MAVLink "
                         f"stream; it has {has}")  # fmt: skip

    def score(item):
        key, rows = item
        a = np.array(rows, float)
        has_v, has_i = bool(np.nanmax(np.r_[a[:, 1], 0]) > 0), bool(np.isfinite(a[:, 2]).any())
        return (not key[0], has_v and has_i, has_v, len(rows), -key[3])

    (sys_status, system, comp, bid), rows = max(groups.items(), key=score)
    msg = "SYS_STATUS" if sys_status else "BATTERY_STATUS"
    if sys_status:
        warnings.append("no BATTERY_STATUS in the stream: used SYS_STATUS voltage_battery and "
                        "current_battery")  # fmt: skip
    others = [k for k in groups if k[0] == sys_status and k != (sys_status, system, comp, bid)]
    if others:
        warnings.append(f"{msg}: {len(others) + 1} batteries/senders; used system {system} "
                        f"component {comp} battery {bid} (the most samples)")  # fmt: skip
    return msg, system, bid, np.array(rows, float)


def _throttle(recs, system, params, esc_range_us, user_range, src, warnings):
    from .dataflash import _pwm_range, motor_channels, pwm_to_throttle

    outs = [(t, m) for t, m in recs if m.get_msgId() == SERVO_OUTPUT_RAW
            and m.get_srcSystem() == system and m.port == 0]  # fmt: skip
    if not outs:
        return None
    pwm = {f"servo{k}_raw": np.array([float(getattr(m, f"servo{k}_raw") or 0) for _, m in outs])
           for k in range(1, 17)}  # fmt: skip
    motors = motor_channels(pwm)
    if not motors:
        return None
    lo, hi = _pwm_range(SimpleNamespace(params=params), esc_range_us, warnings, user_range)
    thr, below = [], 0
    for k in motors:
        v, nb = pwm_to_throttle(pwm[k], lo, hi, src, f"SERVO_OUTPUT_RAW.{k}")
        thr.append(v)
        below += nb
    warnings.append(f"throttle: mean of SERVO_OUTPUT_RAW {', '.join(motors)} (the outputs that "
                    "move; assumed motors)")  # fmt: skip
    if below:
        warnings.append(f"throttle: {below} output samples below {lo:g} us (disarmed) read as 0")
    return np.array([t for t, _ in outs]), np.mean(thr, axis=0)


def _where(text: str) -> str:
    """'ULog parameter BAT1_CAPACITY = 2200 mAh' / 'PARM ...' -> 'MAVLink PARAM_VALUE ...'."""
    for old in ("ULog parameter ", "PARM "):
        if text.startswith(old):
            return "MAVLink PARAM_VALUE " + text[len(old) :]
    return text


def _relabel(lp: LogBatteryParams) -> LogBatteryParams:
    """The settings' sources name the MAVLink message they came in."""
    pack = {k: (v, _where(w)) for k, (v, w) in lp.pack_v.items()}
    return replace(lp, sources={k: _where(v) for k, v in lp.sources.items()}, pack_v=pack)


def read_mavlink(source, *, src=None, esc_range_us=(1000.0, 2000.0), user_range=False) -> dict:
    """Battery series of a tlog or a live URL (module docstring): a dict with t_s [s],
    voltage_v, current_a, discharged_mah (None when not sent), throttle / throttle_t_s (None
    without motor outputs), message, log_params and warnings, for
    :func:`.battery_log.read_battery_log` to finish."""
    src = src or source
    warnings: list[str] = []
    recs, seen = _records(source, src, BATTERY_IDS, warnings)
    msg, system, bid, rows = _pick_battery(recs, src, seen, warnings)
    params = {}
    for _, m in recs:
        if m.get_msgId() == PARAM_VALUE and m.get_srcSystem() == system:
            params[m.param_id] = m
    ap = _autopilot(recs, system, params)
    params = {k: _param_value(m, ap) for k, m in params.items()}
    if ap == "ardupilot":
        log_params = ardupilot_battery_params(params, bid)
    elif ap == "px4":
        log_params = px4_battery_params(params, bid)
    else:
        log_params = LogBatteryParams()
    log_params = _relabel(log_params)
    if np.isfinite(rows[:, 1]).any() and not np.isfinite(rows[:, 2]).any():
        raise InputError(f"{src}: message '{msg}' field 'current_battery' is -1 throughout (not "
                         "measured); expected a measured current")  # fmt: skip
    mah = rows[:, 3] if np.isfinite(rows[:, 3]).any() else None
    th = _throttle(recs, system, params, tuple(esc_range_us), user_range, src, warnings)
    return {"t_s": rows[:, 0], "voltage_v": rows[:, 1], "current_a": rows[:, 2],
            "discharged_mah": mah, "throttle_t_s": None if th is None else th[0],
            "throttle": None if th is None else th[1], "message": msg,
            "log_params": log_params, "warnings": warnings}  # fmt: skip


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q) v for unit quaternions [qw, qx, qy, qz] (rows): body FRD -> local NED."""
    w, x, y, z = q.T
    r = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)  # fmt: skip
    return np.einsum("nij,nj->ni", r, v)


def read_mavlink_odometry(source, *, src=None) -> pd.DataFrame:
    """ODOMETRY of a tlog or live URL -> t_s (vehicle time_usec, from 0) and the state columns
    pn_m..pd_m, qw..qz, vn_mps..vd_mps (NED), wx_radps..wz_radps (body)."""
    src = src or source
    warnings: list[str] = []
    recs, seen = _records(source, src, (ODOMETRY,), warnings, stop_on=(ODOMETRY,))
    odo = [m for _, m in recs if m.get_msgId() == ODOMETRY]
    if not odo:
        has = ", ".join(_names(seen)) or "no MAVLink messages"
        raise InputError(f"{src}: no ODOMETRY messages in the MAVLink stream; it has {has}")
    a = np.array([[m.time_usec, m.x, m.y, m.z, *m.q, m.vx, m.vy, m.vz, m.rollspeed,
                   m.pitchspeed, m.yawspeed] for m in odo], float)  # fmt: skip
    t_us = a[:, 0]
    t_rx = np.array([t for t, m in recs if m.get_msgId() == ODOMETRY])
    t = (t_us - t_us[0]) * 1e-6 if (t_us > 0).all() else t_rx - t_rx[0]
    if not (t_us > 0).all():
        warnings.append("ODOMETRY: time_usec missing; used the receive time")
    if {m.frame_id for m in odo} - {FRAME_LOCAL_NED}:
        warnings.append("ODOMETRY: position frame not MAV_FRAME_LOCAL_NED (e.g. LOCAL_FRD, "
                        "heading-aligned); read as NED")  # fmt: skip
    body = np.array([m.child_frame_id == FRAME_BODY_FRD for m in odo])
    a[body, 8:11] = _rotate(a[body, 4:8], a[body, 8:11])
    df = pd.DataFrame(a[:, 1:], columns=list(ODOMETRY_COLUMNS))
    df.insert(0, "t_s", t)
    df.attrs.update(source=str(src), warnings=warnings)
    return df


# ----------------------------------------------------------------------------------------- write
def _pack(msg, mav) -> bytes:
    out = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256  # what MAVLink.send does after packing
    return out


def _ints(values, scale: float, lo: int, hi: int, what: str, none: int) -> list[int]:
    """round(values x scale) as ints in [lo, hi]; NaN -> ``none``."""
    v = np.asarray(values, float) * scale
    ok = np.isfinite(v)
    r = np.rint(np.where(ok, v, 0.0))
    if ((r < lo) | (r > hi))[ok].any():
        raise InputError(f"write_tlog: column '{what}' outside the MAVLink field's range "
                         f"[{lo / scale:g}, {hi / scale:g}]")  # fmt: skip
    return [int(x) if k else none for x, k in zip(r, ok, strict=True)]


def _battery_msgs(df, messages, bid: int, esc_range_us) -> list:
    c = _dialect()
    n = len(df)
    mv = _ints(df["voltage_v"], 1e3, 0, 10 * U16_CHUNK_MV, "voltage_v", -1)  # -1: NaN
    ca = _ints(df["current_a"], 1e2, -32768, 32767, "current_a", CURRENT_NONE)
    ca = [0 if (x == CURRENT_NONE and np.isfinite(v)) else x  # -1 cA is "not measured"
          for x, v in zip(ca, df["current_a"], strict=True)]  # fmt: skip
    mah = (_ints(df["discharged_mah"], 1.0, 0, 2**31 - 1, "discharged_mah", -1)
           if "discharged_mah" in df else [-1] * n)  # fmt: skip
    soc = _ints(df["soc_pct"], 1.0, 0, 100, "soc_pct", -1) if "soc_pct" in df else [-1] * n
    out = []
    for k, t in enumerate(df["t_s"].to_numpy(float)):
        if "BATTERY_STATUS" in messages:
            left, cells = max(mv[k], 0), []
            for _ in range(10):  # the pack split in 65534 mV entries (no cell voltages known)
                cells.append(min(left, U16_CHUNK_MV) if left else U16_NONE)
                left -= min(left, U16_CHUNK_MV)
            cells[0] = U16_NONE if mv[k] < 0 else min(mv[k], U16_CHUNK_MV)
            # temperature 32767 and energy -1: not sent
            bs = c.MAVLink_battery_status_message(
                bid, 0, 1, 32767, cells, ca[k], mah[k], -1, soc[k], 0, 0, [0] * 4, 0, 0
            )
            out.append((t, bs))
        if "SYS_STATUS" in messages:
            v16 = mv[k] if 0 <= mv[k] <= U16_CHUNK_MV else U16_NONE
            out.append((t, c.MAVLink_sys_status_message(
                0, 0, 0, 0, v16, ca[k], soc[k], 0, 0, 0, 0, 0, 0, 0, 0, 0)))  # fmt: skip
    if "throttle" in df:
        lo, hi = esc_range_us
        us = _ints(lo + np.clip(df["throttle"], 0, 1) * (hi - lo), 1.0, 0, 65535, "throttle", 0)
        for t, p in zip(df["t_s"].to_numpy(float), us, strict=True):
            t_us = int(round(t * 1e6)) % 2**32
            out.append((t, c.MAVLink_servo_output_raw_message(t_us, 0, p, p, p, p, *[0] * 12)))
    return out


def _odometry_msgs(df, velocity_frame: str) -> list:
    c = _dialect()
    a = df[list(ODOMETRY_COLUMNS)].to_numpy(float)
    vel = a[:, 7:10]
    if velocity_frame == "body":  # PX4 sends the velocity in the body frame
        qc = a[:, 3:7] * np.array([1.0, -1.0, -1.0, -1.0])
        vel = _rotate(qc, vel)
    child = FRAME_BODY_FRD if velocity_frame == "body" else FRAME_LOCAL_NED
    cov = [float("nan")] + [0.0] * 20  # NaN first: covariance unknown
    out = []
    for t, r, v in zip(df["t_s"].to_numpy(float), a, vel, strict=True):
        t_us = int(round(t * 1e6)) + 1_000_000  # booted 1 s before the table starts
        out.append((t, c.MAVLink_odometry_message(
            t_us, FRAME_LOCAL_NED, child, *r[0:3], list(r[3:7]), *v, *r[10:13], cov, cov,
            0, 0, 100)))  # fmt: skip
    return out


def param_messages(params: dict, autopilot: str) -> list:
    """PARAM_VALUE messages of ``params`` (name -> int or float); PX4 ints bytewise."""
    c, out = _dialect(), []
    for k, (name, val) in enumerate(params.items()):
        typ, v = (6, float(val)) if isinstance(val, int) else (9, float(val))
        if typ == 6 and autopilot == "px4":
            v = struct.unpack("<f", struct.pack("<i", int(val)))[0]
        out.append(c.MAVLink_param_value_message(name.encode(), v, typ, len(params), k))
    return out


def tlog_records(*, battery=None, odometry=None, params=None, autopilot: str = "px4",
                 battery_id: int = 0, messages=("BATTERY_STATUS",), velocity_frame: str = "ned",
                 esc_range_us=(1000.0, 2000.0), system_id: int = 1) -> list:  # fmt: skip
    """(t_s, packed MAVLink 2 frame) of a vehicle sending ``battery`` (t_s, voltage_v, current_a
    [, discharged_mah, soc_pct, throttle]) and ``odometry`` (t_s + ODOMETRY_COLUMNS), with a 1 Hz
    HEARTBEAT and ``params`` at the start; time-ordered."""
    if autopilot not in AUTOPILOTS:
        raise InputError(f"write_tlog: autopilot: expected one of {tuple(AUTOPILOTS)}")
    c = _dialect()
    mav = c.MAVLink(None, srcSystem=system_id, srcComponent=1)
    msgs = []
    if battery is not None:
        msgs += _battery_msgs(battery, messages, battery_id, esc_range_us)
    if odometry is not None:
        msgs += _odometry_msgs(odometry, velocity_frame)
    if not msgs:
        raise InputError("write_tlog: expected a battery or an odometry table")
    t0, t1 = min(t for t, _ in msgs), max(t for t, _ in msgs)
    beats = [(t, c.MAVLink_heartbeat_message(2, AUTOPILOTS[autopilot], 0, 0, 4, 3))
             for t in np.arange(t0, t1 + 1e-9, 1.0)]  # fmt: skip
    first = [(t0, m) for m in param_messages(params or {}, autopilot)]
    timed = sorted(beats[:1] + first + beats[1:] + msgs, key=lambda r: r[0])  # stable
    return [(t, _pack(m, mav)) for t, m in timed]


def write_tlog(path: str | Path, *, t0_us: int = T0_US, **tables) -> Path:
    """Write a tlog (stamp + frame per message) of :func:`tlog_records` ``(**tables)``; the
    table's t_s = 0 is stamped ``t0_us``. Atomic."""
    from .atomic import atomic_path

    recs = tlog_records(**tables)
    t_first = recs[0][0]
    blob = b"".join(struct.pack(">Q", t0_us + int(round((t - t_first) * 1e6))) + f
                    for t, f in recs)  # fmt: skip
    with atomic_path(path) as tmp:
        tmp.write_bytes(blob)
    return Path(path)


def send_records(url: str, records: list, *, speed: float = 1.0, params=None,
                 autopilot: str = "px4", stop=None) -> int:  # fmt: skip
    """Send ``records`` (:func:`tlog_records`) to ``url`` (e.g. ``udpout:127.0.0.1:14550``) at
    ``speed`` x their own rate, answering PARAM_REQUEST_READ/LIST from ``params``; returns the
    number sent. ``stop`` (a threading.Event) ends it early."""
    from pymavlink import mavutil

    base, _ = parse_url(url)
    conn = mavutil.mavlink_connection(base, source_system=1, source_component=1, input=False)
    mav, rx = _dialect().MAVLink(None, srcSystem=1, srcComponent=1), _parser()
    answers = dict(zip(params or {}, param_messages(params or {}, autopilot), strict=True))
    t_wall, t_rec, sent = time.perf_counter(), records[0][0] if records else 0.0, 0
    try:
        for t, frame in records:
            while (stop is None or not stop.is_set()) and (
                    wait := (t - t_rec) / speed - (time.perf_counter() - t_wall)) > 0:  # fmt: skip
                data = conn.recv() if conn.select(min(wait, 0.01)) else b""
                for req in rx.parse_buffer(data or b"") or []:
                    if req.get_msgId() == PARAM_REQUEST_READ and req.param_id in answers:
                        conn.write(_pack(answers[req.param_id], mav))
                    elif req.get_msgId() == PARAM_REQUEST_LIST:
                        for m in answers.values():
                            conn.write(_pack(m, mav))
            if stop is not None and stop.is_set():
                break
            conn.write(frame)
            sent += 1
    finally:
        conn.close()
    return sent
