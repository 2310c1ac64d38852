"""Warm start of the NMPC's Python solver paths (the converged embedded SQP and IPOPT): the
previous plan shifted in time, and the input active set and multipliers moved with it. The
embedded RTI does the same in C (``shift_plan`` and ``shift_active`` of
``energympc/solvers/rti.c``); ``tests/test_warm_start.py`` holds the two to 1e-12."""

from __future__ import annotations

import numpy as np

from ..vehicle import model as M


def shift_plan(ocp, w_prev: np.ndarray, t_prev: float, t: float, h: float) -> np.ndarray:
    """The plan ``w_prev`` of time ``t_prev`` moved to start at ``t``: node k of the new plan is at
    t + k h = t_prev + (s + k) h, s = (t - t_prev) / h; states interpolated linearly between the
    old nodes (clamped to its end), quaternion renormalised; inputs held (zero-order)."""
    X, U = ocp.unpack(w_prev)
    N = ocp.N
    pos = np.clip((t - t_prev) / h + np.arange(N + 1), 0.0, N)
    i0 = np.minimum(pos.astype(int), N - 1)
    f = (pos - i0)[:, None]
    Xs = X[i0] * (1.0 - f) + X[i0 + 1] * f
    Xs[:, M.IQ] /= np.linalg.norm(Xs[:, M.IQ], axis=1, keepdims=True)
    # 1e-9: a time a rounding below a node still holds that node's input, as in C
    Us = U[np.minimum((pos[:-1] + 1e-9).astype(int), N - 1)]
    return ocp.pack_w(Xs, Us)


def shift_active(act: np.ndarray, lam: np.ndarray, t_prev: float, t: float, h: float,
                 shift_duals) -> None:  # fmt: skip
    """Move the input active set ``act`` (N * NU) in place by round((t - t_prev) / h) nodes
    (half to even; the tail repeats the last stage's active set) and the QP's row multipliers
    ``lam`` with ``shift_duals(lam, s)`` (the C's own, ``emsqp_shift_duals``: the rows' layout
    is written once, in riccati.c)."""
    N = act.size // M.NU
    s = int(round((t - t_prev) / h))
    if s <= 0:
        return
    s = min(s, N)
    a = act.reshape(N, M.NU)
    a[:-s] = a[s:].copy()
    a[-s:] = a[-s - 1] if s < N else 0
    shift_duals(lam, s)
