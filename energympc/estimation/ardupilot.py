"""An ArduPilot-style battery estimator, written from ArduPilot's documented behaviour (no
ArduPilot code): a filtered estimate of the pack resistance, the sag-compensated ("resting")
voltage it gives (ArduPilot's BATT_FS_VOLTSRC = 1 failsafe source), and the remaining charge by
coulomb counting against the set capacity (BATT_CAPACITY); the voltage never corrects the SOC.

Our formulation, per sample (t, V, I), dt since the previous one:

    low-pass V_f, I_f with time constant ``filter_time_s`` (0.5 s): a = dt / (dt + tau)
    a step in current, dI = I - I_f with |dI| >= ``min_step_a``, gives a resistance sample
        r = -(V - V_f) / dI   (kept when r > 0), blended R += b (r - R), b = min(1, k |dI| / I_max)
    with k = ``gain`` (0.1) and I_max the largest current seen: a big step counts more
    R is bounded by the drop from the least-loaded point seen, (V_ref - V) / (I - I_ref)
    V_rest = V + R I
    SOC = SOC_0 - 100 sum(I dt) / (3600 C)

ArduPilot starts from a full pack unless told otherwise: SOC_0 = ``initial_soc_pct`` (100 %).
"""

from __future__ import annotations

import math

from ..battery.parameters import BatteryParams
from .common import Estimate, SampleClock


class ArduPilotEstimator:
    """ArduPilot's method for pack ``bp`` (module docstring); R starts at the pack's R0."""

    name = "ardupilot"

    def __init__(self, bp: BatteryParams, *, initial_soc_pct: float | None = None,
                 filter_time_s: float = 0.5, gain: float = 0.1,
                 min_step_a: float = 0.5):  # fmt: skip
        self.bp = bp
        self.soc0 = 100.0 if initial_soc_pct is None else float(initial_soc_pct)
        self.tau, self.gain, self.min_step_a = filter_time_s, gain, min_step_a
        self.r_ohm = bp.r0_pack_ohm
        self.clock = SampleClock()
        self.rejected = self.clock.rejected
        self.consumed_ah = 0.0
        self._filt: tuple | None = None  # (V_f, I_f)
        self._ref: tuple | None = None  # (V_ref, I_ref): the highest voltage seen
        self._i_max = 0.0
        self._t = self._held_a = 0.0
        self._last: Estimate | None = None

    def _resistance(self, dt: float, voltage_v: float, current_a: float) -> float:
        """Update R from this sample; returns the innovation V - (V_rest,f - R I) [V]."""
        self._i_max = max(self._i_max, abs(current_a))
        if self._ref is None or voltage_v > self._ref[0]:
            self._ref = (voltage_v, current_a)
        if self._filt is None:
            self._filt = (voltage_v, current_a)
            return 0.0
        v_f, i_f = self._filt
        innovation = voltage_v - (v_f + self.r_ohm * i_f - self.r_ohm * current_a)
        d_i = current_a - i_f
        if abs(d_i) >= self.min_step_a and self._i_max > 0:
            r = -(voltage_v - v_f) / d_i
            if r > 0:
                self.r_ohm += min(1.0, self.gain * abs(d_i) / self._i_max) * (r - self.r_ohm)
        v_ref, i_ref = self._ref
        if v_ref > voltage_v and current_a > i_ref:
            self.r_ohm = min(self.r_ohm, (v_ref - voltage_v) / (current_a - i_ref))
        a = dt / (dt + self.tau)
        self._filt = (v_f + a * (voltage_v - v_f), i_f + a * (current_a - i_f))
        return innovation

    def update(self, t_s: float, voltage_v: float, current_a: float) -> Estimate:
        refused = self.clock.refuse(self._last, t_s, voltage_v, current_a)
        if refused is not None:
            return refused
        dt = t_s - self._t if self._last is not None else 0.0
        self.consumed_ah += self._held_a * dt / 3600.0
        e = self._resistance(dt, voltage_v, current_a)
        self._t, self._held_a = t_s, current_a
        self._last = self._estimate(t_s, self.soc_at(0.0), e, voltage_v + self.r_ohm * current_a)
        return self._last

    def soc_at(self, dt_s: float) -> float:
        """Coulomb-counted SOC [%] ``dt_s`` after the last sample (current held)."""
        q = self.consumed_ah + self._held_a * dt_s / 3600.0
        return max(self.soc0 - 100.0 * q / self.bp.capacity_ah, 0.0)

    def predict(self, t_s: float) -> Estimate:
        if self._last is None:
            return Estimate(t_s=t_s, soc_pct=math.nan, accepted=False, reason="no_sample")
        return self._estimate(t_s, self.soc_at(max(t_s - self._t, 0.0)), math.nan,
                              self._last.resting_voltage_v)  # fmt: skip

    def _estimate(self, t_s, soc, e, rest) -> Estimate:
        r0 = self.bp.r0_pack_ohm
        return Estimate(t_s=float(t_s), soc_pct=float(soc), innovation_v=float(e),
                        r0_scale=self.r_ohm / r0 if r0 > 0 else math.nan,
                        resting_voltage_v=float(rest))  # fmt: skip
