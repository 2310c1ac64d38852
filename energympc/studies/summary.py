"""The summary of a Pareto study's runs (:mod:`energympc.studies.pareto`): the non-dominated
front, its knee, the hypervolume, the monotonicity of the sweep and the headline savings against
the tracking-only run (:mod:`.front`), and the runs as JSON points.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from . import front
from .measures import MEASURES
from .spec import StudySpec

ABOVE_HOVER_MIN = 0.005  # above-hover savings are reported when the baseline's is > 0.5 % of use


def brief(row: dict) -> dict:
    """The few fields of an anchor run the summary keeps."""
    keys = ("weight", "charge_mah", "charge_mah_above_hover", "tracking_rms_m", "reached",
            "failures", "ocp_track_mean", "ocp_energy_mean")  # fmt: skip
    return {k: row.get(k) for k in keys}


def summarise_front(df: pd.DataFrame, spec: StudySpec) -> dict:
    """Front, knee, hypervolume, monotonicity and headline savings of a sweep (adds columns
    ``pareto`` to ``df``)."""
    key = MEASURES[spec.measure]
    f1 = df["tracking_rms_m"].to_numpy(float)
    f2 = df[key].to_numpy(float)
    f2h = df[f"{key}_above_hover"].to_numpy(float)
    valid = df["reached"].to_numpy(bool)
    mask = front.non_dominated(f1, f2, valid)
    df["pareto"] = mask
    if spec.method == "weights":
        base = int(np.argmin(df["weight"].to_numpy()))  # w = 0: the tracking-only controller
    else:
        base = int(np.nonzero(df["eps"].isna().to_numpy())[0][0])  # no energy cap
    k = front.knee(f1, f2, mask)
    s5, i5 = front.saving_at(f1, f2, valid, base, 0.05)
    s10, i10 = front.saving_at(f1, f2, valid, base, 0.10)
    h5, _ = front.saving_at(f1, f2h, valid, base, 0.05)
    h10, _ = front.saving_at(f1, f2h, valid, base, 0.10)
    if not f2h[base] > ABOVE_HOVER_MIN * f2[base]:
        # the baseline hardly uses anything above hover (hover, yaw on the spot): a percentage
        # of a near-zero number says nothing
        h5 = h10 = None
    order = df["weight"].to_numpy() if spec.method == "weights" else np.arange(len(df))
    mono = front.monotone_violations(order, f1, f2)
    return {
        "manoeuvre": spec.manoeuvre,
        "method": spec.method,
        "measure": key,
        "n_points": int(len(df)),
        "n_reached": int(valid.sum()),
        "n_pareto": int(mask.sum()),
        "baseline_index": base,
        "knee_index": k,
        "knee": None if k is None else _point(df.iloc[k], key),
        "tracking_only": _point(df.iloc[base], key),
        "saving_pct_at_5pct_tracking": s5,
        "saving_pct_at_10pct_tracking": s10,
        "saving_pct_above_hover_at_5pct_tracking": h5,
        "saving_pct_above_hover_at_10pct_tracking": h10,
        "saving_point_5pct": None if i5 is None else _point(df.iloc[i5], key),
        "saving_point_10pct": None if i10 is None else _point(df.iloc[i10], key),
        "hypervolume": front.normalised_hypervolume(f1, f2h, mask, base),
        "monotonicity": mono,
        "hover_charge_mah": float(df["hover_charge_mah"].iloc[0]),
    }


def _point(r, key) -> dict:
    return {
        "weight": float(r["weight"]),
        "eps": None if r.get("eps") is None or pd.isna(r.get("eps")) else float(r["eps"]),
        key: float(r[key]),
        f"{key}_above_hover": float(r[f"{key}_above_hover"]),
        "tracking_rms_m": float(r["tracking_rms_m"]),
    }


def json_points(df: pd.DataFrame) -> list[dict]:
    cols = ["weight", "eps", "charge_mah", "soc_used_pct", "energy_wh", "charge_mah_above_hover",
            "energy_wh_above_hover", "peak_current_a", "min_cell_voltage_v", "tracking_rms_m",
            "attitude_rms_deg",
            "settling_time_s", "max_tilt_deg", "solve_ms_median", "solve_ms_p99", "failures",
            "reached", "pareto"]  # fmt: skip
    out = []
    for _, r in df.iterrows():
        d = {}
        for c in cols:
            v = r.get(c)
            if c in ("reached", "pareto"):
                d[c] = bool(v)
            elif c == "failures":
                d[c] = int(v)
            else:
                d[c] = None if v is None or pd.isna(v) else float(v)
        out.append(d)
    return out
