"""Two-objective front analysis (both minimised): non-dominated filter, knee, hypervolume, savings.

Objective 1 is tracking error (RMS position error [m]), objective 2 battery use (any measure).
"""

from __future__ import annotations

import numpy as np


def non_dominated(f1, f2, valid=None) -> np.ndarray:
    """Mask of points no other valid point dominates (<= in both, < in one); invalid -> False."""
    f1, f2 = np.asarray(f1, float), np.asarray(f2, float)
    ok = np.isfinite(f1) & np.isfinite(f2)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    out = np.zeros(f1.size, bool)
    idx = np.nonzero(ok)[0]
    for i in idx:
        dom = (f1[idx] <= f1[i]) & (f2[idx] <= f2[i]) & ((f1[idx] < f1[i]) | (f2[idx] < f2[i]))
        out[i] = not dom.any()
    return out


def knee(f1, f2, mask) -> int | None:
    """Index of the knee of the front ``mask``: the point farthest from the line through the two
    extreme points, in coordinates normalised by the front's ranges (None below 3 points)."""
    f1, f2 = np.asarray(f1, float), np.asarray(f2, float)
    idx = np.nonzero(np.asarray(mask, bool))[0]
    if idx.size < 3:
        return None
    a, b = f1[idx], f2[idx]
    ra, rb = np.ptp(a), np.ptp(b)
    if ra <= 0 or rb <= 0:
        return None
    a, b = (a - a.min()) / ra, (b - b.min()) / rb
    i_lo, i_hi = int(np.argmin(a)), int(np.argmax(a))  # best tracking, best battery
    p, q = np.array([a[i_lo], b[i_lo]]), np.array([a[i_hi], b[i_hi]])
    d = q - p
    dist = np.abs(d[0] * (b - p[1]) - d[1] * (a - p[0])) / np.hypot(*d)
    return int(idx[int(np.argmax(dist))])


def hypervolume(f1, f2, mask, ref: tuple[float, float]) -> float:
    """Area dominated by the front ``mask`` and bounded by the reference point ``ref``."""
    f1, f2 = np.asarray(f1, float), np.asarray(f2, float)
    idx = np.nonzero(np.asarray(mask, bool))[0]
    pts = sorted((f1[i], f2[i]) for i in idx if f1[i] < ref[0] and f2[i] < ref[1])
    area, prev2 = 0.0, ref[1]
    for a, b in pts:  # sorted by f1 ascending: f2 descends along a front
        if b < prev2:
            area += (ref[0] - a) * (prev2 - b)
            prev2 = b
    return float(area)


def normalised_hypervolume(f1, f2, mask, base: int) -> float:
    """Hypervolume in coordinates scaled by the ``base`` point (tracking-only): f / f_base, with
    reference point (2, 1): tracking up to twice the baseline's, battery up to the baseline's."""
    f1, f2 = np.asarray(f1, float), np.asarray(f2, float)
    if not (f1[base] > 0 and f2[base] > 0):
        return float("nan")
    return hypervolume(f1 / f1[base], f2 / f2[base], mask, (2.0, 1.0))


def saving_at(f1, f2, valid, base: int, tracking_increase: float) -> tuple[float, int | None]:
    """Largest battery saving [%] vs point ``base`` among valid points whose tracking error is at
    most ``(1 + tracking_increase)`` times the base's; (0, base) if none saves anything."""
    f1, f2 = np.asarray(f1, float), np.asarray(f2, float)
    ok = np.asarray(valid, bool) & np.isfinite(f1) & np.isfinite(f2)
    ok &= f1 <= (1.0 + tracking_increase) * f1[base]
    if not ok.any() or not (f2[base] > 0):
        return 0.0, None
    i = int(np.argmin(np.where(ok, f2, np.inf)))
    saving = 100.0 * (f2[base] - f2[i]) / f2[base]
    return (float(saving), i) if saving > 0 else (0.0, base)


def monotone_violations(weights, f1, f2, rel_tol: float = 0.005) -> dict:
    """Check of issue 5 item 1 along increasing weight: battery use never grows and tracking
    never improves, each beyond ``rel_tol`` (relative). Returns counts and the worst excesses."""
    order = np.argsort(np.asarray(weights, float))
    a, b = np.asarray(f1, float)[order], np.asarray(f2, float)[order]
    # compare with the running extreme, so that a slow drift is caught too, not only steps
    best_b = np.minimum.accumulate(b)
    worst_a = np.maximum.accumulate(a)
    more_battery = (b[1:] - best_b[:-1]) / np.abs(best_b[:-1])
    better_tracking = (worst_a[:-1] - a[1:]) / np.abs(worst_a[:-1])
    return {
        "battery_increases": int(np.sum(more_battery > rel_tol)),
        "tracking_improvements": int(np.sum(better_tracking > rel_tol)),
        "worst_battery_increase_pct": float(100 * max(0.0, np.max(more_battery, initial=0.0))),
        "worst_tracking_improvement_pct": float(
            100 * max(0.0, np.max(better_tracking, initial=0.0))
        ),
    }
