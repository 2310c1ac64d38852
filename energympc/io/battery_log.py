"""Battery series of a flight log or bench export: ``read_battery_log(path)``.

One DataFrame whatever the source, for ``fit-battery`` and ``fit-current``:

    t_s            [s] from 0, strictly increasing (duplicate stamps dropped, with a warning)
    voltage_v      [V] pack terminal voltage
    current_a      [A] pack current, positive on discharge
    discharged_mah [mAh] charge drawn since start (optional: when the source logs it)
    throttle       [0-1] mean of the motor outputs, held from the last output sample (optional)

``df.attrs['source']`` names the file, ``df.attrs['warnings']`` lists one-line strings saying
what was skipped or assumed, ``df.attrs['log_params']`` (flight logs) holds the battery settings
the log carries (:class:`.log_params.LogBatteryParams`). Sources (by content, then suffix):

- PX4 ULog (.ulg, pyulog): ``battery_status`` (voltage_v, else voltage_filtered_v; current_a,
  else current_filtered_a; discharged_mah), the instance with data; throttle from
  ``actuator_motors`` (normalised, NaN = stopped) or ``actuator_outputs`` (PWM us).
- ArduPilot DataFlash, binary or text (:mod:`.dataflash`): BAT or CURR; throttle from RCOU/CTUN.
- MAVLink telemetry (:mod:`.mavlink`), a .tlog or a live URL (``udpin:0.0.0.0:14550``):
  BATTERY_STATUS, else SYS_STATUS; throttle from SERVO_OUTPUT_RAW; PARAM_VALUE for the settings.
- A ROS 2 bag of the PX4 topics (:mod:`.px4_bag`; ``energympc fly/sitl --record``): its folder
  or .mcap file; ``battery_status``, throttle from ``actuator_motors``, cells and capacity from
  ``battery_status``.
- A bench CSV: Tyto/RCbenchmark export (detected), or any CSV with ``columns`` mapping.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from .files import read_input_bytes
from .log_params import ardupilot_battery_params, px4_battery_params

GAP_FACTOR, GAP_MIN_S = 10.0, 5.0  # a gap: 10 sample periods and at least 5 s
PX4_NO_CURRENT = -0.5  # PX4 logs current_a = -1 when the pack has no current sensor


def _kind(p: Path) -> str:
    from .px4_bag import bag_root, is_mcap

    if bag_root(p) is not None:  # a ROS 2 bag's folder (or a file of it)
        return "ros2bag"
    head = read_input_bytes(p, p, 4096)
    if head.startswith(b"ULog\x01\x12\x35"):
        return "ulog"
    if is_mcap(head):
        return "ros2bag"
    from .dataflash import is_text_dataflash

    if is_text_dataflash(head) or head.startswith(b"\xa3\x95\x80"):
        return "dataflash"
    from .mavlink import is_tlog

    suf = p.suffix.lower()
    if is_tlog(head) or suf == ".tlog":  # by content: a ground station's log has any name
        return "tlog"
    if suf == ".ulg":
        return "ulog"
    if suf == ".bin":
        return "dataflash"
    return "csv"


def hold(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold of ``values`` (at ``t_src``) at times ``t``; NaN before the first."""
    order = np.argsort(t_src, kind="stable")
    ts, v = np.asarray(t_src)[order], np.asarray(values, float)[order]
    idx = np.searchsorted(ts, t, side="right") - 1
    out = np.full(len(t), np.nan)
    ok = idx >= 0
    out[ok] = v[idx[ok]]
    return out


def finish(t, volt, cur, *, mah=None, throttle=None, src, warnings, origin: str) -> pd.DataFrame:
    """Common checks: finite samples, sorted, duplicates dropped, t from 0, sign of current."""
    t = np.asarray(t, float)
    cols = {"voltage_v": np.asarray(volt, float), "current_a": np.asarray(cur, float)}
    if mah is not None:
        cols["discharged_mah"] = np.asarray(mah, float)
    if throttle is not None:
        cols["throttle"] = np.asarray(throttle, float)
    if len(t) == 0:
        raise InputError(f"{src}: {origin}: no samples")
    good = np.isfinite(t) & np.isfinite(cols["voltage_v"]) & np.isfinite(cols["current_a"])
    if not good.all():
        warnings.append(
            f"{origin}: {int((~good).sum())} samples with NaN time/voltage/current dropped"
        )
    df = pd.DataFrame({"t_s": t, **cols}).loc[good]
    if (np.diff(df["t_s"].to_numpy()) < 0).any():
        warnings.append(f"{origin}: timestamps out of order; sorted")
        df = df.sort_values("t_s", kind="stable")
    dup = df["t_s"].duplicated(keep="first").to_numpy()
    if dup.any():
        warnings.append(
            f"{origin}: {int(dup.sum())} samples with a duplicate timestamp dropped (first kept)"
        )
        df = df.loc[~dup]
    if len(df) < 2:
        extra = f" ({int(dup.sum()) + len(df)} samples share one timestamp)" if dup.any() else ""
        raise InputError(
            f"{src}: {origin}: {len(df)} valid sample(s){extra}; expected at least 2 with "
            "distinct times"
        )
    v = df["voltage_v"].to_numpy()
    if np.nanmax(v) <= 0:
        raise InputError(f"{src}: {origin}: field 'voltage' is never positive (no voltage sensor)")
    zero_v = v <= 0
    if zero_v.any():
        warnings.append(
            f"{origin}: {int(zero_v.sum())} samples with zero voltage (sensor not ready) dropped"
        )
        df = df.loc[~zero_v]
    c = df["current_a"].to_numpy()
    if np.median(c) < -0.2 and np.percentile(c, 95) <= 0.2:
        # some monitors report discharge as negative: flip so that discharge is positive
        df["current_a"] = -df["current_a"]
        warnings.append(
            f"{origin}: current is negative while discharging; sign flipped (positive on discharge)"
        )
    df["t_s"] = df["t_s"] - df["t_s"].iloc[0]
    dt = np.diff(df["t_s"].to_numpy())
    gap = dt > max(GAP_FACTOR * float(np.median(dt)), GAP_MIN_S)
    if gap.any():  # e.g. ArduPilot logs only while armed: a rest between flights is not logged
        k = int(np.argmax(dt))
        warnings.append(
            f"{origin}: {int(gap.sum())} time gap(s) in the samples, the longest "
            f"{dt[k]:.1f} s at t = {df['t_s'].iloc[k]:.1f} s (logging paused); the "
            "current in a gap is unknown"
        )
    return df.reset_index(drop=True)


# --------------------------------------------------------------------------------------------
def _ulog_topic(ulog, name):
    return [d for d in ulog.data_list if d.name == name]


def _ulog_battery(ulog, src, warnings):
    inst = _ulog_topic(ulog, "battery_status")
    if not inst:
        names = ", ".join(sorted({d.name for d in ulog.data_list})[:15])
        has = f"; it has {names}" if names else "; it has no data (truncated?)"
        raise InputError(f"{src}: no 'battery_status' messages in the ULog{has}")

    def field(d, *keys):
        for k in keys:
            if k in d.data:
                v = np.asarray(d.data[k], float)
                if np.isfinite(v).any() and np.nanmax(np.abs(v)) > 0:
                    return k, v
        return None, None

    def score(d):
        _, v = field(d, "voltage_v", "voltage_filtered_v")
        _, c = field(d, "current_a", "current_filtered_a")
        has_v = v is not None and np.nanmax(v) > 0
        has_c = c is not None and np.nanmax(c) > PX4_NO_CURRENT
        return (has_v and has_c, has_v, len(d.data["timestamp"]), -d.multi_id)

    best = max(inst, key=score)
    if len(inst) > 1:
        warnings.append(
            f"battery_status: {len(inst)} instances; used instance {best.multi_id} "
            "(the one with voltage and current)"
        )
    kv, volt = field(best, "voltage_v", "voltage_filtered_v")
    kc, cur = field(best, "current_a", "current_filtered_a")
    if volt is None:
        conn = best.data.get("connected")
        why = (
            " (connected = 0: no battery, e.g. powered over USB)"
            if (conn is not None and not np.any(np.asarray(conn) > 0))
            else ""
        )
        raise InputError(f"{src}: topic 'battery_status' field 'voltage_v' is never positive{why}")
    if kv != "voltage_v":
        warnings.append("battery_status: voltage_v empty; used voltage_filtered_v")
    if cur is None or np.nanmax(cur) <= PX4_NO_CURRENT:
        raise InputError(
            f"{src}: topic 'battery_status' field 'current_a' is not measured (PX4 logs -1 "
            "without a current sensor); expected a measured current"
        )
    if kc != "current_a":
        warnings.append("battery_status: current_a empty; used current_filtered_a")
    nocur = cur <= PX4_NO_CURRENT
    if nocur.any():
        warnings.append(
            f"battery_status: {int(nocur.sum())} samples with current -1 (not yet measured) dropped"
        )
        cur = np.where(nocur, np.nan, cur)
    _, mah = field(best, "discharged_mah")
    t = np.asarray(best.data["timestamp"], float) * 1e-6
    return t, volt, cur, mah, int(best.multi_id)


def _ulog_throttle(ulog, src, esc_range_us, warnings):
    from .dataflash import motor_channels, pwm_to_throttle

    for d in sorted(_ulog_topic(ulog, "actuator_motors"), key=lambda d: d.multi_id):
        ks = sorted((k for k in d.data if k.startswith("control[")), key=lambda k: int(k[8:-1]))
        ctl = {k: np.asarray(d.data[k], float) for k in ks}
        used = [k for k, v in ctl.items() if np.isfinite(v).any() and np.nanmax(np.abs(v)) > 0]
        if used:
            arr = np.column_stack([np.where(np.isfinite(ctl[k]), ctl[k], 0.0) for k in used])
            warnings.append(
                f"throttle: mean of actuator_motors {', '.join(used)} (normalised; "
                "NaN = stopped read as 0)"
            )
            t = np.asarray(d.data["timestamp"], float) * 1e-6
            return t, np.clip(arr.mean(axis=1), 0.0, 1.0)
    for d in sorted(_ulog_topic(ulog, "actuator_outputs"), key=lambda d: d.multi_id):
        pwm = {k: np.asarray(d.data[k], float) for k in d.data if k.startswith("output[")}
        motors = motor_channels(pwm)
        if not motors:
            continue
        motors.sort(key=lambda k: int(k[7:-1]))
        lo, hi = esc_range_us
        thr, n_below = [], 0
        for k in motors:
            v, nb = pwm_to_throttle(pwm[k], lo, hi, src, f"actuator_outputs.{k}")
            thr.append(v)
            n_below += nb
        warnings.append(
            f"throttle: mean of actuator_outputs {', '.join(motors)} (the outputs that move; "
            f"assumed motors), PWM mapped with the ESC range {lo:g}-{hi:g} us"
        )
        if n_below:
            warnings.append(
                f"throttle: {n_below} output samples below {lo:g} us (disarmed) read as throttle 0"
            )
        return np.asarray(d.data["timestamp"], float) * 1e-6, np.mean(thr, axis=0)
    return None


def read_ulog_battery(p: Path, src, esc_range_us) -> pd.DataFrame:
    from pyulog import ULog

    from .dataflash import quiet

    warnings: list[str] = []
    try:
        with quiet():
            ulog = ULog(str(p), ["battery_status", "actuator_motors", "actuator_outputs"])
    except Exception as e:  # pyulog raises plain exceptions on malformed files
        raise InputError(
            f"{src}: cannot read as a PX4 ULog ({e.__class__.__name__}); the file "
            "is truncated or corrupted"
        ) from None
    if getattr(ulog, "file_corruption", False):
        warnings.append("the ULog has corrupted records (pyulog skipped them)")
    t, volt, cur, mah, inst = _ulog_battery(ulog, src, warnings)
    th = _ulog_throttle(ulog, src, esc_range_us, warnings)
    thr = None if th is None else hold(th[0], th[1], t)
    if th is None:
        warnings.append("no actuator_motors/actuator_outputs: no throttle column")
    df = finish(
        t, volt, cur, mah=mah, throttle=thr, src=src, warnings=warnings, origin="battery_status"
    )
    df.attrs["warnings"] = warnings
    df.attrs["log_params"] = px4_battery_params(dict(ulog.initial_parameters), inst)
    return df


def read_dataflash_battery(p: Path, src, esc_range_us, user_range) -> pd.DataFrame:
    from .dataflash import read_dataflash

    d = read_dataflash(p, src=src, esc_range_us=esc_range_us, user_esc_range=user_range)
    warnings = d["warnings"]
    if d["current_a"] is None:
        raise InputError(
            f"{src}: message '{d['message']}' has no field 'Curr' (no current "
            "sensor); expected a measured current"
        )
    if np.nanmax(np.abs(d["current_a"])) == 0:
        raise InputError(
            f"{src}: message '{d['message']}' field 'Curr' is zero throughout (no "
            "current sensor configured); expected a measured current"
        )
    thr = None
    if d["throttle"] is not None:
        thr = hold(d["throttle_t_s"], d["throttle"], d["t_s"])
    else:
        warnings.append("no RCOU or CTUN messages: no throttle column")
    mah = d["discharged_mah"]
    if mah is not None and np.nanmax(np.abs(mah)) == 0:
        mah = None
    df = finish(
        d["t_s"],
        d["voltage_v"],
        d["current_a"],
        mah=mah,
        throttle=thr,
        src=src,
        warnings=warnings,
        origin=d["message"],
    )
    df.attrs["warnings"] = warnings
    df.attrs["log_params"] = ardupilot_battery_params(d["params"])
    return df


def read_mavlink_battery(source, src, esc_range_us, user_range) -> pd.DataFrame:
    """A MAVLink tlog or live URL (:mod:`.mavlink`: BATTERY_STATUS, else SYS_STATUS)."""
    from .mavlink import read_mavlink

    d = read_mavlink(source, src=src, esc_range_us=esc_range_us, user_range=user_range)
    warnings = d["warnings"]
    thr = None
    if d["throttle"] is not None:
        thr = hold(d["throttle_t_s"], d["throttle"], d["t_s"])
    else:
        warnings.append("no SERVO_OUTPUT_RAW motor outputs: no throttle column")
    df = finish(d["t_s"], d["voltage_v"], d["current_a"], mah=d["discharged_mah"], throttle=thr,
                src=src, warnings=warnings, origin=d["message"])  # fmt: skip
    df.attrs["warnings"] = warnings
    df.attrs["log_params"] = d["log_params"]
    return df


def read_ros2_battery(p: Path, src) -> pd.DataFrame:
    """A ROS 2 bag of the PX4 topics (:mod:`.px4_bag`: battery_status, actuator_motors)."""
    from .px4_bag import read_bag_battery

    d = read_bag_battery(p, src)
    warnings = d["warnings"]
    thr = None if d["throttle"] is None else hold(*d["throttle"], d["t_s"])
    df = finish(d["t_s"], d["voltage_v"], d["current_a"], mah=d["discharged_mah"], throttle=thr,
                src=src, warnings=warnings, origin="battery_status")  # fmt: skip
    df.attrs["warnings"] = warnings
    df.attrs["log_params"] = d["log_params"]
    return df


_GUESS = {  # canonical -> (name test on the normalised header without its unit, SI unit)
    "t_s": (
        lambda n: n in ("time", "t", "timestamp", "time_s", "elapsed") or n.startswith("time"),
        "s",
    ),
    "voltage_v": (lambda n: "volt" in n or n in ("v", "vbat", "u"), "v"),
    "current_a": (
        lambda n: (
            ("current" in n or n.startswith("curr") or n in ("i", "ibat"))
            and "mah" not in n
            and "tot" not in n
        ),
        "a",
    ),
}


def guess_battery_columns(path: Path, src) -> tuple[dict, str]:
    """Column mapping of a plain battery CSV (time, voltage, current by name; units from a
    '(unit)' suffix, else SI): a general rule for exports that are not Tyto files."""
    from .csv_reader import norm_name, norm_unit, read_raw_csv

    raw = read_raw_csv(path)
    out, used = {}, []
    for ch, (test, si) in _GUESS.items():
        for col in raw.columns:
            name = norm_name(col)
            unit = ""
            if "(" in name and name.endswith(")"):
                name, unit = (
                    name[: name.rfind("(")].strip(),
                    norm_unit(name[name.rfind("(") + 1 : -1]),
                )
            key = name.replace(" ", "_")
            if test(key):
                spec = {"column": col}
                if unit and unit != si:
                    spec["unit"] = unit
                out[ch] = spec
                shown = {"s": "s", "v": "V", "a": "A"}[si]
                used.append(f"{ch}='{col}'" + (f" [{unit}]" if unit else f" [{shown} assumed]"))
                break
    missing = [c for c in _GUESS if c not in out]
    if missing:
        cols = ", ".join(f"'{c}'" for c in list(raw.columns)[:12])
        raise InputError(
            f"{src}: no column for {', '.join(missing)} (expected names like time, "
            f"voltage, current, or a Tyto export); the file has {cols}"
        )
    return out, "battery columns by name: " + ", ".join(used)


def read_bench_battery(p: Path, src, columns, esc_range_us) -> pd.DataFrame:
    from .bench import read_bench
    from .tyto import is_tyto

    note = None
    if not columns and not is_tyto(p):
        columns, note = guess_battery_columns(p, src)
    df = read_bench(p, columns=columns, esc_range_us=esc_range_us)
    warnings = ([note] if note else []) + list(df.attrs.get("warnings", []))
    for c in ("t_s", "voltage_v", "current_a"):
        if c not in df:
            what = {"t_s": "Time (s)", "voltage_v": "Voltage (V)", "current_a": "Current (A)"}[c]
            raise InputError(
                f"{src}: missing column '{what}' (a battery test needs time, current and voltage)"
            )
    thr = df["dF"].to_numpy() if "dF" in df else None
    out = finish(
        df["t_s"],
        df["voltage_v"],
        df["current_a"],
        throttle=thr,
        src=src,
        warnings=warnings,
        origin="bench export",
    )
    out.attrs["warnings"] = warnings
    return out


def read_battery_log(
    path: str | Path,
    *,
    src=None,
    columns: dict | None = None,
    esc_range_us: tuple[float, float] | None = None,
) -> pd.DataFrame:
    """Battery series of a flight log or bench export (see module docstring).

    ``esc_range_us`` maps PWM outputs to throttle (default: the log's MOT_PWM_MIN/MAX for
    ArduPilot, else 1000-2000 us); ``columns`` maps a generic CSV (canonical name -> column).
    """
    from .mavlink import is_mavlink_url

    live = is_mavlink_url(path)  # a live MAVLink link, not a file
    p = path if live else Path(path)
    src = src or p
    kind = "tlog" if live else _kind(p)
    user = esc_range_us is not None
    rng = tuple(esc_range_us) if user else (1000.0, 2000.0)
    if kind == "tlog":
        df = read_mavlink_battery(p, src, rng, user)
    elif kind == "ros2bag":
        df = read_ros2_battery(p, src)
    elif kind == "ulog":
        df = read_ulog_battery(p, src, rng)
    elif kind == "dataflash":
        df = read_dataflash_battery(p, src, rng, user)
    else:
        df = read_bench_battery(p, src, columns, rng)
    df.attrs["source"] = str(src)
    df.attrs.setdefault("warnings", [])
    return df
