"""The remaining time to the SOC reserve from an estimate (issue 19, Build 5 and "It must show" 1).

At a constant current I [A] the pack loses SOC at 100 I / (3600 Q) %/s (coulomb counting, the
pack model's SOC equation), so the time until the SOC falls to the reserve R is

    t_rem = (SOC - R) / 100 * Q_est * 3600 / (I_m - b)          [s]   (0 once SOC <= R)

with Q_est = s_Q Q the estimator's capacity (the set capacity Q when it estimates none), I_m the
measured current the vehicle flies at (hover: the measured hover current) and b the estimator's
current-sensor bias (0 when it estimates none): the pack carries I_m - b.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from ..battery.parameters import BatteryParams
from .common import Estimate


def remaining_time_s(soc_pct: float, reserve_pct: float, capacity_ah: float,
                     current_a: float) -> float:  # fmt: skip
    """t_rem of the module docstring [s]; inf when the current does not discharge the pack, NaN
    for a non-finite SOC."""
    if not math.isfinite(soc_pct):
        return math.nan
    if soc_pct <= reserve_pct:
        return 0.0
    if not current_a > 0:
        return math.inf
    return (soc_pct - reserve_pct) / 100.0 * capacity_ah * 3600.0 / current_a


def _value(est, name: str) -> float:
    v = est[name] if isinstance(est, Mapping) else getattr(est, name)
    return float(v) if v is not None else math.nan


def estimated_capacity_ah(est: Estimate | Mapping, bp: BatteryParams) -> float:
    """Q_est: the set capacity scaled by the estimate's ``capacity_scale`` (when it has one)."""
    s = _value(est, "capacity_scale")
    return bp.capacity_ah * (s if math.isfinite(s) else 1.0)


def remaining_from_estimate(est: Estimate | Mapping, bp: BatteryParams,
                            measured_current_a: float, reserve_pct: float) -> float:  # fmt: skip
    """t_rem [s] of ``est`` (an :class:`Estimate` or a row of :func:`~.common.run`'s table) for
    pack ``bp`` (its set capacity) at the measured current ``measured_current_a`` [A], corrected
    by the estimated sensor bias."""
    bias = _value(est, "current_bias_a")
    bias = bias if math.isfinite(bias) else 0.0
    return remaining_time_s(_value(est, "soc_pct"), reserve_pct, estimated_capacity_ah(est, bp),
                            measured_current_a - bias)  # fmt: skip
