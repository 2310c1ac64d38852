"""An extended Kalman filter on the pack model: SOC, the RC voltages, the resistance scale and
the current-sensor bias from measured pack voltage and current (issue 19, Build 1).

The equations are those of :mod:`energympc.estimation.model` (the one Thevenin pack), at the
rate the samples arrive. For a sample (t_k, V_k, I_k):

    predict over dt = t_k - t_(k-1), current held at I_(k-1) (zero-order hold, as the pack's
    exact_step integrates it):
        x- = f(x, I_(k-1), dt)
        P- = F P F' + G G' var_I(dt) + Q(dt)
    correct with V_k:
        y = V_k - h(x-, I_k)                          innovation [V]
        S = H P- H' + R,  R = s_V^2 + q_V^2/12 + D^2 s_I^2
        K = P- H' / S;  x = x- + K y;  P = (1 - K H) P- (1 - K H)' + K R K'   (Joseph form)

and NIS = y^2 / S (about 1 on average when the noise model is right). Samples out of order,
repeated or non-finite are rejected by the rule of :mod:`energympc.estimation.common`.

Noise defaults (:class:`EkfNoise`) and why:

- ``voltage_noise_v`` 0.01 V, ``current_noise_a`` 0.3 A: the power module of the sensor model
  (:mod:`energympc.simulation.sensors`), ``voltage_resolution_v`` its ADC step (uniform
  quantisation error, variance q^2 / 12).
- ``current_change_a2_per_s`` 4 A^2/s: between two samples the true current is not the held one;
  a flight's current wanders by about 2 A in a second (manoeuvres at 10 Hz sampling), treated as
  a random walk of the held current; it is what lets a dropout widen the covariance.
- ``capacity_uncertainty`` 0.15: the capacity is the set one, the real pack may hold 15 % more or
  less (the test draws), so each coulomb step is uncertain by that fraction of itself.
- ``soc_walk_pct2_per_s`` 1e-4 %^2/s: a floor for what the model misses (OCV hysteresis,
  temperature), about 0.1 % of SOC drift over 100 s.
- ``rc_walk_v2_per_s`` 1e-8 V^2/s per cell; ``r0_scale_walk_per_s`` 1e-6 /s (R0 drifts with
  temperature over minutes); ``bias_walk_a2_per_s`` 1e-6 A^2/s (a Hall sensor's offset drifts
  slowly with temperature).
- Initial: SOC std 30 % (the start may be 25 % off), RC 5 mV per cell, s_R = 1 with std 0.6 (a
  pack between 0.7x and 2x nominal), bias 0 with std 1 A.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..battery.parameters import BatteryParams
from .common import Estimate, SampleClock
from .model import PackModel

#: the resistance scale is kept in this range (a scale <= 0 is not a pack)
R0_SCALE_RANGE = (0.05, 20.0)
CAPACITY_SCALE_RANGE = (0.2, 5.0)
#: at most this many relinearisations of the iterated correction (it stops when SOC settles)
ITERATIONS = 8


@dataclass(frozen=True)
class EkfNoise:
    """Process and measurement noise of :class:`BatteryEKF` (module docstring: values, why)."""

    voltage_noise_v: float = 0.01
    voltage_resolution_v: float = 0.0146
    current_noise_a: float = 0.3
    current_change_a2_per_s: float = 4.0
    capacity_uncertainty: float = 0.15
    soc_walk_pct2_per_s: float = 1e-4
    rc_walk_v2_per_s: float = 1e-8
    r0_scale_walk_per_s: float = 1e-6
    capacity_walk_per_s: float = 1e-8
    bias_walk_a2_per_s: float = 1e-6
    initial_soc_std_pct: float = 30.0
    initial_rc_std_v: float = 0.005
    initial_r0_scale_std: float = 0.6
    initial_bias_std_a: float = 1.0

    def measurement_var_v2(self, d_v_per_a: float) -> float:
        """R = s_V^2 + q_V^2 / 12 + (dh/dI)^2 s_I^2 [V^2]."""
        return (self.voltage_noise_v**2 + self.voltage_resolution_v**2 / 12.0
                + (d_v_per_a * self.current_noise_a) ** 2)  # fmt: skip


class BatteryEKF:
    """The filter of the module docstring for pack ``bp`` (its capacity is the set one).

    ``initial_soc_pct``: the start; None takes it from the first sample's voltage at the nominal
    resistance (the OCV inverted). ``noise``: :class:`EkfNoise`.
    """

    name = "ekf"

    def __init__(self, bp: BatteryParams, *, initial_soc_pct: float | None = None,
                 noise: EkfNoise = EkfNoise()):  # fmt: skip
        self.model = PackModel(bp)
        self.noise = noise
        self.initial_soc_pct = initial_soc_pct
        self.clock = SampleClock()
        self.rejected = self.clock.rejected
        self.x: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self._held_a = 0.0
        self._last: Estimate | None = None

    # the filter ----------------------------------------------------------------------------
    def _start(self, voltage_v: float, current_a: float) -> None:
        m, n = self.model, self.noise
        soc0 = self.initial_soc_pct
        if soc0 is None:
            soc0 = m.soc_at_rest_pct(voltage_v + m.bp.r0_pack_ohm * current_a)
        self.x = np.array([float(np.clip(soc0, 0.0, 100.0)), *([0.0] * m.n_rc), 1.0, 1.0, 0.0])
        self.P = np.diag([n.initial_soc_std_pct**2, *([n.initial_rc_std_v**2] * m.n_rc),
                          n.initial_r0_scale_std**2, n.capacity_uncertainty**2,
                          n.initial_bias_std_a**2])  # fmt: skip

    def _propagate(self, dt_s: float):
        """(x-, P-) after ``dt_s`` under the held current (module docstring)."""
        m, n = self.model, self.noise
        f, F, G = m.step(self.x, self._held_a, dt_s)
        var_i = n.current_noise_a**2 + n.current_change_a2_per_s * dt_s
        q = [n.soc_walk_pct2_per_s * dt_s, *([n.rc_walk_v2_per_s * dt_s] * m.n_rc),
             n.r0_scale_walk_per_s * dt_s, n.capacity_walk_per_s * dt_s,
             n.bias_walk_a2_per_s * dt_s]  # fmt: skip
        P = F @ self.P @ F.T + np.outer(G, G) * var_i + np.diag(q)
        return f, P

    def _bound(self) -> None:
        self.x[0] = min(max(self.x[0], 0.0), 100.0)
        k = self.model.n_rc + 1
        self.x[k] = min(max(self.x[k], R0_SCALE_RANGE[0]), R0_SCALE_RANGE[1])
        self.x[k + 1] = min(max(self.x[k + 1], CAPACITY_SCALE_RANGE[0]), CAPACITY_SCALE_RANGE[1])

    def update(self, t_s: float, voltage_v: float, current_a: float) -> Estimate:
        """Predict to ``t_s``, correct with the measured voltage [V] and current [A]."""
        refused = self.clock.refuse(self._last, t_s, voltage_v, current_a)
        if refused is not None:
            return refused
        if self.x is None:
            self._start(voltage_v, current_a)
            self._t = t_s
        x, P = self._propagate(t_s - self._t)
        h, H, D = self.model.measure(x, current_a)
        R = self.noise.measurement_var_v2(D)
        y, S = voltage_v - h, float(H @ P @ H) + R
        self.x, K, H = self._correct(x, P, voltage_v, current_a, R)
        A = np.eye(x.size) - np.outer(K, H)
        self.P = A @ P @ A.T + np.outer(K, K) * R
        self.P = 0.5 * (self.P + self.P.T)
        self._bound()
        self._t, self._held_a = t_s, current_a
        self._last = self._estimate(t_s, y, S)
        return self._last

    def _correct(self, x, P, voltage_v: float, current_a: float, R: float):
        """The iterated EKF's correction: Gauss-Newton on the measurement, relinearised at each
        iterate x_j (x_(j+1) = x- + K_j (V - h(x_j) - H_j (x- - x_j))), so that a start far
        off on the curved OCV (a guess 25 % away) is not followed linearly. Returns (x, K, H)."""
        xj = x
        for _ in range(ITERATIONS):
            h, H, _ = self.model.measure(xj, current_a)
            K = P @ H / (float(H @ P @ H) + R)
            x_new = x + K * (voltage_v - h - H @ (x - xj))
            x_new[0] = min(max(x_new[0], 0.0), 100.0)
            done = abs(x_new[0] - xj[0]) < 1e-4
            xj = x_new
            if done:
                break
        return xj, K, H

    def predict(self, t_s: float) -> Estimate:
        """The state at ``t_s`` under the held current, without a measurement."""
        if self.x is None:
            return Estimate(t_s=t_s, soc_pct=math.nan, accepted=False, reason="no_sample")
        x, P = self._propagate(max(t_s - self._t, 0.0))
        saved = self.x, self.P
        self.x, self.P = x, P
        try:
            return self._estimate(t_s, math.nan, math.nan)
        finally:
            self.x, self.P = saved

    def _estimate(self, t_s: float, y: float, S: float) -> Estimate:
        x, P, k = self.x, self.P, self.model.n_rc
        b = self.model.bp
        # E = n_s (OCV(SOC) - sum V_RC): the pack voltage behind R0
        rest = self.model.ocv_pack_v(x[0]) - b.n_series * float(np.sum(x[1 : 1 + k]))
        return Estimate(
            t_s=float(t_s), soc_pct=float(x[0]), soc_std_pct=float(math.sqrt(max(P[0, 0], 0.0))),
            v_rc_v=tuple(float(v) for v in x[1 : 1 + k]), r0_scale=float(x[1 + k]),
            capacity_scale=float(x[2 + k]), current_bias_a=float(x[3 + k]), innovation_v=float(y),
            innovation_std_v=math.sqrt(S) if S == S else math.nan,
            nis=float(y * y / S) if S == S else math.nan,
            resting_voltage_v=rest, covariance=P.copy(),
        )  # fmt: skip
