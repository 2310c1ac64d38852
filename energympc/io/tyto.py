"""Tyto Robotics / RCbenchmark thrust-stand CSV exports, read as they come.

The RCbenchmark GUI (Series 1520/1580/1585) writes one header row such as

    Time (s),ESC signal (µs),Servo 1 (µs),...,Torque (N·m),Thrust (gf),Voltage (V),Current (A),
    Motor Electrical Speed (RPM),...,Electrical Power (W),...,App message,

in UTF-8 (µ, ·), every line ending with a comma, empty cells for unused servos, and the thrust in
the unit chosen in the GUI (gf, kgf, N, lbf, ozf). Some exports carry a preamble line above the
header; the header is found automatically (first line naming both a time and an ESC/thrust column).
Channels are converted to SI and renamed to the canonical names of :mod:`.csv_reader`.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from .csv_reader import (
    UNIT_FACTORS,
    esc_to_throttle,
    norm_name,
    norm_unit,
    numeric_column,
    read_text,
)
from .esc import dshot_to_throttle, esc_protocol_of
from .table import read_table

_UNIT_RE = re.compile(r"^(?P<name>.*?)\s*\((?P<unit>[^()]*)\)\s*$")
# canonical channel -> (name prefix as normalised by norm_name, allowed units)
_CHANNELS = {
    "t_s": ("time", {"s", "ms"}),
    "thrust_n": ("thrust", {"gf", "kgf", "n", "lbf", "ozf", "mn"}),
    "torque_nm": ("torque", {"nm", "nmm", "mnm", "lbfin", "ozfin", "kgfm", "gfcm"}),
    "voltage_v": ("voltage", {"v", "mv"}),
    "current_a": ("current", {"a", "ma"}),
    "power_w": ("electrical power", {"w", "kw"}),
    "rpm": ("motor electrical speed", {"rpm"}),
}


def _split(col: str):
    m = _UNIT_RE.match(str(col))
    if not m:
        return norm_name(col), ""
    return norm_name(m["name"]), norm_unit(m["unit"])


def find_header(lines: list[str]) -> int | None:
    """Index of the header line: the first of the first 50 naming time and ESC or thrust."""
    for i, ln in enumerate(lines[:50]):
        low = norm_name(ln)
        if "time" in low and ("esc" in low or "thrust" in low) and "," in ln:
            return i
    return None


def is_tyto(path: str | Path) -> bool:
    """True when the file looks like a Tyto/RCbenchmark export (ESC signal column in a header)."""
    try:
        lines = read_text(path).splitlines()
    except InputError:
        return False
    i = find_header(lines)
    return i is not None and "esc" in norm_name(lines[i])


def read_tyto(
    path: str | Path,
    esc_range_us: tuple[float, float] = (1000.0, 2000.0),
    esc_protocol: str = "auto",
) -> pd.DataFrame:
    """Canonical DataFrame (t_s, dF, thrust_n, torque_nm, voltage_v, current_a, power_w, rpm;
    the channels the file has). ``dF`` comes from the ESC pulse via ``esc_range_us`` (or from
    DShot values, see :mod:`.bench`). Blank lines and repeated headers are skipped; for the
    tolerant reader (blank commands, sweeps, tare, supply limit) use :func:`.bench.read_bench`.
    """
    p = Path(path)
    text = read_text(p)
    if not text.strip():
        raise InputError(f"{p}: file is empty (expected an RCbenchmark/Tyto CSV export)")
    if find_header([ln for ln in text.splitlines() if ln.strip()]) is None:
        raise InputError(
            f"{p}: no Tyto/RCbenchmark header found (expected a row with 'Time (s)' and "
            "'ESC signal (µs)' or 'Thrust (...)' columns)"
        )
    raw, _, _ = read_table(p, find_header=find_header)
    warnings: list[str] = []
    df = map_tyto(raw, p, esc_range_us, esc_protocol, warnings)
    df.attrs["warnings"] = warnings
    return df


def map_tyto(raw: pd.DataFrame, p, esc_range_us, esc_protocol: str, warnings: list):
    """Tyto/RCbenchmark columns (strings) -> canonical SI channels."""
    out: dict[str, np.ndarray] = {}
    esc_cols = [c for c in raw.columns if _split(c)[0].startswith("esc")]
    thr_cols = [c for c in raw.columns if _split(c)[0] == "throttle"]
    if esc_cols:
        col = esc_cols[0]
        vals = numeric_column(raw, col, p)
        unit = _split(col)[1]
        proto = esc_protocol_of(vals, unit, esc_protocol, col, warnings)
        if proto == "dshot":
            out["dF"], n0 = dshot_to_throttle(vals, p, col)
            if n0:
                warnings.append(f"'{col}': {n0} DShot values below 48 (stop/commands) read as 0")
        else:
            out["dF"] = esc_to_throttle(vals, *esc_range_us, p, col)
    elif thr_cols:
        col = thr_cols[0]
        scale = 0.01 if _split(col)[1] == "%" else 1.0
        out["dF"] = numeric_column(raw, col, p) * scale
    else:
        raise InputError(f"{p}: missing column 'ESC signal (µs)' (or 'Throttle (%)')")
    cols = {}
    for channel, (prefix, units) in _CHANNELS.items():
        for col in raw.columns:
            name, unit = _split(col)
            if name == prefix and unit in units:
                # optional channels may be empty in some exports; the caller checks NaNs
                vals = numeric_column(raw, col, p, allow_nan=True)
                factor = 1.0 if unit == "rpm" else UNIT_FACTORS[unit]
                if channel == "t_s" and unit == "ms":
                    factor = 1e-3
                out[channel] = vals * factor
                cols[channel] = col
                break
    df = pd.DataFrame(out)
    df.attrs["source"] = str(p)
    df.attrs["columns"] = {**cols, "dF": (esc_cols or thr_cols)[0]}
    return df
