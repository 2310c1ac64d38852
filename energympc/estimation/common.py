"""What every battery estimator shares: the result record of one sample (:class:`Estimate`), the
interface (:class:`BatteryEstimator`), the rule for the order of samples (:class:`SampleClock`)
and :func:`run`, which feeds a table of measured samples through an estimator.

Sample order. Samples arrive in the order the link delivers them, which is not always the order
they were taken (a latency that varies by more than the sample period reorders them). An
estimator is a causal filter: it has already moved its state to the newest sample's time, so a
sample older than that cannot be used without keeping and replaying a history. The rule here:
a sample whose time stamp is older than the last accepted one is rejected with reason
``"out_of_order"``, one with the same time stamp as ``"duplicate"``, one with a non-finite value
as ``"non_finite"``; each reason is counted (``rejected``), the state is not touched, and the
returned :class:`Estimate` says ``accepted=False`` with the reason. A gap (dropout) is no special
case: the next sample's prediction spans the whole gap.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass, replace
from typing import Protocol, runtime_checkable

import numpy as np
import pandas as pd

from ..errors import InputError


@dataclass(frozen=True)
class Estimate:
    """The estimator's state after one sample (or one prediction).

    ``t_s`` [s] time of the state; ``soc_pct`` [%] and its standard deviation ``soc_std_pct``
    (NaN when the estimator has none); ``v_rc_v`` per-cell RC voltages [V] (empty when not
    estimated); ``r0_scale`` estimated series resistance / the pack's nominal R0 [-];
    ``capacity_scale`` [-] estimated capacity / the set one (NaN when not estimated);
    ``current_bias_a`` [A] the current sensor's estimated offset (measured = true + bias);
    ``innovation_v`` [V] measured minus predicted terminal voltage and ``innovation_std_v`` [V]
    its predicted standard deviation; ``nis`` the normalised innovation squared
    (innovation^2 / its variance); ``accepted`` / ``reason`` (see the module docstring);
    ``covariance`` the state covariance (EKF only) in the state order of
    :mod:`energympc.estimation.model`; ``resting_voltage_v`` [V] the load-compensated pack
    voltage (OCV estimate)."""

    t_s: float
    soc_pct: float
    soc_std_pct: float = math.nan
    v_rc_v: tuple = ()
    r0_scale: float = math.nan
    capacity_scale: float = math.nan
    current_bias_a: float = 0.0
    innovation_v: float = math.nan
    innovation_std_v: float = math.nan
    nis: float = math.nan
    accepted: bool = True
    reason: str = ""
    resting_voltage_v: float = math.nan
    covariance: np.ndarray | None = None

    def rejected(self, t_s: float, reason: str) -> Estimate:
        """This estimate, unchanged, as the answer to a rejected sample at ``t_s``."""
        return replace(self, t_s=t_s, accepted=False, reason=reason, innovation_v=math.nan,
                       innovation_std_v=math.nan, nis=math.nan)  # fmt: skip

    def row(self) -> dict:
        """A flat dict (no covariance; one ``v_rc<i>_v`` column per RC pair)."""
        d = asdict(self)
        d.pop("covariance")
        for i, v in enumerate(d.pop("v_rc_v"), start=1):
            d[f"v_rc{i}_v"] = v
        return d


@runtime_checkable
class BatteryEstimator(Protocol):
    """An estimator of the pack's state from measured pack voltage and current (the three of
    this package are interchangeable through this interface)."""

    name: str
    rejected: Counter

    def update(self, t_s: float, voltage_v: float, current_a: float) -> Estimate:
        """Take one measured sample (time stamp [s], pack voltage [V], current [A], positive on
        discharge): predict to ``t_s``, correct, and report."""
        ...

    def predict(self, t_s: float) -> Estimate:
        """The state at ``t_s`` (no earlier than the last sample) under the last measured
        current, without a measurement (the estimator's own state is not advanced)."""
        ...


class SampleClock:
    """The sample-order rule of the module docstring: ``check`` returns the reason a sample is
    rejected ("" when it is taken) and counts it in ``rejected``; ``last_t_s`` is the time of
    the last accepted sample (None before the first)."""

    def __init__(self):
        self.last_t_s: float | None = None
        self.rejected: Counter = Counter()

    def check(self, t_s: float, voltage_v: float, current_a: float) -> str:
        reason = ""
        if not all(math.isfinite(v) for v in (t_s, voltage_v, current_a)):
            reason = "non_finite"
        elif self.last_t_s is not None and t_s < self.last_t_s:
            reason = "out_of_order"
        elif self.last_t_s is not None and t_s == self.last_t_s:
            reason = "duplicate"
        if reason:
            self.rejected[reason] += 1
        else:
            self.last_t_s = float(t_s)
        return reason

    def refuse(self, last: Estimate | None, t_s: float, voltage_v: float,
               current_a: float) -> Estimate | None:  # fmt: skip
        """None when the sample is taken; else what an estimator returns for a rejected one:
        its last estimate, marked (an empty one before the first)."""
        reason = self.check(t_s, voltage_v, current_a)
        if not reason:
            return None
        if last is None:
            return Estimate(t_s=t_s, soc_pct=math.nan, accepted=False, reason=reason)
        return last.rejected(t_s, reason)


def run(estimator: BatteryEstimator, samples: pd.DataFrame) -> pd.DataFrame:
    """Feed ``samples`` (columns ``t_s`` [s], ``voltage_v`` [V], ``current_a`` [A], in arrival
    order) through ``estimator``: one row per sample (:meth:`Estimate.row`)."""
    missing = {"t_s", "voltage_v", "current_a"} - set(samples.columns)
    if missing:
        raise InputError(f"battery samples: missing column(s) {sorted(missing)}; expected "
                         "t_s [s], voltage_v [V], current_a [A]")  # fmt: skip
    t = samples["t_s"].to_numpy(float)
    v = samples["voltage_v"].to_numpy(float)
    i = samples["current_a"].to_numpy(float)
    rows = [
        estimator.update(float(a), float(b), float(c)).row()
        for a, b, c in zip(t, v, i, strict=True)
    ]
    return pd.DataFrame(rows)
