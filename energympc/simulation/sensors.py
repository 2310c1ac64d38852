"""The power module the vehicle measures its pack with: a simulated flight's true pack voltage
and current turned into the samples an estimator receives (issue 19, Build 2).

Per sample k, taken at t_k = t_0 + k / rate (truth linearly interpolated there):

    V_m = q_V round((V + b_V + n_V) / q_V),   n_V ~ N(0, s_V^2)
    I_m = q_I round((I + b_I + n_I) / q_I),   n_I ~ N(0, s_I^2)
    arrival_k = t_k + latency + |N(0, jitter^2)|      (a jitter beyond 1/rate reorders samples)

and a sample is lost with the dropout process: each sample starts a dropout with probability
``dropout_probability``, which lasts an exponentially distributed ``dropout_mean_s``. Samples are
returned in arrival order, stamped with the time they were taken (``t_s``), as a flight stack's
``battery_status`` is. All draws come from one seeded generator (``seed``).

Defaults (the ``sensors`` section of ``energympc/data/tvc2.yaml``), for a Holybro PM02-class analog
power module read by a Pixhawk-class 12-bit ADC at 3.3 V (0.806 mV per count):

- ``voltage_resolution_v`` 0.0146 V: one count through the module's ~18:1 divider (PX4's board
  default BAT1_V_DIV of about 18.1 for that module): 0.806 mV x 18.1.
- ``current_resolution_a`` 0.029 A: one count at ~36 A/V (the module's BAT1_A_PER_V, 36.37).
- ``voltage_noise_v`` 0.01 V and ``current_noise_a`` 0.3 A: ASSUMPTIONS at the level issue 19
  sets (10 mV, 0.3 A; a Hall/shunt module under ESC switching noise reads 0.1-0.3 A rms).
- ``voltage_bias_v`` 0, ``current_bias_a`` 0: a calibrated module (the tests draw +-1 A).
- ``rate_hz`` 10: PX4 publishes ``battery_status`` at about 10 Hz on the vehicle (the uXRCE-DDS
  bridge to a companion computer at 1 Hz by default: set 1 for that case).
- ``latency_s`` 0.02, ``latency_jitter_s`` 0.005: ASSUMPTIONS (ADC filtering and one bus hop).
- ``dropout_probability`` 0, ``dropout_mean_s`` 0.5: no dropouts unless asked for.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import pandas as pd

from ..errors import InputError
from ..vehicle.parameters import SENSORS_DEFAULTS, Params, validate_sensors


@dataclass(frozen=True)
class PowerModule:
    """The sensor model's parameters (module docstring; SI, names carry the unit)."""

    rate_hz: float = SENSORS_DEFAULTS["rate_hz"]
    voltage_noise_v: float = SENSORS_DEFAULTS["voltage_noise_v"]
    current_noise_a: float = SENSORS_DEFAULTS["current_noise_a"]
    voltage_resolution_v: float = SENSORS_DEFAULTS["voltage_resolution_v"]
    current_resolution_a: float = SENSORS_DEFAULTS["current_resolution_a"]
    voltage_bias_v: float = SENSORS_DEFAULTS["voltage_bias_v"]
    current_bias_a: float = SENSORS_DEFAULTS["current_bias_a"]
    latency_s: float = SENSORS_DEFAULTS["latency_s"]
    latency_jitter_s: float = SENSORS_DEFAULTS["latency_jitter_s"]
    dropout_probability: float = SENSORS_DEFAULTS["dropout_probability"]
    dropout_mean_s: float = SENSORS_DEFAULTS["dropout_mean_s"]
    seed: int = SENSORS_DEFAULTS["seed"]

    @classmethod
    def from_params(cls, params: Params) -> PowerModule:
        """From the ``sensors`` section of validated parameters (the defaults when absent)."""
        return cls.from_dict(params.data.get("sensors", {}), params.source)

    @classmethod
    def from_dict(cls, d: dict, src: str = "<sensors>") -> PowerModule:
        """From a mapping of ``sensors`` keys, validated (one-line InputError on a bad value)."""
        return cls(**validate_sensors(d, src))

    def replace(self, **changes) -> PowerModule:
        """A validated copy with ``changes``."""
        now = {f.name: getattr(self, f.name) for f in fields(self)}
        return PowerModule.from_dict({**now, **changes})


def _reading(v_true, i_true, pm: PowerModule, n_v, n_i):
    """(V_m, I_m) of the module docstring from the truth and the noise draws (arrays or
    floats): bias, noise, then the ADC's quantisation."""
    v = v_true + pm.voltage_bias_v + n_v
    i = i_true + pm.current_bias_a + n_i
    if pm.voltage_resolution_v > 0:
        v = pm.voltage_resolution_v * np.round(v / pm.voltage_resolution_v)
    if pm.current_resolution_a > 0:
        i = pm.current_resolution_a * np.round(i / pm.current_resolution_a)
    return v, i


def _dropout_samples(pm: PowerModule, length_s: float, dt_s: float) -> int:
    """Samples one dropout of ``length_s`` [s] loses (at least the one that starts it)."""
    return max(1, int(round(length_s / dt_s)))


def _dropped(n: int, dt_s: float, pm: PowerModule, rng) -> np.ndarray:
    lost = np.zeros(n, bool)
    if pm.dropout_probability <= 0:
        return lost
    starts = rng.random(n) < pm.dropout_probability
    lengths = rng.exponential(pm.dropout_mean_s, n)
    k = 0
    while k < n:
        if starts[k]:
            m = _dropout_samples(pm, lengths[k], dt_s)
            lost[k : k + m] = True
            k += m
        else:
            k += 1
    return lost


def measure(truth: pd.DataFrame, pm: PowerModule | None = None, *, seed: int | None = None,
            t_start_s: float | None = None) -> pd.DataFrame:  # fmt: skip
    """The samples the power module ``pm`` delivers for ``truth`` (columns ``t_s`` [s],
    ``voltage_v`` [V], ``current_a`` [A]: a :class:`~energympc.simulation.SimResult`'s ``df`` or
    :func:`energympc.battery.simulate_current_profile`'s output).

    Returns, in arrival order, ``t_s`` (when taken), ``arrival_s``, ``voltage_v``, ``current_a``
    and the truth at ``t_s``: ``true_voltage_v``, ``true_current_a`` (and ``true_soc_pct`` when
    ``truth`` has ``soc_pct``). ``seed`` overrides ``pm.seed``."""
    for col in ("t_s", "voltage_v", "current_a"):
        if col not in truth.columns:
            raise InputError(f"sensor model: the truth table has no column '{col}'; expected "
                             "t_s [s], voltage_v [V], current_a [A]")  # fmt: skip
    t = truth["t_s"].to_numpy(float)
    if t.size < 2 or np.any(np.diff(t) <= 0):
        raise InputError("sensor model: truth 't_s' must be strictly increasing, >= 2 rows")
    pm = pm or PowerModule()
    rng = np.random.default_rng(pm.seed if seed is None else seed)
    dt = 1.0 / pm.rate_hz
    t0 = t[0] if t_start_s is None else t_start_s
    ts = np.arange(t0, t[-1] + 1e-12, dt)
    n = ts.size
    v_true = np.interp(ts, t, truth["voltage_v"].to_numpy(float))
    i_true = np.interp(ts, t, truth["current_a"].to_numpy(float))
    n_v = rng.normal(0.0, pm.voltage_noise_v, n)
    v, i = _reading(v_true, i_true, pm, n_v, rng.normal(0.0, pm.current_noise_a, n))
    arrival = ts + pm.latency_s + np.abs(rng.normal(0.0, pm.latency_jitter_s, n))
    out = pd.DataFrame({"t_s": ts, "arrival_s": arrival, "voltage_v": v, "current_a": i,
                        "true_voltage_v": v_true, "true_current_a": i_true})  # fmt: skip
    if "soc_pct" in truth.columns:
        out["true_soc_pct"] = np.interp(ts, t, truth["soc_pct"].to_numpy(float))
    keep = ~_dropped(n, dt, pm, rng)
    out = out[keep].sort_values("arrival_s", kind="stable")
    return out.reset_index(drop=True)


class SampleStream:
    """The power module of :func:`measure` sample by sample, in a running simulation: the plant's
    true pack voltage and current are fed at every plant step (:meth:`feed`, increasing times),
    and :meth:`arrived` hands out, in arrival order, the samples that have reached the flight
    computer by then, each ``(t_s, voltage_v, current_a)`` stamped with the time it was taken.
    The same sampling, noise, quantisation, latency and dropout process as :func:`measure`,
    drawn sample by sample from one seeded generator (so the draws differ from a batch's)."""

    def __init__(self, pm: PowerModule, t0_s: float, *, seed: int | None = None):
        import heapq

        self.pm, self._heap, self._push, self._pop = pm, [], heapq.heappush, heapq.heappop
        self.rng = np.random.default_rng(pm.seed if seed is None else seed)
        self.dt_s, self.k, self.t0_s = 1.0 / pm.rate_hz, 0, t0_s
        self._last: tuple[float, float, float] | None = None
        self._dropped_left = 0

    def feed(self, t_s: float, voltage_v: float, current_a: float) -> None:
        """The truth at plant time ``t_s``: every sample taken since the last feed is drawn."""
        last, pm, rng = self._last, self.pm, self.rng
        self._last = (t_s, voltage_v, current_a)
        if last is None:
            last = self._last
        while (tk := self.t0_s + self.k * self.dt_s) <= t_s + 1e-12:
            w = 0.0 if t_s <= last[0] else (tk - last[0]) / (t_s - last[0])
            v_true = last[1] + w * (voltage_v - last[1])
            i_true = last[2] + w * (current_a - last[2])
            v, i = _reading(v_true, i_true, pm, rng.normal(0.0, pm.voltage_noise_v),
                            rng.normal(0.0, pm.current_noise_a))  # fmt: skip
            arrival = tk + pm.latency_s + abs(rng.normal(0.0, pm.latency_jitter_s))
            self.k += 1
            if self._lost(rng):
                continue
            self._push(self._heap, (arrival, self.k, tk, float(v), float(i)))

    def _lost(self, rng) -> bool:
        pm = self.pm
        if self._dropped_left > 0:
            self._dropped_left -= 1
            return True
        if pm.dropout_probability > 0 and rng.random() < pm.dropout_probability:
            length = rng.exponential(pm.dropout_mean_s)
            self._dropped_left = _dropout_samples(pm, length, self.dt_s) - 1
            return True
        return False

    def arrived(self, t_s: float) -> list[tuple[float, float, float]]:
        """The samples whose arrival time is <= ``t_s``, in arrival order."""
        out = []
        while self._heap and self._heap[0][0] <= t_s:
            _, _, tk, v, i = self._pop(self._heap)
            out.append((tk, v, i))
        return out
