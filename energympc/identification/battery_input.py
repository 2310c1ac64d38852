"""The read phase of :func:`~.battery_fit.fit_battery`: a battery log as the fit takes it.

A log is read (PX4 ULog, ArduPilot DataFlash, bench CSV), cleaned to finite, time-ordered
samples with current positive on discharge, checked against its own charge counter, split into
a fitting and a predicted part, and binned (charge-preserving) when it is long.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError

MIN_SAMPLES = 20
MAX_POINTS = 4000  # longer logs are binned (charge-preserving current means) before fitting
COARSE_POINTS = 400  # the first, coarse pass of the fit


def read_log(path: str | Path) -> pd.DataFrame:
    """DataFrame t_s, voltage_v, current_a[, discharged_mah] of a battery log, through
    :func:`energympc.io.read_battery_log` (PX4 ULog, ArduPilot DataFlash, bench CSV). A CSV whose
    header already uses the canonical names (t_s, current_a, voltage_v[, discharged_mah]) is
    mapped explicitly."""
    from ..io import read_battery_log
    from ..io.mavlink import is_mavlink_url

    if is_mavlink_url(path):  # a live MAVLink link (udpin:0.0.0.0:14550): no file to check
        return read_battery_log(path)
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: file not found")
    columns = None
    if p.suffix.lower() in (".csv", ".txt"):
        try:
            with p.open(encoding="utf-8", errors="replace") as f:
                head = next((ln for ln in f if ln.strip() and not ln.startswith("#")), "")
        except OSError as e:
            raise InputError(f"{p}: cannot read ({e.__class__.__name__})") from None
        names = [c.strip() for c in head.split(",")]
        if {"t_s", "current_a", "voltage_v"} <= set(names):
            columns = {c: c for c in ("t_s", "current_a", "voltage_v", "discharged_mah")
                       if c in names}  # fmt: skip
    df = read_battery_log(p, columns=columns)
    df.attrs.setdefault("source", str(p))
    return df


def clean_log(df: pd.DataFrame, source: str) -> tuple[pd.DataFrame, list[str]]:
    """Finite, time-ordered samples (duplicate timestamps dropped); raises on too few."""
    warnings: list[str] = []
    for col in ("t_s", "voltage_v", "current_a"):
        if col not in df.columns:
            raise InputError(f"{source}: field '{col}' missing (no battery messages?)")
    d = df[["t_s", "voltage_v", "current_a"]].astype(float)
    ok = np.isfinite(d.to_numpy()).all(axis=1)
    if (~ok).any():
        warnings.append(f"dropped {int((~ok).sum())} samples with NaN voltage/current/time")
    d = d[ok]
    if not d["t_s"].is_monotonic_increasing:
        warnings.append("samples were not in time order: sorted by t_s")
        d = d.sort_values("t_s", kind="stable")
    dup = d["t_s"].duplicated()
    if dup.any():
        warnings.append(f"dropped {int(dup.sum())} samples with a repeated timestamp")
        d = d[~dup]
    d = d.reset_index(drop=True)
    if len(d) < MIN_SAMPLES:
        raise InputError(
            f"{source}: field 'voltage_v/current_a': {len(d)} valid samples, expected at least "
            f"{MIN_SAMPLES} (too few samples to fit a pack model)"
        )
    if (d["current_a"] < 0).mean() > 0.5:
        warnings.append(
            "current is negative on most samples: taken as charging-positive and sign-flipped "
            "(the model takes current positive on discharge)"
        )
        d["current_a"] = -d["current_a"]
    d["t_s"] -= d["t_s"].iloc[0]
    return d, warnings


def charge_check(df: pd.DataFrame) -> list[str]:
    """Compare the charge integrated from current and time with the log's own counter
    (``discharged_mah``): a mismatch means a wrong time base or current scale."""
    if "discharged_mah" not in df.columns or len(df) < 3:
        return []
    d = df[["t_s", "current_a", "discharged_mah"]].dropna().sort_values("t_s")
    t, i, q = (d[c].to_numpy(float) for c in ("t_s", "current_a", "discharged_mah"))
    logged = q[-1] - q[0]
    integ = float(np.sum(i[:-1] * np.diff(t))) / 3.6
    if logged <= 1.0 or not np.isfinite(integ):
        return []
    ratio = integ / logged
    if abs(ratio - 1.0) > 0.2:
        return [
            f"the charge from integrating current over the log's times ({integ:.0f} mAh) is "
            f"{ratio:.2g} x the log's own discharged_mah ({logged:.0f} mAh): the time base or the "
            "current scale is wrong (estimated timestamps of an old log?); the fit is unreliable"
        ]
    return []


def split_index(n_all: int, validate_fraction: float | None, source: str) -> int:
    """Samples of the fitting part: the first floor((1 - F) n) with ``validate_fraction`` F,
    else all; raises when either part is too short."""
    if validate_fraction is None:
        return n_all
    k_split = int(math.floor((1.0 - validate_fraction) * n_all))
    if k_split < MIN_SAMPLES or n_all - k_split < 2:
        raise InputError(
            f"{source}: field 'voltage_v': --validate-fraction {validate_fraction:g} leaves "
            f"{k_split} samples to fit and {n_all - k_split} to predict (need >= "
            f"{MIN_SAMPLES} and >= 2)"
        )
    return k_split


def bin_log(d: pd.DataFrame, max_points: int) -> pd.DataFrame:
    """Charge-preserving binning: current = mean over the bin, voltage = mean, t = bin start."""
    n = len(d)
    if n <= max_points:
        return d
    edges = np.linspace(0, n, max_points + 1).astype(int)
    t, i, v = d.t_s.to_numpy(), d.current_a.to_numpy(), d.voltage_v.to_numpy()
    dt = np.diff(t, append=t[-1] + np.median(np.diff(t)))
    rows = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        w = dt[a:b]
        rows.append((t[a], np.sum(i[a:b] * w) / np.sum(w), float(np.mean(v[a:b]))))
    return pd.DataFrame(rows, columns=["t_s", "current_a", "voltage_v"])


def columns(d: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_s, current_a, voltage_v) of a log as arrays."""
    return tuple(d[c].to_numpy() for c in ("t_s", "current_a", "voltage_v"))
