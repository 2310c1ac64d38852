"""Input-to-response delay (report 2.2.7: about 28 ms from a throttle decrease to the thrust drop).

Each input step is fitted with a first-order-plus-dead-time response

    y(t) = y0                                      t < t_k + theta
    y(t) = y0 + A (1 - exp(-(t - t_k - theta)/tau)) t >= t_k + theta

so that the dead time theta (the "first observable reaction") is separated from the propeller
spin-up lag tau, which a threshold crossing would mix in. The delay is the median over steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from ..errors import InputError


@dataclass
class DelayFit:
    delay_s: float
    ci95: tuple[float, float]
    tau_s: float
    per_step: list[dict]

    def as_dict(self) -> dict:
        return {
            "delay_s": self.delay_s,
            "ci95": list(self.ci95),
            "lag_tau_s": self.tau_s,
            "steps": self.per_step,
        }


def _fopdt(params, tt):
    y0, amp, theta, tau = params
    s = np.clip(tt - theta, 0.0, None)
    return y0 + amp * (1.0 - np.exp(-s / tau))


def fit_step(t, y, t_step, *, before_s=0.3, after_s=0.6):
    """FOPDT fit of one step at ``t_step``; returns (theta, tau, amplitude, rmse)."""
    win = (t >= t_step - before_s) & (t <= t_step + after_s)
    tt, yy = t[win] - t_step, y[win]
    y0 = float(np.mean(yy[tt < 0])) if np.any(tt < 0) else float(yy[0])
    amp = float(np.mean(yy[tt > after_s - 0.15])) - y0
    best = None
    for theta0 in (0.005, 0.02, 0.04, 0.08):  # several starts: the kink makes it multimodal
        r = least_squares(
            lambda p: _fopdt(p, tt) - yy,
            [y0, amp, theta0, 0.05],
            bounds=([-np.inf, -np.inf, 0.0, 1e-3], [np.inf, np.inf, 0.3, 1.0]),
            x_scale=[abs(amp) + 1e-9, abs(amp) + 1e-9, 0.01, 0.01],
        )
        if best is None or r.cost < best.cost:
            best = r
    rmse = float(np.sqrt(2 * best.cost / len(tt)))
    return float(best.x[2]), float(best.x[3]), float(best.x[1]), rmse


def estimate_delay(
    t, y, step_changes, *, direction: str = "down", min_change: float = 0.05, src="delay"
) -> DelayFit:
    """Median dead time over the input steps ``step_changes`` = [(t, before, after), ...].

    ``direction`` 'down' uses the decreases only (as the report did), 'up' increases, 'both' all.
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    rows = []
    for tk, u0, u1 in step_changes:
        du = u1 - u0
        wrong_way = (direction == "down" and du > 0) or (direction == "up" and du < 0)
        if abs(du) < min_change or wrong_way:
            continue
        if tk - 0.3 < t[0] or tk + 0.6 > t[-1]:
            continue
        theta, tau, amp, rmse = fit_step(t, y, tk)
        rows.append(
            {"t_s": tk, "from": u0, "to": u1, "delay_s": theta, "tau_s": tau, "amplitude": amp}
        )
    if len(rows) < 2:
        raise InputError(
            f"{src}: {len(rows)} usable {direction} steps for the delay (need at least 2 steps "
            f"of at least {min_change} with 0.3 s before and 0.6 s after)"
        )
    d = np.array([r["delay_s"] for r in rows])
    med = float(np.median(d))
    # 95% interval of the median by bootstrap over steps (few steps, no normality assumption)
    rng = np.random.default_rng(0)
    boot = np.median(rng.choice(d, size=(2000, len(d)), replace=True), axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    tau = float(np.median([r["tau_s"] for r in rows]))
    return DelayFit(med, (float(lo), float(hi)), tau, rows)
