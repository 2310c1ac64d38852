"""An extended Kalman filter on the pack model: SOC, the RC voltages, the resistance scale, the
capacity scale, the current-sensor bias and the pack current from measured pack voltage and
current (issue 19, Build 1).

The equations are those of :mod:`energympc.estimation.model` (the one Thevenin pack), at the
rate the samples arrive. For a sample (t_k, V_k, I_m,k):

    predict over dt = t_k - t_(k-1), the pack current held at the state's (zero-order hold, as
    the pack's exact_step integrates it) while it walks with rate q [A^2/s]:
        x- = f(x, dt);   P- = F P F' + Q_slow dt + q dt U
        U = g g'/3 + (g e' + e g')/2 + e e'   (g = df/dI without the I row, e picks I: the mean
                                               of a walk over dt has 1/3 of its end's variance)
    correct with I_m,k = I + b (linear), then with V_k (second order in h: the OCV's curvature
    and the product s_R I):
        y = V_k - h(x-) - tr(H_xx P-)/2                         innovation [V]
        S = H P- H' + R_V + tr(H_xx P- H_xx P-)/2,  R_V = s_V^2 + q_V^2/12
        K = P- H' / S;  x = x- + K y;  P = (1 - K H) P- (1 - K H)' + K S_R K'   (Joseph form)

and NIS = y^2 / S (about 1 on average when the noise model is right). The correction is
iterated (Gauss-Newton, relinearised at each iterate) while SOC is uncertain by more than 5 %
or the innovation is beyond 3 sigma (a guess 25 % off, a take-off with a resistance far off).
Samples out of order, repeated or non-finite are rejected by the rule of
:mod:`energympc.estimation.common`.

What is observable, and the three choices that follow from it:

- The pack current is a state (not the measured input): a filter that puts the noisy reading
  into h regresses V on the sensor's noise, which the pack never saw, and pulls s_R to 0.
- Its walk rate q is learnt from the current innovations (covariance matching over
  ``current_walk_time_s``): near 0 at rest, where the readings' scatter is noise to be averaged,
  large at a manoeuvre; a reading beyond 3 sigma is taken as a step of the current at once (not
  of the bias).
- s_R is learnt only from current changes: while the measured current has varied by less than
  EXCITATION_A rms over EXCITATION_TIME_S it is a consider state (Schmidt: its gain is 0, its
  covariance is kept and carried by the Joseph form, which holds for any gain).
- Capacity and bias act on SOC together, through (I_m - b) / (s_Q Q): over a flight they are
  told apart only by the OCV's shape and the current's variation, so the filter keeps them with
  a near -1 correlation; what is well determined is the drift at the flown current.

Noise defaults (:class:`EkfNoise`) and why:

- ``voltage_noise_v`` 0.01 V, ``current_noise_a`` 0.3 A: the power module of the sensor model
  (:mod:`energympc.simulation.sensors`), ``voltage_resolution_v`` and ``current_resolution_a``
  its ADC steps (uniform quantisation error, variance q^2 / 12).
- ``current_walk_time_s`` 3 s, ``current_walk_min_a2_per_s`` 0.01 A^2/s: the covariance-matching
  window (30 samples at 10 Hz) and the floor of the learnt walk; it is what lets a dropout widen
  the covariance.
- ``capacity_uncertainty`` 0.15 and ``initial_bias_std_a`` 1 A: the set capacity may be 15 % off,
  the sensor's offset up to 1 A (the stated tolerances taken as one sigma).
- ``soc_walk_pct2_per_s`` 1e-5 %^2/s: a floor for what the model misses (OCV hysteresis,
  temperature), 0.05 % of SOC over 300 s; ``rc_walk_v2_per_s`` 1e-9 V^2/s per cell (0.5 mV over
  300 s); ``r0_scale_walk_per_s`` 1e-7 /s and ``bias_walk_a2_per_s`` 1e-7 A^2/s (R0 and a Hall
  sensor's offset drift with temperature over minutes); the capacity does not walk in a flight.
- Initial: SOC std 30 % (the start may be 25 % off); V_RC,i = 0 (a rested pack) with std 1 mV
  plus I_0 R_i / 2 (a log that starts under load); s_R = 1 with std 0.6 (a pack between 0.7x and
  2x nominal); bias 0; the current from the first reading.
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
#: ... and it stops when an iteration moves SOC by less than this [%]
SOC_SETTLED_PCT = 1e-4
#: the pack current's prior before the first sample [A] (the first reading then sets it)
INITIAL_CURRENT_STD_A = 100.0
#: iterate the correction while SOC std [%] or the innovation's NIS is above these
ITERATE_ABOVE_SOC_STD_PCT, ITERATE_ABOVE_NIS = 5.0, 9.0
#: a current innovation beyond this many sigma is a step of the current (module docstring)
CURRENT_STEP_GATE = 3.0
#: s_R is learnt only while the current varies by more than this rms [A] over this time [s]
EXCITATION_A, EXCITATION_TIME_S = 1.0, 5.0


@dataclass(frozen=True)
class EkfNoise:
    """Process and measurement noise of :class:`BatteryEKF` (module docstring: values, why)."""

    voltage_noise_v: float = 0.01
    voltage_resolution_v: float = 0.0146
    current_noise_a: float = 0.3
    current_resolution_a: float = 0.029
    current_walk_time_s: float = 3.0
    current_walk_min_a2_per_s: float = 0.01
    capacity_uncertainty: float = 0.15
    soc_walk_pct2_per_s: float = 1e-5
    rc_walk_v2_per_s: float = 1e-9
    r0_scale_walk_per_s: float = 1e-7
    capacity_walk_per_s: float = 0.0
    bias_walk_a2_per_s: float = 1e-7
    initial_soc_std_pct: float = 30.0
    initial_rc_std_v: float = 0.001
    initial_r0_scale_std: float = 0.6
    initial_bias_std_a: float = 1.0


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
        k = self.model.n_rc
        self._r, self._q, self._b, self._i = k + 1, k + 2, k + 3, k + 4
        self._last: Estimate | None = None
        self._walk_a2_per_s = noise.current_walk_min_a2_per_s
        self._i_mean: float | None = None
        self._i_var = 0.0

    # the filter ----------------------------------------------------------------------------
    def _start(self, voltage_v: float, current_a: float) -> None:
        m, n = self.model, self.noise
        soc0 = self.initial_soc_pct
        if soc0 is None:
            soc0 = m.soc_at_rest_pct(voltage_v + m.bp.r0_pack_ohm * current_a)
        # V_RC: at rest (a log starts at boot), uncertain by half the steady state at the first
        # current I R_i (a log that starts under load)
        half = np.array([0.5 * current_a / m.bp.n_parallel * r for r, _ in m.bp.rc])
        self.x = np.array([float(np.clip(soc0, 0.0, 100.0)), *([0.0] * m.n_rc), 1.0, 1.0, 0.0,
                           current_a])  # fmt: skip
        self.P = np.diag([n.initial_soc_std_pct**2, *(n.initial_rc_std_v**2 + half**2),
                          n.initial_r0_scale_std**2, n.capacity_uncertainty**2,
                          n.initial_bias_std_a**2, INITIAL_CURRENT_STD_A**2])  # fmt: skip

    def _propagate(self, dt_s: float):
        """(x-, P-) after ``dt_s``, the current walking at the learnt rate (module docstring)."""
        f, P, U = self._predict_parts(dt_s)
        return f, P + self._walk_a2_per_s * dt_s * U

    def _predict_parts(self, dt_s: float):
        """(f, F P F' + Q_slow, U): U is the covariance a unit [A^2] walk of the pack current over
        the interval adds (its mean over dt has 1/3 of the end's variance, half the covariance)."""
        m, n = self.model, self.noise
        f, F = m.step(self.x, dt_s)
        g = F[:, self._i].copy()  # the SOC and RC response to the current held over dt
        g[self._i] = 0.0
        e = np.zeros(f.size)
        e[self._i] = 1.0
        q = [n.soc_walk_pct2_per_s * dt_s, *([n.rc_walk_v2_per_s * dt_s] * m.n_rc),
             n.r0_scale_walk_per_s * dt_s, n.capacity_walk_per_s * dt_s,
             n.bias_walk_a2_per_s * dt_s, 0.0]  # fmt: skip
        cross = np.outer(g, e)
        U = np.outer(g, g) / 3.0 + 0.5 * (cross + cross.T) + np.outer(e, e)
        return f, F @ self.P @ F.T + np.diag(q), U

    def _current_walk_a2(self, nu_a: float, base_a2: float, dt_s: float) -> float:
        """The pack current's walk variance over this interval [A^2], by covariance matching:
        the current innovation's square beyond what the filter already expects (``base_a2``)
        is the walk. Its rate is averaged over ``current_walk_time_s`` (this sample included);
        beyond CURRENT_STEP_GATE sigma this sample's own excess is taken at once."""
        n = self.noise
        excess = nu_a * nu_a - base_a2
        if dt_s > 0:
            a = math.exp(-dt_s / n.current_walk_time_s)
            self._walk_a2_per_s = max(a * self._walk_a2_per_s + (1 - a) * excess / dt_s,
                                      n.current_walk_min_a2_per_s)  # fmt: skip
        walk = self._walk_a2_per_s * dt_s
        if nu_a * nu_a > CURRENT_STEP_GATE**2 * (base_a2 + walk):
            return max(walk, excess)  # a step in the current is the current's, not the bias's
        return walk

    def _bound(self) -> None:
        self.x[0] = min(max(self.x[0], 0.0), 100.0)
        self.x[self._r] = min(max(self.x[self._r], R0_SCALE_RANGE[0]), R0_SCALE_RANGE[1])
        self.x[self._q] = min(max(self.x[self._q], CAPACITY_SCALE_RANGE[0]),
                              CAPACITY_SCALE_RANGE[1])  # fmt: skip

    @staticmethod
    def _joseph(P, K, H, R):
        """P = (1 - K H) P (1 - K H)' + K R K', kept symmetric."""
        A = np.eye(P.shape[0]) - np.outer(K, H)
        P = A @ P @ A.T + np.outer(K, K) * R
        return 0.5 * (P + P.T)

    def update(self, t_s: float, voltage_v: float, current_a: float) -> Estimate:
        """Predict to ``t_s``, correct with the measured current [A], then the voltage [V]."""
        refused = self.clock.refuse(self._last, t_s, voltage_v, current_a)
        if refused is not None:
            return refused
        if self.x is None:
            self._start(voltage_v, current_a)
            self._t = t_s
        n = self.noise
        dt = t_s - self._t
        x, P, U = self._predict_parts(dt)
        # I_m = I + b: linear, one exact step
        Hi = np.zeros(x.size)
        Hi[self._i] = Hi[self._b] = 1.0
        Ri = n.current_noise_a**2 + n.current_resolution_a**2 / 12.0
        walk = self._current_walk_a2(current_a - x[self._i] - x[self._b],
                                     float(Hi @ P @ Hi) + Ri, dt)  # fmt: skip
        P = P + walk * U
        keep = np.ones(x.size)
        if not self._excited(current_a, Ri, dt):
            keep[self._r] = 0.0  # s_R a consider state: no current change, nothing to learn it from
        K = keep * (P @ Hi) / (float(Hi @ P @ Hi) + Ri)
        x = x + K * (current_a - x[self._i] - x[self._b])
        P = self._joseph(P, K, Hi, Ri)
        # V = h(x)
        Rv = n.voltage_noise_v**2 + n.voltage_resolution_v**2 / 12.0
        h, H, Hxx = self.model.measure(x)
        # second order: the mean of h and the spread its curvature adds (OCV'' and s_R I)
        HP = Hxx @ P
        v_eff = voltage_v - 0.5 * float(np.trace(HP))
        R2 = Rv + 0.5 * float(np.sum(HP * HP.T))
        y, S = v_eff - h, float(H @ P @ H) + R2
        far = P[0, 0] > ITERATE_ABOVE_SOC_STD_PCT**2 or y * y > ITERATE_ABOVE_NIS * S
        self.x, K, H = self._correct(x, P, v_eff, R2, keep, ITERATIONS if far else 1)
        self.P = self._joseph(P, K, H, R2)
        self._bound()
        self._t = t_s
        self._last = self._estimate(t_s, y, S)
        return self._last

    def _excited(self, current_a: float, var_noise_a2: float, dt_s: float) -> bool:
        """Whether the measured current has varied, beyond its noise, by more than
        EXCITATION_A rms over the last EXCITATION_TIME_S (an exponential window)."""
        if self._i_mean is None:
            self._i_mean, self._i_var = current_a, 0.0
        a = math.exp(-max(dt_s, 0.0) / EXCITATION_TIME_S)
        d = current_a - self._i_mean
        self._i_mean += (1 - a) * d
        self._i_var = a * (self._i_var + (1 - a) * d * d)
        return self._i_var - var_noise_a2 > EXCITATION_A**2

    def _correct(self, x, P, voltage_v: float, R: float, keep, iterations: int):
        """The iterated EKF's correction: Gauss-Newton on the measurement, relinearised at each
        iterate x_j (x_(j+1) = x- + K_j (V - h(x_j) - H_j (x- - x_j))), so that a start far
        off on the curved OCV (a guess 25 % away) is not followed linearly. Returns (x, K, H)."""
        xj = x
        for _ in range(iterations):
            h, H, _ = self.model.measure(xj)
            K = keep * (P @ H) / (float(H @ P @ H) + R)
            x_new = x + K * (voltage_v - h - H @ (x - xj))
            x_new[0] = min(max(x_new[0], 0.0), 100.0)
            done = abs(x_new[0] - xj[0]) < SOC_SETTLED_PCT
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
