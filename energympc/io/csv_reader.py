"""Generic CSV reader: a column mapping (names, units, scale) onto the canonical SI channels.

Canonical channel names (the identification pipeline and ``fit-current`` use only these):

    t_s, dR, dP, dF, dFdiff, fn_n, fe_n, fd_n, tx_nm, ty_nm, tz_nm,
    current_a, voltage_v, thrust_n, torque_nm, power_w, theta_x_deg, theta_y_deg, ...

A mapping entry is either the source column name (already SI) or
``{column: NAME, unit: UNIT, scale: S, offset: O}`` giving ``value_SI = unit(raw) * S + O``; the
unit ``esc_us`` maps an ESC pulse to throttle with ``range: [lo_us, hi_us]`` (default 1000-2000).
Every problem (empty file, missing column, non-numeric cell, NaN, unsorted or duplicate
timestamps) raises :class:`~energympc.errors.InputError` naming the file and the column.
"""

from __future__ import annotations

import difflib
import io
import re
import unicodedata
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError

#: unit -> factor to SI (multiplicative). Keys are normalised by :func:`norm_unit`.
UNIT_FACTORS = {
    # time
    "s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9, "min": 60.0,
    # force
    "n": 1.0, "mn": 1e-3, "kn": 1e3, "gf": 9.80665e-3, "kgf": 9.80665, "lbf": 4.4482216,
    "ozf": 0.27801385,
    # torque
    "nm": 1.0, "mnm": 1e-3, "nmm": 1e-3, "kgfm": 9.80665, "gfcm": 9.80665e-5, "lbfin": 0.1129848,
    "ozfin": 7.0615518e-3,
    # electrical
    "a": 1.0, "ma": 1e-3, "v": 1.0, "mv": 1e-3, "w": 1.0, "kw": 1e3,
    # angles and fractions
    "deg": 1.0, "rad": 180.0 / np.pi, "%": 0.01, "-": 1.0, "": 1.0, "1": 1.0,
}  # fmt: skip


def norm_unit(unit: str) -> str:
    """'N·m' -> 'nm', 'µs' -> 'us', 'kgf' -> 'kgf' (case, dots and spaces removed)."""
    u = unicodedata.normalize("NFKC", str(unit)).lower()
    u = u.replace("μ", "u").replace("µ", "u")
    return re.sub(r"[\s·⋅.*_]", "", u)


def norm_name(name: str) -> str:
    """Column-name key for tolerant matching (Unicode forms, case, spacing)."""
    n = unicodedata.normalize("NFKC", str(name)).strip().lower()
    n = n.replace("μ", "u").replace("⋅", "·")
    return re.sub(r"\s+", " ", n)


# --------------------------------------------------------------------------------------------
def read_text(path: str | Path) -> str:
    """File text; UTF-8 (with or without BOM) first, then cp1252 (Windows exports write µ as B5)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{p}: file not found") from None
    except (IsADirectoryError, PermissionError) as e:
        raise InputError(f"{p}: cannot read ({e.__class__.__name__})") from None
    if p.suffix == ".gz":
        import gzip

        try:
            raw = gzip.decompress(raw)
        except OSError:
            raise InputError(f"{p}: not a valid gzip file") from None
    for enc in ("utf-8-sig", "cp1252"):
        try:
            return raw.decode(enc)
        except UnicodeDecodeError:
            continue
    raise InputError(f"{p}: cannot decode the text (expected UTF-8 or cp1252)")


def read_raw_csv(path: str | Path, header_line: int | None = None) -> pd.DataFrame:
    """All cells as strings. Lines starting with '#' before the header are comments.

    ``header_line`` (0-based, counted after dropping comments) overrides the first non-comment
    line as the header row.
    """
    p = Path(path)
    text = read_text(p)
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputError(f"{p}: file is empty (expected a header row and data rows)")
    if header_line:
        lines = lines[header_line:]
    if len(lines) < 2:
        raise InputError(f"{p}: no data rows after the header")
    try:
        df = pd.read_csv(io.StringIO("\n".join(lines)), dtype=str, keep_default_na=False)
    except pd.errors.ParserError as e:
        raise InputError(f"{p}: malformed CSV ({str(e).splitlines()[0]})") from None
    # Exports often end every line with a comma: drop the unnamed, all-empty trailing column.
    drop = [c for c in df.columns if str(c).startswith("Unnamed:") and (df[c] == "").all()]
    return df.drop(columns=drop)


def find_column(df: pd.DataFrame, name: str, src, what: str = "column") -> str:
    """Exact column name, else a unique tolerant match; else InputError with a suggestion."""
    if name in df.columns:
        return name
    key = norm_name(name)
    hits = [c for c in df.columns if norm_name(c) == key]
    if len(hits) == 1:
        return hits[0]
    near = difflib.get_close_matches(name, [str(c) for c in df.columns], n=1, cutoff=0.5)
    hint = f" (did you mean '{near[0]}'?)" if near else ""
    cols = ", ".join(f"'{c}'" for c in list(df.columns)[:12])
    raise InputError(f"{src}: missing {what} '{name}'{hint}; the file has {cols}")


def numeric_column(df: pd.DataFrame, col: str, src, *, allow_nan: bool = False) -> np.ndarray:
    """Column as float array; non-numeric or empty cells -> InputError naming column and row."""
    s = df[col]
    if not pd.api.types.is_numeric_dtype(s):  # object or pandas' string dtype
        text = s.astype(str).str.strip()
        vals = pd.to_numeric(text, errors="coerce")
        bad = vals.isna() & ~text.str.lower().isin(["", "nan"])
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise InputError(
                f"{src}: column '{col}' row {i + 1}: expected a number, got {text.iloc[i]!r}"
            )
        arr = vals.to_numpy(dtype=float)
    else:
        arr = s.to_numpy(dtype=float)
    if not allow_nan:
        nan = ~np.isfinite(arr)
        if nan.any():
            i = int(np.flatnonzero(nan)[0])
            raise InputError(
                f"{src}: column '{col}' row {i + 1}: empty or NaN cell ({int(nan.sum())} in "
                f"total); expected a finite number in every row"
            )
    return arr


def check_time(t: np.ndarray, src, col: str = "t_s") -> None:
    """Timestamps must be strictly increasing (resampling needs it)."""
    d = np.diff(t)
    if (d <= 0).any():
        i = int(np.flatnonzero(d <= 0)[0])
        kind = "duplicate" if d[i] == 0 else "unsorted"
        raise InputError(
            f"{src}: column '{col}' row {i + 2}: {kind} timestamp {t[i + 1]!r} after {t[i]!r}; "
            "expected strictly increasing times"
        )


def convert(values: np.ndarray, spec: dict, src, col: str) -> np.ndarray:
    """Apply unit, scale and offset of a mapping entry to raw values."""
    unit = spec.get("unit", "")
    if norm_unit(unit) in ("escus", "pwmus", "escpulseus"):
        lo, hi = spec.get("range", (1000.0, 2000.0))
        return esc_to_throttle(values, lo, hi, src, col)
    key = norm_unit(unit)
    if key not in UNIT_FACTORS:
        raise InputError(
            f"{src}: column '{col}': unknown unit {unit!r}; expected one of "
            f"{sorted(k for k in UNIT_FACTORS if k)} or 'esc_us'"
        )
    scale = float(spec.get("scale", 1.0))
    offset = float(spec.get("offset", 0.0))
    return values * UNIT_FACTORS[key] * scale + offset


def esc_to_throttle(pulse_us: np.ndarray, lo: float, hi: float, src, col: str) -> np.ndarray:
    """ESC pulse [us] -> throttle in [0, 1], linear between ``lo`` and ``hi`` microseconds."""
    if not hi > lo:
        raise InputError(f"{src}: column '{col}': ESC range [{lo}, {hi}] us must have lo < hi")
    thr = (np.asarray(pulse_us, float) - lo) / (hi - lo)
    tol = 0.05  # a few percent outside is trim/calibration; far outside is a wrong range
    bad = (thr < -tol) | (thr > 1 + tol)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{src}: column '{col}' row {i + 1}: ESC pulse {pulse_us[i]:g} us outside the ESC "
            f"range [{lo:g}, {hi:g}] us; set the range (e.g. --esc-range LO HI)"
        )
    return np.clip(thr, 0.0, 1.0)


def normalise_spec(entry, src, channel: str) -> dict:
    if isinstance(entry, str):
        return {"column": entry}
    if isinstance(entry, dict) and isinstance(entry.get("column"), str):
        unknown = set(entry) - {"column", "unit", "scale", "offset", "range"}
        if unknown:
            raise InputError(
                f"{src}: key 'columns.{channel}': unknown field(s) {sorted(unknown)}; expected "
                "column, unit, scale, offset, range"
            )
        return dict(entry)
    raise InputError(
        f"{src}: key 'columns.{channel}': expected a column name or "
        f"{{column: NAME, unit: U, scale: S}}, got {entry!r}"
    )


def read_csv(
    path: str | Path,
    columns: dict,
    *,
    time: str | None = "t_s",
    header_line: int | None = None,
    require_time_order: bool = True,
) -> pd.DataFrame:
    """Read a CSV and map its columns to canonical channels (see module docstring).

    ``columns`` maps canonical name -> column spec; ``time`` is the canonical name of the time
    channel (checked strictly increasing) or None for static data.
    """
    p = Path(path)
    raw = read_raw_csv(p, header_line)
    out = {}
    for channel, entry in columns.items():
        spec = normalise_spec(entry, p, channel)
        col = find_column(raw, spec["column"], p)
        out[channel] = convert(numeric_column(raw, col, p), spec, p, col)
    df = pd.DataFrame(out)
    if time is not None:
        if time not in df:
            raise InputError(f"{p}: no time column mapped (expected a '{time}' entry in columns)")
        if require_time_order:
            check_time(df[time].to_numpy(), p, normalise_spec(columns[time], p, time)["column"])
    df.attrs["source"] = str(p)
    return df
