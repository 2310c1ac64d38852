"""Bench-data preprocessing of report 2.2.1: bias removal (Table 1), weight compensation, PCHIP
resampling of inputs and sensor to one 200 Hz grid, removal of the residual pre-experiment offset.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.interpolate import PchipInterpolator

from ..errors import InputError

INPUTS = ("dR", "dP", "dF", "dFdiff")
WRENCH = ("fn_n", "fe_n", "fd_n", "tx_nm", "ty_nm", "tz_nm")
#: parameter-file keys of ``sensor_bias`` for each wrench channel (Table 1)
BIAS_KEYS = dict(zip(WRENCH, ("fn_n", "fe_n", "fd_n", "tx_nm", "ty_nm", "tz_nm"), strict=True))


def bias_from_no_load(df: pd.DataFrame, channels=WRENCH) -> dict[str, float]:
    """Mean of each channel of a no-load recording (sensor without the drone), Table 1."""
    missing = [c for c in channels if c not in df]
    if missing:
        raise InputError(f"{df.attrs.get('source', '<no-load>')}: missing channel(s) {missing}")
    return {c: float(df[c].mean()) for c in channels}


def remove_bias(df: pd.DataFrame, bias: dict[str, float]) -> pd.DataFrame:
    """Subtract the no-load bias of every channel present in both."""
    out = df.copy()
    for c, b in bias.items():
        if c in out:
            out[c] = out[c] - b
    return out


def compensate_weight(df: pd.DataFrame, mass_kg: float, g_mps2: float) -> pd.DataFrame:
    """Remove the weight m g of the drone hanging on the sensor from F_D (NED: weight is +D), so
    that F_D is the propulsion force only (negative = lift, as in eq. 7)."""
    out = df.copy()
    if "fd_n" in out:
        out["fd_n"] = out["fd_n"] - mass_kg * g_mps2
    return out


def resample(
    frames: list[pd.DataFrame],
    rate_hz: float = 200.0,
    hold: tuple[str, ...] = INPUTS,
) -> pd.DataFrame:
    """All streams on one grid at ``rate_hz`` over their common time span.

    Sensor channels use PCHIP (MATLAB ``retime(..., 'pchip')``, as in the report). Command
    channels (``hold``) use a zero-order hold instead: a command is piecewise constant, and PCHIP
    between two command samples would invent a ramp that shifts every step (and the delay
    estimate) by up to half a command period.
    """
    if not frames:
        raise InputError("no recordings to resample")
    t0 = max(float(f["t_s"].iloc[0]) for f in frames)
    t1 = min(float(f["t_s"].iloc[-1]) for f in frames)
    if not t1 > t0:
        srcs = ", ".join(str(f.attrs.get("source", "?")) for f in frames)
        raise InputError(f"{srcs}: recordings do not overlap in time")
    n = int(np.floor((t1 - t0) * rate_hz + 1e-9)) + 1
    t = t0 + np.arange(n) / rate_hz
    out = {"t_s": t}
    for f in frames:
        tf = f["t_s"].to_numpy()
        for c in f.columns:
            if c == "t_s":
                continue
            if c in out:
                raise InputError(
                    f"{f.attrs.get('source', '?')}: channel '{c}' given by two recordings"
                )
            y = f[c].to_numpy(dtype=float)
            if c in hold:
                idx = np.clip(np.searchsorted(tf, t + 1e-12, side="right") - 1, 0, len(tf) - 1)
                out[c] = y[idx]
            elif len(tf) >= 2:
                out[c] = PchipInterpolator(tf, y, extrapolate=True)(t)
            else:
                out[c] = np.full(n, y[0])
    df = pd.DataFrame(out)
    df.attrs["rate_hz"] = rate_hz
    return df


def experiment_start(df: pd.DataFrame, inputs=INPUTS, tol: float = 1e-6) -> float:
    """Time of the first change of any input (the end of the pre-experiment rest)."""
    starts = []
    for c in inputs:
        if c in df:
            u = df[c].to_numpy()
            ch = np.flatnonzero(np.abs(u - u[0]) > tol)
            if ch.size:
                starts.append(df["t_s"].iloc[ch[0]])
    return float(min(starts)) if starts else float(df["t_s"].iloc[-1])


def remove_residual_offset(
    df: pd.DataFrame, channels, *, margin_s: float = 0.2, min_s: float = 0.5
) -> tuple[pd.DataFrame, dict[str, float]]:
    """Subtract each channel's mean over the rest before the experiment starts (report 2.2.1:
    "the last remaining minor bias observed before each experiment began")."""
    t_start = experiment_start(df)
    t = df["t_s"].to_numpy()
    rest = t < t_start - margin_s
    if (t[rest][-1] - t[0] if rest.any() else 0.0) < min_s:
        raise InputError(
            f"{df.attrs.get('source', 'recording')}: less than {min_s} s of rest before the "
            "first input change; cannot remove the pre-experiment offset (record a rest first, "
            "or set residual_offset: false)"
        )
    out = df.copy()
    offsets = {}
    for c in channels:
        if c in out:
            offsets[c] = float(out.loc[rest, c].mean())
            out[c] = out[c] - offsets[c]
    return out, offsets
