"""Step detection and plateau averaging (report 2.2.2-2.2.4: steps of 0.1 every 3 s; the mean
of the settled part of each step is one data point of the fit)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Segment:
    """A span [t0, t1) during which the input vector is constant at ``level``."""

    t0: float
    t1: float
    level: tuple[float, ...]


def changes(t: np.ndarray, u: np.ndarray, tol: float = 1e-6) -> list[tuple[float, float, float]]:
    """Instants where the input changes: (t_change, value_before, value_after); t_change is the
    timestamp of the first sample holding the new value."""
    u = np.asarray(u, float)
    idx = np.flatnonzero(np.abs(np.diff(u)) > tol) + 1
    return [(float(t[i]), float(u[i - 1]), float(u[i])) for i in idx]


def segments(t: np.ndarray, inputs: np.ndarray, tol: float = 1e-6) -> list[Segment]:
    """Split a (n, k) input history into constant segments."""
    inputs = np.atleast_2d(np.asarray(inputs, float).T).T
    if inputs.shape[0] != len(t):
        inputs = inputs.T
    jump = np.any(np.abs(np.diff(inputs, axis=0)) > tol, axis=1)
    bounds = np.concatenate([[0], np.flatnonzero(jump) + 1, [len(t)]])
    out = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        t1 = float(t[b]) if b < len(t) else float(t[-1])
        out.append(Segment(float(t[a]), t1, tuple(float(v) for v in inputs[a])))
    return out


@dataclass(frozen=True)
class Plateau:
    t0: float  # start of the averaged window [s]
    t1: float  # end of the averaged window [s]
    level: tuple[float, ...]  # input vector during the step
    mean: dict  # channel -> mean over the window
    std: dict  # channel -> standard deviation over the window
    n: int  # samples averaged


def plateaus(
    df,
    input_names,
    channels,
    *,
    settle_s: float = 1.0,
    tail_s: float = 0.1,
    min_samples: int = 20,
    t_from: float | None = None,
) -> list[Plateau]:
    """Average ``channels`` over the settled part of each constant-input segment: skip
    ``settle_s`` after the step (transient, delay) and ``tail_s`` before the next one."""
    t = df["t_s"].to_numpy()
    u = df[list(input_names)].to_numpy()
    out = []
    for seg in segments(t, u):
        a, b = seg.t0 + settle_s, seg.t1 - tail_s
        if t_from is not None and seg.t0 < t_from:
            continue
        mask = (t >= a) & (t < b)
        if mask.sum() < min_samples:
            continue
        sub = df.loc[mask, list(channels)]
        out.append(
            Plateau(
                a,
                b,
                seg.level,
                {c: float(sub[c].mean()) for c in channels},
                {c: float(sub[c].std(ddof=1)) for c in channels},
                int(mask.sum()),
            )
        )
    return out
