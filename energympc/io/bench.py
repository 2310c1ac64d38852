"""Bench exports as users have them: ``read_bench(path)``, a tolerant front end to the Tyto
(:mod:`.tyto`) and mapped-CSV (:mod:`.csv_reader`) readers.

What real exports contain, handled without editing the file (each with a warning in
``df.attrs['warnings']`` saying what was skipped or assumed):

- blank command cells (the ESC had not started): those rows are skipped;
- DShot command values (0-2047) under an ``ESC signal`` header with no unit: detected when the
  values reach below 800 (no PWM ESC goes there), or forced with ``esc_protocol='dshot'``;
  0 and the DShot special commands 1-47 read as stopped, 48-2047 map linearly onto 0-1;
- header-less whitespace (or comma/tab/semicolon) text: ``no_header=True`` with a mapping of
  1-based column indices (``{'dF': {'column': '2', 'unit': 'esc_us'}}``);
- a throttle header spelled ``ESC (µs)`` (UTF-8 or cp1252);
- several sweeps in one file separated by blank lines (a repeated header is skipped): column
  ``sweep`` numbers them (1, 2, ...), time is shifted so that it keeps increasing, ``sweep=K``
  keeps one;
- tare offsets of thrust and torque at zero command: the mean at zero command (per sweep, at
  least 5 samples) is subtracted when it exceeds 3 standard errors and 0.2 % of the channel's
  full scale (the current at zero command is the electronics' idle draw, a real load, and is
  kept);
- a motor that stops while commanded (the ESC cut out on low voltage or lost sync: RPM 0 and
  idle current at a command that spun it before): those samples are excluded;
- a bench supply hitting its current limit: the voltage collapses while the current stays at
  its ceiling over several commands; such samples (below the source line V = V0 - R I fitted on
  the lower currents by more than max(1 % V0, 6 sigma)) are excluded.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from .csv_reader import check_time, convert, find_column, norm_name, normalise_spec
from .esc import DSHOT_MAX, DSHOT_MIN, dshot_to_throttle
from .table import read_table
from .tyto import find_header, map_tyto

SUPPLY_DROP = 0.01  # voltage below the source line, relative to V0, that marks a collapse
TARE_SIGMAS = 3.0
TARE_MIN_SAMPLES = 5
TARE_REL = 0.002  # offsets below 0.2 % of the channel's full scale are left alone


def _drop_blank_commands(raw: pd.DataFrame, col: str, src, warnings) -> pd.DataFrame:
    blank = (raw[col].str.strip() == "").to_numpy()
    if not blank.any():
        return raw
    if blank.all():
        raise InputError(f"{src}: column '{col}' is empty in every row; expected the command")
    lines = raw.attrs["line"][blank]
    lead = int(np.argmax(~blank))
    warnings.append(
        f"skipped {int(blank.sum())} rows with a blank '{col}' cell (no command: the ESC had not "
        f"started), file lines {lines[0]}-{lines[-1]}"
        + (f", {lead} of them before the first command" if lead else "")
    )
    keep = ~blank
    out = raw.loc[keep].reset_index(drop=True)
    out.attrs["sweep"] = raw.attrs["sweep"][keep]
    out.attrs["line"] = raw.attrs["line"][keep]
    return out


def _map_generic(raw, columns, src, esc_range_us, esc_protocol, no_header, warnings):
    from .csv_reader import numeric_column

    out = {}
    if "dF" in columns:
        spec = normalise_spec(columns["dF"], src, "dF")
        col = _column(raw, spec["column"], src, no_header)
        raw = _drop_blank_commands(raw, col, src, warnings)
    for channel, entry in columns.items():
        spec = normalise_spec(entry, src, channel)
        col = _column(raw, spec["column"], src, no_header)
        vals = numeric_column(raw, col, src)
        unit = spec.get("unit", "")
        label = f"column {col}" if no_header else col
        if channel == "dF" and unit.lower() in ("dshot", "esc_us", "pwm_us", ""):
            proto = "dshot" if unit.lower() == "dshot" else esc_protocol
            if unit.lower() in ("esc_us", "pwm_us") and proto == "auto":
                proto = "pwm"
            if unit == "" and proto == "auto":
                proto = None  # a plain 0-1 throttle
            if proto == "dshot":
                out[channel], n0 = dshot_to_throttle(vals, src, label)
                warnings.append(
                    f"'{label}': DShot commands mapped {DSHOT_MIN}-{DSHOT_MAX} -> 0-1"
                    + (f" ({n0} stop/command values < {DSHOT_MIN} read as 0)" if n0 else "")
                )
                continue
            if proto == "pwm":
                spec = {**spec, "unit": "esc_us", "range": spec.get("range", esc_range_us)}
        out[channel] = convert(vals, spec, src, label)
    return out, raw


def _column(raw, name, src, no_header):
    if no_header:
        if not str(name).isdigit():
            raise InputError(
                f"{src}: --map: with --no-header expected a 1-based column index, got '{name}'"
            )
        k = int(name)
        if not 1 <= k <= raw.shape[1]:
            raise InputError(
                f"{src}: --map: column index {k} out of range; the file has {raw.shape[1]} columns"
            )
        return str(k)
    return find_column(raw, name, src)


def read_bench(
    path: str | Path,
    *,
    columns: dict | None = None,
    esc_range_us: tuple[float, float] = (1000.0, 2000.0),
    esc_protocol: str = "auto",
    no_header: bool = False,
    sweep: int | None = None,
    supply_limit: bool = True,
) -> pd.DataFrame:
    """Canonical DataFrame (dF, current_a, voltage_v, thrust_n, torque_nm, t_s, ...; ``sweep``
    with several sweeps) of a bench export; see the module docstring for what is handled."""
    p = Path(path)
    if esc_protocol not in ("auto", "pwm", "dshot"):
        raise InputError(f"--esc-protocol: expected auto, pwm or dshot, got {esc_protocol!r}")
    if no_header and not columns:
        raise InputError(f"{p}: --no-header needs --map NAME=INDEX[:UNIT] for each channel")
    warnings: list[str] = []
    raw, header, _ = read_table(
        p, no_header=no_header, find_header=None if columns else find_header
    )
    if columns:
        out, raw = _map_generic(raw, columns, p, esc_range_us, esc_protocol, no_header, warnings)
        df = pd.DataFrame(out)
        df.attrs["columns"] = {ch: normalise_spec(e, p, ch)["column"] for ch, e in columns.items()}
    else:
        if header is None or find_header([header]) is None:
            raise InputError(
                f"{p}: no Tyto/RCbenchmark header found (expected a row with 'Time (s)' and "
                "'ESC signal (µs)' or 'Thrust (...)' columns); map the columns, e.g. --map "
                "dF=throttle --map current_a=current (--no-header --map dF=2:esc_us for a file "
                "without a header)"
            )
        esc = [c for c in raw.columns if norm_name(c).startswith("esc")]
        if esc:
            raw = _drop_blank_commands(raw, esc[0], p, warnings)
        df = map_tyto(raw, p, esc_range_us, esc_protocol, warnings)
    sw = raw.attrs["sweep"]
    n_sweeps = len(np.unique(sw))
    if n_sweeps > 1:
        df["sweep"] = pd.factorize(sw)[0] + 1
        _shift_sweep_times(df, warnings)
        if sweep is None:
            warnings.append(
                f"{n_sweeps} sweeps separated by blank lines: all used (column 'sweep' numbers "
                "them; --sweep K fits one)"
            )
    if sweep is not None:
        if "sweep" not in df:
            if sweep != 1:
                raise InputError(f"{p}: --sweep {sweep}: the file has one sweep")
        else:
            if not 1 <= sweep <= n_sweeps:
                raise InputError(f"{p}: --sweep {sweep}: the file has sweeps 1-{n_sweeps}")
            df = df.loc[df["sweep"] == sweep].reset_index(drop=True)
            warnings.append(f"sweep {sweep} of {n_sweeps} used")
    _tare(df, warnings)
    df = exclude_stopped(df, warnings)
    if supply_limit:
        df = exclude_supply_limit(df, warnings)
    if "t_s" in df and columns:
        check_time(df["t_s"].to_numpy(), p, df.attrs.get("columns", {}).get("t_s", "t_s"))
    df.attrs["source"] = str(p)
    df.attrs["warnings"] = warnings
    return df


def _shift_sweep_times(df, warnings):
    if "t_s" not in df:
        return
    t = df["t_s"].to_numpy(float).copy()
    sw = df["sweep"].to_numpy()
    shifted = []
    for k in np.unique(sw)[1:]:
        m = sw == k
        prev = t[sw == k - 1]
        if len(prev) and t[m][0] <= prev[-1]:
            d = np.diff(prev)
            dt = float(np.median(d[d > 0])) if (d > 0).any() else 1.0
            t[m] += prev[-1] + dt - t[m][0]
            shifted.append(int(k))
    if shifted:
        df["t_s"] = t
        warnings.append(
            f"time restarts in sweep(s) {', '.join(map(str, shifted))}: shifted to follow the "
            "previous sweep"
        )


def _tare(df, warnings):
    """Subtract the thrust/torque reading at zero command (per sweep) when above its noise."""
    if "dF" not in df:
        return
    zero = df["dF"].to_numpy() <= 1e-9
    if "rpm" in df:
        r = df["rpm"].to_numpy(float)
        if np.isfinite(r).any() and np.nanmax(r) > 0:
            zero &= ~(r > 0)  # a spinning rotor is no tare
    groups = df["sweep"].to_numpy() if "sweep" in df else np.ones(len(df), int)
    for chan, unit in (("thrust_n", "N"), ("torque_nm", "N·m")):
        if chan not in df:
            continue
        v = df[chan].to_numpy(float).copy()
        done = []
        for g in np.unique(groups):
            m = zero & (groups == g) & np.isfinite(v)
            if m.sum() < TARE_MIN_SAMPLES:
                continue
            off = float(np.mean(v[m]))
            sem = float(np.std(v[m], ddof=1) / np.sqrt(m.sum()))
            full = float(np.nanmax(np.abs(v[groups == g])))
            if abs(off) > max(TARE_SIGMAS * sem, TARE_REL * full, 1e-12):
                v[groups == g] -= off
                done.append((g, off, int(m.sum())))
        if done:
            df[chan] = v
            vals = ", ".join(
                f"{off:+.4g} {unit}" + (f" (sweep {g})" if len(done) > 1 else "")
                for g, off, _ in done
            )
            warnings.append(
                f"tare: {chan} reads {vals} at zero command (mean of {done[0][2]} samples); "
                "subtracted"
            )


def exclude_stopped(df: pd.DataFrame, warnings: list) -> pd.DataFrame:
    """Drop samples with RPM 0 at a command at or above one that already spun the motor."""
    if not {"rpm", "dF"} <= set(df.columns):
        return df
    r = df["rpm"].to_numpy(float)
    u = df["dF"].to_numpy(float)
    spin = np.isfinite(r) & (r > 0)
    if not spin.any():
        return df  # no RPM probe: the column is all zeros
    sw = df["sweep"].to_numpy() if "sweep" in df else np.ones(len(df), int)
    bad = np.zeros(len(df), bool)
    last = None  # command of the last spinning sample of the current run
    for i in range(len(df)):  # in file order: a cut-out follows a sample that spun
        if i and sw[i] != sw[i - 1]:
            last = None
        if spin[i]:
            last = u[i]
        elif last is not None and u[i] > 0 and u[i] >= last - 1e-9:
            bad[i] = True
        else:
            last = None  # the command went down: a normal stop
    if not bad.any():
        return df
    warnings.append(
        f"motor stopped while commanded: {int(bad.sum())} samples with RPM 0 at dF >= "
        f"{np.min(u[bad]):.2f}, right after it spun at a lower or equal command (ESC cut-out, "
        "low voltage or lost sync): excluded"
    )
    out = df.loc[~bad].reset_index(drop=True)
    out.attrs.update(df.attrs)
    return out


def exclude_supply_limit(df: pd.DataFrame, warnings: list) -> pd.DataFrame:
    """Drop samples where a bench supply's current limit holds the current and collapses the
    voltage: command levels whose mean current sits at the ceiling (within 3 % of the highest,
    at least two levels: the current no longer follows the command) and whose voltage lies
    below the source line V = V0 - R I (fitted on the currents below 80 % of the ceiling) by
    more than max(1 % V0, 6 sigma), on at least two levels. An ESC or power limit also plateaus
    the current but keeps the voltage on the line, and is left to the saturation warning."""
    if not {"voltage_v", "current_a", "dF"} <= set(df.columns):
        return df
    V = df["voltage_v"].to_numpy(float)
    I = df["current_a"].to_numpy(float)
    u = np.round(df["dF"].to_numpy(float), 6)
    ok = np.isfinite(V) & np.isfinite(I)
    levels = np.unique(u[ok])
    if ok.sum() < 8 or len(levels) < 4:
        return df
    i_lvl = np.array([np.mean(I[ok & (u == lv)]) for lv in levels])
    ceiling = float(np.max(i_lvl))
    at_ceiling = levels[i_lvl >= 0.97 * ceiling]
    if len(at_ceiling) < 2:
        return df
    lowI = ok & (I < 0.8 * ceiling)
    if lowI.sum() < 4 or np.ptp(I[lowI]) <= 0:
        return df
    slope, v0 = np.polyfit(I[lowI], V[lowI], 1)
    res = V - (v0 + slope * I)
    sigma = 1.4826 * float(np.median(np.abs(res[lowI] - np.median(res[lowI]))))
    thr = max(SUPPLY_DROP * v0, 6 * sigma)
    bad = ok & np.isin(u, at_ceiling) & (res < -thr)
    if len(np.unique(u[bad])) < 2:  # a limit holds over every higher command, not one sample
        return df
    warnings.append(
        f"supply current limit: {int(bad.sum())} samples at {np.median(I[bad]):.2f} A where the "
        f"voltage collapses to {np.min(V[bad]):.2f} V (the source line V = {v0:.2f} V - "
        f"{-slope:.3g} ohm * I predicts {np.median(v0 + slope * I[bad]):.2f} V) while the "
        f"current no longer follows the command: excluded, from dF = {np.min(u[bad]):.2f}"
    )
    out = df.loc[~bad].reset_index(drop=True)
    out.attrs.update(df.attrs)
    return out


def parse_index_map(columns: dict) -> dict:
    """Validate an index mapping for --no-header (values must be 1-based integers)."""
    for ch, spec in columns.items():
        col = spec["column"] if isinstance(spec, dict) else spec
        if not re.fullmatch(r"\d+", str(col)) or int(col) < 1:
            raise InputError(
                f"--map {ch}={col}: with --no-header expected a 1-based column index (e.g. "
                f"{ch}=2[:UNIT])"
            )
    return columns
