"""Seeded battery draws for the estimators: a pack unlike the one the estimator is told about,
flown through a flight-like current profile, measured by the power module (issue 19, "It must
show" 1: initial SOC error up to +-25 %, capacity +-15 %, R0 x0.7-2, current bias up to +-1 A).

The current profile (:func:`flight_current_profile`) is synthetic and labelled so: a rest before
take-off, then segments of 3-15 s at 0.6-1.6x the hover current (climbs, descents, manoeuvres)
with a 0.3 s first-order lag, plus a 1 A rms AR(1) fluctuation (gusts); the pack's response
is the one Thevenin model (:func:`energympc.battery.simulate_current_profile`), so this checks
the estimators' plumbing and tuning on their own model's data; the PyBaMM discharge of the tests is
the independent check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..battery import BatteryParams, simulate_current_profile
from .sensors import PowerModule, measure


def hover_current_a(params) -> float:
    """Hover current [A] of the vehicle ``params``: the throttle whose thrust (eq. 7) carries
    m g, through the bench current curve ``battery.current_a`` (at the bench voltage)."""
    th = params.data["thrust_n"]
    weight = params.mass_kg * params.gravity_mps2
    roots = np.roots([th["c2"], th["c1"], th["c0"] + weight])  # c2 d^2 + c1 d + c0 = -m g
    d = float(min(r.real for r in roots if abs(r.imag) < 1e-12 and r.real > 0))
    a = params.battery["current_a"]["a"]
    return float(sum(c * d**k for k, c in enumerate(a)))


def flight_current_profile(hover_a: float, duration_s: float, seed: int, *, rest_s: float = 10.0,
                           rest_a: float = 0.5, rate_hz: float = 50.0) -> tuple:  # fmt: skip
    """(t_s, current_a): ``rest_s`` at ``rest_a`` then ``duration_s`` of flight (module
    docstring), sampled at ``rate_hz``."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    t = np.arange(0.0, rest_s + duration_s, dt)
    level = np.full(t.size, hover_a)
    k = int(rest_s * rate_hz)
    while k < t.size:
        m = int(rng.uniform(3.0, 15.0) * rate_hz)
        level[k : k + m] = hover_a * rng.uniform(0.6, 1.6)
        k += m
    lag, ar = dt / (dt + 0.3), np.exp(-dt / 1.0)
    i = np.empty(t.size)
    x, g = hover_a, 0.0
    for j in range(t.size):
        x += lag * (level[j] - x)
        g = ar * g + np.sqrt(1 - ar * ar) * rng.normal()
        i[j] = x + 1.0 * g
    i[: int(rest_s * rate_hz)] = rest_a
    return t, np.maximum(i, 0.0)


@dataclass
class BatteryDraw:
    """One draw: the real pack (``truth_pack``), the pack the estimators are given (``nominal``),
    the estimators' initial SOC guess, the true trace and the measured samples."""

    seed: int
    nominal: BatteryParams
    truth_pack: BatteryParams
    initial_soc_guess_pct: float
    current_bias_a: float
    truth: pd.DataFrame
    samples: pd.DataFrame


def battery_draw(seed: int, nominal: BatteryParams, hover_a: float, *,
                 pm: PowerModule | None = None, soc_error_pct: float = 25.0,
                 capacity_error: float = 0.15, r0_range: tuple = (0.7, 2.0),
                 bias_a: float = 1.0, end_soc_pct: float = 12.0) -> BatteryDraw:  # fmt: skip
    """Draw ``seed``: true initial SOC in [85, 100] %, capacity x U(1 -+ capacity_error), R0 x
    U(r0_range), current-sensor bias U(-+bias_a); the flight lasts until the true SOC reaches
    ``end_soc_pct``. Measured by ``pm`` (its bias replaced by the drawn one)."""
    rng = np.random.default_rng(seed)
    soc0 = rng.uniform(85.0, 100.0)
    guess = float(np.clip(soc0 + rng.uniform(-soc_error_pct, soc_error_pct), 0.0, 100.0))
    cap = nominal.capacity_ah * rng.uniform(1 - capacity_error, 1 + capacity_error)
    scale = rng.uniform(*r0_range)
    bias = rng.uniform(-bias_a, bias_a)
    truth_pack = nominal.replace(capacity_ah=cap, r0_ohm=nominal.r0_ohm * scale,
                                 initial_soc_pct=soc0)  # fmt: skip
    duration = (soc0 - end_soc_pct) / 100.0 * cap * 3600.0 / hover_a
    t, i = flight_current_profile(hover_a, duration * 1.2, seed)
    truth = simulate_current_profile(truth_pack, t, i, soc0_pct=soc0)
    truth = truth[truth["soc_pct"] >= end_soc_pct].reset_index(drop=True)
    samples = measure(truth, (pm or PowerModule()).replace(current_bias_a=bias), seed=seed)
    return BatteryDraw(seed, nominal, truth_pack, guess, bias, truth, samples)
