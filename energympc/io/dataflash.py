"""ArduPilot DataFlash logs, binary ``.bin`` and text ``.log``, through pymavlink's DFReader.

Battery messages (ArduPilot ``AP_BattMonitor`` logging):

    BAT   TimeUS, [Inst|Instance], Volt [V], Curr [A], CurrTot [mAh], ...   (ArduPilot >= 3.3)
    CURR  TimeMS|TimeUS, Volt, Curr, CurrTot, ...                            (older firmware)

Old CURR messages store Volt and Curr as plain integers in centivolts and centiamps (format
'h'/'H' with no multiplier); newer formats use 'c'/'f', which DFReader already scales. Throttle
comes from RCOU (C1..C14 or Ch1..Ch12, PWM in us) or, without RCOU, CTUN.ThO (0-1) /
CTUN.ThrOut (0-1000 in old logs).

Without a time field (ArduCopter 3.0 CURR) the battery record's clock is rebuilt from its own
charge integral CurrTot (:func:`charge_clock`: a fixed logging period), else pymavlink's estimate
is used; either way a warning says the times are not measured.

:func:`write_dataflash` writes small, valid logs of either kind (FMT records then data) so that
tests can build DataFlash files from code.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import struct
from pathlib import Path

import numpy as np

from ..errors import InputError
from .files import read_input_bytes

_HEAD = b"\xa3\x95"
# DataFlash format character -> (struct code, multiplier applied by readers)
_FMT_CHARS = {
    "b": ("b", 1),
    "B": ("B", 1),
    "h": ("h", 1),
    "H": ("H", 1),
    "i": ("i", 1),
    "I": ("I", 1),
    "q": ("q", 1),
    "Q": ("Q", 1),
    "f": ("f", 1),
    "d": ("d", 1),
    "c": ("h", 100),
    "C": ("H", 100),
    "e": ("i", 100),
    "E": ("I", 100),
    "n": ("4s", 1),
    "N": ("16s", 1),
    "Z": ("64s", 1),
    "M": ("B", 1),
}
_INT_CHARS = set("bBhHiIqQ")
_CHANNEL = re.compile(r"^(C|Ch|Chan)\d+$")  # RCOU output channels across firmware versions
MOTOR_MOVE_US = 50.0  # a channel whose 1-99 % span is below this does not drive a motor


def is_text_dataflash(head: bytes) -> bool:
    """A text DataFlash log: a line starting with 'FMT,' in the first bytes (Mission Planner's
    text logs carry a preamble, e.g. the firmware version and free RAM, above the FMT lines)."""
    return any(ln.lstrip().startswith(b"FMT,") for ln in head.splitlines()[:40])


@contextlib.contextmanager
def quiet():
    """Silence a reader's prints, Python-level and file-descriptor-level (pymavlink's indexer
    and pyulog write corruption notes to stdout/stderr): the error or warning says it once."""
    sink = io.StringIO()
    saved = []
    try:
        for fd in (1, 2):
            try:
                saved.append((fd, os.dup(fd)))
            except OSError:
                continue
        null = os.open(os.devnull, os.O_WRONLY)
        for fd, _ in saved:
            os.dup2(null, fd)
        os.close(null)
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            yield sink
    finally:
        for fd, dup in saved:
            os.dup2(dup, fd)
            os.close(dup)


def _open(path: Path, src):
    """DFReader for a .bin or text .log; one-line InputError on anything unreadable."""
    from pymavlink import DFReader

    head = read_input_bytes(path, src, 4096, what="an ArduPilot DataFlash log")
    text = is_text_dataflash(head)
    if not text and _HEAD not in head:
        raise InputError(
            f"{src}: not an ArduPilot DataFlash log (no FMT record: expected a binary .bin or a "
            "text .log starting with 'FMT,')"
        )
    try:  # DFReader prints skipped bytes / unpack errors; keep the terminal to one line
        with quiet():
            cls = DFReader.DFReader_text if text else DFReader.DFReader_binary
            return cls(str(path), zero_time_base=True), text
    except Exception as e:  # pymavlink raises bare Exception (and others) on a malformed log
        where = _where(e)
        raise InputError(
            f"{src}: cannot read as a DataFlash log: the file is corrupted or truncated, or "
            f"pymavlink cannot parse it ({e.__class__.__name__}{where})"
        ) from None


def _where(e: Exception) -> str:
    """' in pymavlink FUNC' of the innermost frame (says e.g. that the GPS clock failed)."""
    tb = e.__traceback__
    name = None
    while tb is not None:
        name = tb.tb_frame.f_code.co_name
        tb = tb.tb_next
    return f" in pymavlink {name}" if name else ""


def _collect(reader, types, src):
    """All messages of ``types`` as {type: [dict, ...]} (plus PARM values in reader.params)."""
    out = {t: [] for t in types}
    try:
        with quiet():
            while True:
                m = reader.recv_match(type=list(types) + ["PARM"])
                if m is None:
                    break
                t = m.get_type()
                if t in out:
                    d = m.to_dict()
                    d["_ts"] = getattr(m, "_timestamp", np.nan)
                    out[t].append(d)
    except Exception as e:  # corrupted body: keep what was read, say so
        n = sum(len(v) for v in out.values())
        if n == 0:
            raise InputError(
                f"{src}: cannot read as a DataFlash log ({e.__class__.__name__}); the file looks "
                "corrupted"
            ) from None
        out["_error"] = [{"msg": f"{e.__class__.__name__}"}]
    return out


def _stopped_at(reader):
    """(last byte read, file size) when the binary indexer stopped well before the end (an
    unknown record type: corruption); None for text logs and for the usual trailing garbage."""
    offsets = getattr(reader, "offsets", None)
    size = getattr(reader, "data_len", None)
    if not isinstance(offsets, list) or not size:
        return None
    last = max((max(o) for o in offsets if len(o)), default=0)
    return (int(last), int(size)) if size - last > 528 else None  # DFReader's own tolerance


def _fmt_of(reader, name):
    for f in getattr(reader, "formats", {}).values():
        if getattr(f, "name", None) == name:
            return f
    return None


def _time_s(rows, src, what, warnings=None, why=""):
    """TimeUS / TimeMS of the rows in seconds (the autopilot's boot clock); without them
    (ArduCopter <= 3.1 text logs) pymavlink's clock estimate, with a warning (``why``: the
    reason a better clock could not be built, appended to it)."""
    if rows and "TimeUS" in rows[0]:
        return np.array([r["TimeUS"] for r in rows], float) * 1e-6
    if rows and "TimeMS" in rows[0]:
        return np.array([r["TimeMS"] for r in rows], float) * 1e-3
    ts = np.array([r["_ts"] for r in rows], float)
    if not np.isfinite(ts).all():
        raise InputError(f"{src}: message '{what}' has no TimeUS/TimeMS field")
    if warnings is not None:
        warnings.append(
            f"{what} has no TimeUS/TimeMS field (old firmware): times are pymavlink's estimate "
            "(GPS-interpolated or a fixed message rate), not measured; durations may be wrong"
            + (f" (not reconstructed from CurrTot: {why})" if why else "")
        )
    return ts


CLOCK_MIN_BLOCKS = 10  # fewer usable blocks: the period's cross-check means nothing
CLOCK_AGREE = 0.10  # the whole-record and the median period must agree to this fraction
CLOCK_BLOCK_QUANTA = 20  # charge per block in CurrTot steps: its rounding costs <= 5 %
CLOCK_MIN_CURRENT = 0.1  # an interval counts when its mean current is >= this x the 95th pct


def charge_clock(current_a, discharged_mah):
    """A fixed logging period P [s] from the on-board charge integral, for logs without a time
    field (ArduCopter 3.0 logs CURR at a fixed rate): with dQ_k [mAh] the CurrTot increment and
    I_k [A] the mean current of interval k, the whole record gives

        P = 3.6 sum_k dQ_k / sum_k I_k        (intervals with dQ_k >= 0: a reset is skipped)

    which the integer-mAh rounding of CurrTot only touches at the two ends. Cross-check: the
    median of 3.6 dQ / sum I over blocks of consecutive intervals with current (blocks of one
    interval, unless CurrTot's step needs more to hold CLOCK_BLOCK_QUANTA steps).

    Returns ``(P, info)`` with info = {n_intervals, n_resets, n_blocks, block, median_s, q25_s,
    q75_s},
    or ``(None, reason)`` when there is no current, too few usable blocks, or the two disagree
    by more than CLOCK_AGREE.
    """
    i = np.asarray(current_a, float)
    q = np.asarray(discharged_mah, float)
    if len(i) < 2 or len(q) != len(i):
        return None, "fewer than 2 samples"
    dq = np.diff(q)
    im = 0.5 * (i[1:] + i[:-1])
    ok = np.isfinite(dq) & np.isfinite(im) & (dq >= 0)
    n_reset = int(np.sum(np.isfinite(dq) & (dq < 0)))
    if not ok.any() or np.sum(im[ok]) <= 0 or np.sum(dq[ok]) <= 0:
        return None, "no current flows (Curr or CurrTot constant)"
    period = 3.6 * np.sum(dq[ok]) / np.sum(im[ok])
    # per-block estimates: intervals with current, in runs of consecutive indices
    pos = im[ok & (im > 0)]
    use = ok & (im >= CLOCK_MIN_CURRENT * np.percentile(pos, 95)) & (im > 0)
    quantum = _step(q[np.isfinite(q)])
    med_dq = float(np.median(dq[use])) if use.any() else 0.0
    if med_dq <= 0:
        return None, "no interval with both current and a CurrTot increment"
    block = max(1, int(np.ceil(CLOCK_BLOCK_QUANTA * quantum / med_dq)))
    est = []
    run = []
    for k in range(len(dq)):
        if not use[k]:
            run = []
            continue
        run.append(k)
        if len(run) == block:
            est.append(3.6 * np.sum(dq[run]) / np.sum(im[run]))
            run = []
    est = np.array(est)
    if len(est) < CLOCK_MIN_BLOCKS:
        return None, (
            f"{len(est)} usable "
            + (f"block(s) of {block} intervals" if block > 1 else "interval(s)")
            + f" with current, fewer than {CLOCK_MIN_BLOCKS}"
        )
    med = float(np.median(est))
    q25, q75 = (float(x) for x in np.percentile(est, [25, 75]))
    if abs(period - med) > CLOCK_AGREE * med:
        return None, (
            f"the record's period {period:.4g} s and the median interval {med:.4g} s differ by "
            f"more than {100 * CLOCK_AGREE:g} % (not a fixed logging rate, or a logging gap)"
        )
    info = {
        "n_intervals": int(np.sum(ok)),
        "n_resets": n_reset,
        "n_blocks": len(est),
        "block": block,
        "median_s": med,
        "q25_s": q25,
        "q75_s": q75,
    }
    return float(period), info


def _step(values) -> float:
    """The decimal step CurrTot is rounded to (1 mAh in firmware that logs whole mAh, 0.1, ...;
    0 for a float with more decimals than 3)."""
    for step in (1.0, 0.1, 0.01, 0.001):
        k = np.asarray(values, float) / step
        if np.allclose(k, np.round(k), rtol=0, atol=1e-6):
            return step
    return 0.0


def _battery_time_s(rows, src, name, cur, mah, warnings):
    """The battery record's times: its time field, else a clock rebuilt from CurrTot and Curr
    (:func:`charge_clock`), else pymavlink's estimate (:func:`_time_s`)."""
    if rows and ("TimeUS" in rows[0] or "TimeMS" in rows[0]):
        return _time_s(rows, src, name, warnings)
    if cur is None or mah is None:
        return _time_s(rows, src, name, warnings, why="no Curr or no CurrTot field")
    period, info = charge_clock(cur, mah)
    if period is None:
        return _time_s(rows, src, name, warnings, why=info)
    per = "intervals" if info["block"] == 1 else f"blocks of {info['block']} intervals"
    warnings.append(
        f"{name} has no TimeUS/TimeMS field (old firmware): times reconstructed from CurrTot at "
        f"a fixed logging period P = {period:.4g} s (3.6 x charge / current over "
        f"{info['n_intervals']} intervals; median over {info['n_blocks']} {per} "
        f"{info['median_s']:.4g} s, IQR {info['q25_s']:.4g}-{info['q75_s']:.4g} s"
        + (f"; {info['n_resets']} CurrTot reset(s) skipped" if info["n_resets"] else "")
        + "), not measured by a clock"
    )
    return period * np.arange(len(rows), dtype=float)


def _column(rows, keys):
    for k in keys:
        if rows and k in rows[0]:
            return k, np.array([float(r.get(k, np.nan)) for r in rows])
    return None, None


def _battery(reader, msgs, src, warnings):
    """(name, t_s, voltage_v, current_a, discharged_mah or None) from BAT or CURR."""
    for name in ("BAT", "CURR"):
        rows = msgs.get(name) or []
        if not rows:
            continue
        inst_key = next((k for k in ("Inst", "Instance", "I") if k in rows[0]), None)
        if inst_key:
            groups = {}
            for r in rows:
                groups.setdefault(int(r[inst_key]), []).append(r)
            if len(groups) > 1:

                def has_current(g):
                    c = np.array([float(r.get("Curr", 0.0)) for r in g])
                    return np.nanmax(np.abs(c)) > 0 if len(c) else False

                pick = 0 if 0 in groups and has_current(groups[0]) else None
                if pick is None:
                    pick = next((k for k in sorted(groups) if has_current(groups[k])), None)
                pick = min(groups) if pick is None else pick
                warnings.append(
                    f"{name}: {len(groups)} battery instances ({sorted(groups)}); used instance "
                    f"{pick}" + (" (the one with current)" if pick != 0 else "")
                )
                rows = groups[pick]
            else:
                rows = next(iter(groups.values()))
        kv, volt = _column(rows, ("Volt", "V"))
        kc, cur = _column(rows, ("Curr", "I"))
        _, mah = _column(rows, ("CurrTot",))
        if volt is None:
            raise InputError(f"{src}: message '{name}' has no field 'Volt'")
        fmt = _fmt_of(reader, name)
        if fmt is not None and kv in fmt.columns:
            fchar = fmt.format[fmt.columns.index(kv)]
            mults = getattr(fmt, "msg_mults", None) or []
            mult = mults[fmt.columns.index(kv)] if mults else None
            if fchar in _INT_CHARS and mult is None:
                # old CURR: centivolts and centiamps as plain int16
                volt = volt * 0.01
                if cur is not None and kc in fmt.columns:
                    if fmt.format[fmt.columns.index(kc)] in _INT_CHARS:
                        cur = cur * 0.01
                warnings.append(
                    f"{name}.Volt/Curr are integers without a multiplier (format "
                    f"'{fmt.format}'): read as centivolts and centiamps (old ArduPilot)"
                )
        # after the centiamp scaling: the charge clock needs the current in A
        t = _battery_time_s(rows, src, name, cur, mah, warnings)
        kt, thr = _column(rows, ("Thr", "ThrOut", "Throttle"))
        own = None
        if thr is not None and np.nanmax(thr) > 0:
            scale = 1e-3 if np.nanmax(thr) > 1.5 else 1.0  # old firmware: 0-1000
            own = (
                t,
                np.clip(thr * scale, 0.0, 1.0),
                f"{name}.{kt}",
                "TimeUS" not in rows[0] and "TimeMS" not in rows[0],
            )
        return name, t, volt, cur, mah, own
    have = sorted(k for k, v in msgs.items() if v and not k.startswith("_"))
    raise InputError(
        f"{src}: no BAT or CURR messages (no battery monitor logged); the log has "
        + (", ".join(have) if have else "no battery or output messages")
        + " (set BATT_MONITOR and log BAT)"
    )


def _pwm_range(reader, esc_range_us, warnings, user_range):
    """ESC range: the user's --esc-range, else MOT_PWM_MIN/MAX, else RC3_MIN/MAX, else default."""
    if user_range:
        return esc_range_us
    p = getattr(reader, "params", {}) or {}
    for lo_k, hi_k in (("MOT_PWM_MIN", "MOT_PWM_MAX"), ("RC3_MIN", "RC3_MAX")):
        lo, hi = float(p.get(lo_k, 0) or 0), float(p.get(hi_k, 0) or 0)
        if hi > lo > 0:
            warnings.append(f"throttle: ESC range {lo:g}-{hi:g} us from the log's {lo_k}/{hi_k}")
            return (lo, hi)
    warnings.append(
        f"throttle: ESC range {esc_range_us[0]:g}-{esc_range_us[1]:g} us assumed (no MOT_PWM_MIN/"
        "MAX in the log; set --esc-range)"
    )
    return esc_range_us


def motor_channels(pwm: dict[str, np.ndarray]) -> list[str]:
    """Output channels that drive motors: those that move (1-99 % span above MOTOR_MOVE_US)
    within a PWM range (800-2200 us); zeros (unused/disarmed outputs) are ignored."""
    keep = []
    for name, v in pwm.items():
        v = v[np.isfinite(v) & (v > 0)]
        if len(v) < 2:
            continue
        lo, hi = np.percentile(v, [1, 99])
        if hi - lo > MOTOR_MOVE_US and 800 <= np.median(v) <= 2200:
            keep.append(name)
    return keep


def pwm_to_throttle(pwm: np.ndarray, lo: float, hi: float, src, what: str):
    """PWM [us] -> throttle in [0, 1]; below ``lo`` (disarmed, e.g. 900 us) is 0, above ``hi``
    by more than 5 % of the range is an error that names --esc-range."""
    thr = (np.asarray(pwm, float) - lo) / (hi - lo)
    bad = thr > 1.05
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{src}: {what} sample {i}: PWM {pwm[i]:g} us above the ESC range [{lo:g}, {hi:g}] us; "
            "set the range (e.g. --esc-range LO HI)"
        )
    return np.clip(thr, 0.0, 1.0), int(np.sum(thr < 0))


def _throttle(reader, msgs, src, esc_range_us, user_range, warnings):
    """(t_s, throttle 0-1) from RCOU motor channels, else CTUN; None when neither is logged."""
    rows = msgs.get("RCOU") or []
    if rows:
        chans = [k for k in rows[0] if _CHANNEL.match(k)]
        pwm = {k: np.array([float(r[k]) for r in rows]) for k in chans}
        motors = motor_channels(pwm)
        if motors:
            lo, hi = _pwm_range(reader, esc_range_us, warnings, user_range)
            thr = []
            n_below = 0
            for k in motors:
                v, nb = pwm_to_throttle(pwm[k], lo, hi, src, f"RCOU.{k}")
                thr.append(v)
                n_below += nb
            still = [k for k in chans if k not in motors]
            warnings.append(
                f"throttle: mean of RCOU {', '.join(motors)} (the channels that move; assumed "
                "motors" + (f"; {', '.join(still)} constant or unused" if still else "") + ")"
            )
            if n_below:
                warnings.append(
                    f"throttle: {n_below} RCOU samples below {lo:g} us (disarmed/stopped) read "
                    "as throttle 0"
                )
            return _time_s(rows, src, "RCOU"), np.mean(thr, axis=0)
    ct = msgs.get("CTUN") or []
    if ct:
        key, v = _column(ct, ("ThO", "ThrOut"))
        if key is not None:
            scale = 1e-3 if key == "ThrOut" and np.nanmax(v) > 1.5 else 1.0
            warnings.append(
                f"throttle: CTUN.{key} (the controller's throttle output"
                + (", 0-1000 scaled to 0-1" if scale != 1 else "")
                + "; no RCOU motor channel moves)"
            )
            return _time_s(ct, src, "CTUN"), np.clip(v * scale, 0.0, 1.0)
    return None


def read_dataflash(
    path: str | Path,
    *,
    src=None,
    esc_range_us: tuple[float, float] = (1000.0, 2000.0),
    user_esc_range: bool = False,
) -> dict:
    """Battery and throttle series of a DataFlash log.

    Returns ``{t_s, voltage_v, current_a, discharged_mah, throttle_t_s, throttle, message,
    warnings, params}`` (arrays on the autopilot's boot clock; ``current_a`` / ``discharged_mah`` /
    ``throttle`` None when not logged).
    """
    p = Path(path)
    src = src or p
    if not p.exists():
        raise InputError(f"{src}: file not found")
    reader, _ = _open(p, src)
    msgs = _collect(reader, ("BAT", "CURR", "RCOU", "CTUN"), src)
    warnings: list[str] = []
    stop = _stopped_at(reader)
    if "_error" in msgs or stop is not None:
        where = f" at byte {stop[0]} of {stop[1]}" if stop else ""
        warnings.append(
            f"the log has a corrupted record{where}; read up to it, the rest is not used"
        )
    try:
        name, t, volt, cur, mah, own = _battery(reader, msgs, src, warnings)
    except InputError as e:
        if stop is None:
            raise
        raise InputError(
            f"{e} (the log is corrupted: readable up to byte {stop[0]} of {stop[1]})"
        ) from None
    if own is not None and own[3]:
        # no time field: aligning other messages by estimated times is unreliable, while the
        # battery record's own throttle is exact
        warnings.append(
            f"throttle: {own[2]} (in the battery record itself, 0-1000 scaled to 0-1; "
            "used because the log has no time fields to align RCOU/CTUN with)"
        )
        thr = own[:2]
    else:
        thr = _throttle(reader, msgs, src, esc_range_us, user_esc_range, warnings)
        if thr is None and own is not None:
            warnings.append(
                f"throttle: {own[2]} (the throttle in the battery record; no RCOU "
                "motor channel or CTUN)"
            )
            thr = own[:2]
    return {
        "t_s": t,
        "voltage_v": volt,
        "current_a": cur,
        "discharged_mah": mah,
        "throttle_t_s": None if thr is None else thr[0],
        "throttle": None if thr is None else thr[1],
        "message": name,
        "warnings": warnings,
        "params": dict(getattr(reader, "params", {}) or {}),  # PARM values (last logged)
    }


# --------------------------------------------------------------------------------------------
def write_dataflash(path: str | Path, messages: dict, *, text: bool | None = None) -> Path:
    """Write a small DataFlash log: ``messages`` maps NAME -> (format, [columns], rows) with
    rows a list of value tuples in column order (stored values: 'c' fields are given in their
    unscaled unit and multiplied by 100 here). Binary unless ``text`` (default: by suffix,
    '.log' is text). Records are written in the order given, all FMT records first."""
    p = Path(path)
    text = p.suffix.lower() == ".log" if text is None else text
    fmts = [("FMT", 128, "BBnNZ", ["Type", "Length", "Name", "Format", "Columns"])]
    for k, (name, (fmt, cols, _)) in enumerate(messages.items()):
        if len(fmt) != len(cols):
            raise ValueError(f"{name}: format {fmt!r} has {len(fmt)} fields, {len(cols)} columns")
        fmts.append((name, 129 + k, fmt, list(cols)))

    def size(fmt):
        return 3 + struct.calcsize("<" + "".join(_FMT_CHARS[c][0] for c in fmt))

    if text:
        lines = []
        for name, mid, fmt, cols in fmts:
            lines.append(f"FMT, {mid}, {size(fmt)}, {name}, {fmt}, {','.join(cols)}")
        for name, (fmt, _, rows) in messages.items():
            for row in rows:
                vals = []
                for c, v in zip(fmt, row, strict=True):
                    vals.append(str(v) if c in "nNZ" else (f"{v:.6g}" if c in "fd" else str(v)))
                lines.append(f"{name}, " + ", ".join(vals))
        p.write_text("\n".join(lines) + "\n")
        return p
    out = bytearray()
    for name, mid, fmt, cols in fmts:
        out += _HEAD + bytes([128])
        out += struct.pack(
            "<BB4s16s64s", mid, size(fmt), name.encode(), fmt.encode(), ",".join(cols).encode()
        )
    ids = {name: mid for name, mid, _, _ in fmts}
    for name, (fmt, _, rows) in messages.items():
        st = struct.Struct("<" + "".join(_FMT_CHARS[c][0] for c in fmt))
        for row in rows:
            vals = []
            for c, v in zip(fmt, row, strict=True):
                if c in "nNZ":
                    vals.append(str(v).encode())
                elif c in _INT_CHARS or c == "M":
                    vals.append(int(v))
                elif c in "cCeE":
                    vals.append(int(round(v * _FMT_CHARS[c][1])))
                else:
                    vals.append(float(v))
            out += _HEAD + bytes([ids[name]]) + st.pack(*vals)
    p.write_bytes(bytes(out))
    return p
