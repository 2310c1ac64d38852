"""A PX4-style battery estimator, written from PX4's documented algorithm (no PX4 code):

- PX4 docs, "Battery Estimation Tuning" (docs.px4.io, config/battery): the voltage-based estimate
  maps the load-compensated cell voltage linearly between V_EMPTY and V_CHARGED; with a capacity
  set, it is fused with current integration, "the emptier the battery gets, the more of the
  voltage based estimate gets fused in"; at start-up the voltage-based estimate sets the charge.
- PX4 pull request 23205 (online internal resistance estimation, PX4 v1.15): recursive least
  squares on V = V_oc - R I, theta = [V_oc, R], x = [1, -I], forgetting factor lambda = 0.95:

      e = V - theta' x,  g = P x / (lambda + x' P x),  theta += g e,  P = (P - g x' P) / lambda

  and the compensated (open-circuit) voltage V + R I feeds the voltage-based SOC.

How this module blends (our reading of the docs; the gain is ours): per sample of length dt,

    SOC_v = 100 clip(((V + R I) / n_s - V_EMPTY) / (V_CHARGED - V_EMPTY), 0, 1)
    SOC   = (1 - w) (SOC - 100 I dt / (3600 C)) + w SOC_v,   w = min(1, dt (1 - SOC_v/100) / T)

with T = ``blend_time_s`` (100 s): near full the coulomb count dominates, near empty the voltage
pulls harder. Defaults: V_EMPTY 3.6 V, V_CHARGED 4.05 V per cell (PX4's parameter defaults, the
docs' LiPo advice for V_CHARGED), C the set capacity. The RLS starts at the full-charge voltage and
the pack's nominal R0; its covariance P0 = diag(1 V^2, (10 mohm)^2).
"""

from __future__ import annotations

import math

import numpy as np

from ..battery.parameters import BatteryParams
from .common import Estimate, SampleClock

FORGETTING = 0.95


class Px4Estimator:
    """PX4's method for pack ``bp`` (module docstring). ``initial_soc_pct`` overrides the
    start-up voltage estimate (None: PX4's own rule)."""

    name = "px4"

    def __init__(self, bp: BatteryParams, *, initial_soc_pct: float | None = None,
                 v_empty_cell_v: float = 3.6, v_charged_cell_v: float = 4.05,
                 blend_time_s: float = 100.0, forgetting: float = FORGETTING):  # fmt: skip
        self.bp = bp
        self.v_empty, self.v_charged = v_empty_cell_v, v_charged_cell_v
        self.blend_time_s, self.lam = blend_time_s, forgetting
        self.initial_soc_pct = initial_soc_pct
        self.theta = np.array([v_charged_cell_v * bp.n_series, bp.r0_pack_ohm])
        self.P = np.diag([1.0, 0.01**2])
        self.clock = SampleClock()
        self.rejected = self.clock.rejected
        self.soc_pct: float | None = None
        self._t = self._held_a = 0.0
        self._last: Estimate | None = None

    def _rls(self, voltage_v: float, current_a: float) -> float:
        """One RLS step on V = V_oc - R I; returns the prediction error e [V]."""
        x = np.array([1.0, -current_a])
        e = voltage_v - float(self.theta @ x)
        g = self.P @ x / (self.lam + float(x @ self.P @ x))
        self.theta = self.theta + g * e
        self.P = (self.P - np.outer(g, x @ self.P)) / self.lam
        return e

    def voltage_soc_pct(self, voltage_v: float, current_a: float) -> float:
        """SOC_v: the load-compensated cell voltage mapped linearly to [0, 100] %."""
        r = max(float(self.theta[1]), 0.0)
        cell = (voltage_v + r * current_a) / self.bp.n_series
        return 100.0 * min(max((cell - self.v_empty) / (self.v_charged - self.v_empty), 0.0), 1.0)

    def update(self, t_s: float, voltage_v: float, current_a: float) -> Estimate:
        refused = self.clock.refuse(self._last, t_s, voltage_v, current_a)
        if refused is not None:
            return refused
        e = self._rls(voltage_v, current_a)
        soc_v = self.voltage_soc_pct(voltage_v, current_a)
        if self.soc_pct is None:
            self.soc_pct = soc_v if self.initial_soc_pct is None else float(self.initial_soc_pct)
        else:
            dt = t_s - self._t
            counted = self.soc_pct - 100.0 * self._held_a * dt / (3600.0 * self.bp.capacity_ah)
            w = min(1.0, dt * (1.0 - soc_v / 100.0) / self.blend_time_s)
            self.soc_pct = min(max((1.0 - w) * counted + w * soc_v, 0.0), 100.0)
        self._t, self._held_a = t_s, current_a
        self._last = self._estimate(t_s, e, voltage_v, current_a)
        return self._last

    def predict(self, t_s: float) -> Estimate:
        if self._last is None:
            return Estimate(t_s=t_s, soc_pct=math.nan, accepted=False, reason="no_sample")
        dt = max(t_s - self._t, 0.0)
        soc = self.soc_pct - 100.0 * self._held_a * dt / (3600.0 * self.bp.capacity_ah)
        return Estimate(t_s=t_s, soc_pct=max(soc, 0.0), r0_scale=self._last.r0_scale,
                        resting_voltage_v=self._last.resting_voltage_v)  # fmt: skip

    def _estimate(self, t_s, e, voltage_v, current_a) -> Estimate:
        r = float(self.theta[1])
        return Estimate(t_s=float(t_s), soc_pct=float(self.soc_pct), innovation_v=float(e),
                        r0_scale=r / self.bp.r0_pack_ohm if self.bp.r0_pack_ohm > 0 else math.nan,
                        resting_voltage_v=float(voltage_v + max(r, 0.0) * current_a))  # fmt: skip
