"""The controller's battery state from what the vehicle measures (issue 19, Build 4).

In a simulated flight the plant's true pack voltage and current go through the power module
(:class:`~energympc.simulation.sensors.SampleStream`: noise, quantisation, bias, rate, latency,
dropouts) to an estimator (:data:`energympc.estimation.ESTIMATORS`), and the controller sees the
plant's state with the estimate in place of the truth in the battery entries:

    x_meas[SOC] = SOC_est(t),   x_meas[V_RC,i] = V_RC,i est(t)

(each control step: the samples that have arrived by ``t`` are applied in arrival order, then the
estimate is predicted to ``t``). The estimators without RC states (the PX4- and ArduPilot-style
ones) give the RC pairs at equilibrium with the last measured current, V_RC,i = I_cell R_i.
The supervisor and the NMPC read only ``x_meas``: the low-voltage trigger, the landing
prediction, the terminal energy and the voltage rows all run on the estimate.

The estimate's uncertainty widens the voltage margin the NMPC keeps (:class:`VoltageMargin`):

    v_min,k = v_min + k_sigma sigma_V,   sigma_V = sqrt(H P H^T) / n_s

the one-cell uncertainty of the loaded voltage the estimate predicts at the measured current
(H: the measurement's Jacobian, P: the filter's covariance; a baseline that reports no
covariance gets no widening). It does not extrapolate the resistance's uncertainty to currents
above the measured one. ``kind="truth"`` keeps the simulator's state (what
every flight read before this issue).

Before the control loop starts the power module has been running: the samples of the
``PREROLL_S`` seconds before t = 0 have arrived, taken while the vehicle sat on the pad (no
current; the pack at its initial SOC, its RC pairs relaxed: V = n_s OCV(SOC_0)); the flights start
airborne, so the load steps on at t = 0. (At a steady load an estimator cannot tell the
resistance's drop from a lower SOC: a pre-roll at hover would leave it as unsure as its prior.)
"""

from __future__ import annotations

import math

import numpy as np

from ..battery import BatteryParams, thevenin
from ..errors import InputError
from ..estimation import ESTIMATORS
from ..vehicle import model as M
from .sensors import PowerModule, SampleStream

KINDS = (*ESTIMATORS, "truth")
DEFAULT_KIND = "ekf"
PREROLL_S = 1.0  # the power module's samples before the loop starts (vehicle armed, at rest)
MARGIN_SIGMAS = 2.0  # the voltage margin's width in standard deviations (~98 % one-sided)


def check_kind(kind: str, option: str = "--battery-estimate") -> str:
    if kind not in KINDS:
        raise InputError(f"{option}: expected one of {', '.join(KINDS)}, got {kind!r}")
    return kind


class BatteryObserver:
    """The power module and one estimator in a simulated flight (module docstring).

    ``observe(t, v, i)`` at every plant step, ``measure(t, x)`` at every control step;
    ``summary()`` the estimate's errors against the truth it replaced."""

    def __init__(self, kind: str, params, *, pm: PowerModule | None = None, seed: int = 0):
        check_kind(kind)
        if kind == "truth":
            raise InputError("BatteryObserver: 'truth' needs no observer (use None)")
        self.kind, self.params, self.seed = kind, params, seed
        self.bp = BatteryParams.from_params(params)
        self.pm = pm or PowerModule.from_params(params)
        self.margin_v = 0.0
        self.reset()

    def reset(self) -> None:
        self.estimator = ESTIMATORS[self.kind](self.bp, initial_soc_pct=None)
        self.stream: SampleStream | None = None
        self.rows: list[tuple] = []
        self.samples, self.rejected, self.current_a = 0, 0, 0.0

    def start(self, t0_s: float, voltage_v: float, current_a: float, x0) -> None:
        """A new flight (reset) from the plant's output at the start and its state ``x0``: the
        pre-roll's samples are drawn at rest (module docstring)."""
        self.reset()
        rest_v = self.bp.n_series * float(thevenin.ocv_cell_v(float(x0[M.ISOC]), self.bp))
        self.stream = SampleStream(self.pm, t0_s - PREROLL_S, seed=self.seed)
        self.stream.feed(t0_s - PREROLL_S, rest_v, 0.0)
        self.stream.feed(t0_s - 1e-9, rest_v, 0.0)  # the step to the load at take-off
        self.stream.feed(t0_s, voltage_v, current_a)

    def observe(self, t_s: float, voltage_v: float, current_a: float) -> None:
        self.stream.feed(t_s, voltage_v, current_a)

    def measure(self, t_s: float, x: np.ndarray) -> np.ndarray:
        """``x`` with the battery entries replaced by the estimate at ``t_s``."""
        est = self.estimator
        for tk, v, i in self.stream.arrived(t_s):
            e = est.update(tk, v, i)
            self.samples += 1
            self.rejected += int(not e.accepted)
            if e.accepted:
                self.current_a = i
        e = est.predict(t_s)
        x = np.array(x, dtype=float)
        true_soc = float(x[M.ISOC])
        if not math.isfinite(e.soc_pct):  # nothing arrived yet: the estimator has no state
            raise InputError(f"battery estimate '{self.kind}': no power-module sample arrived "
                             f"by t = {t_s:g} s (rate {self.pm.rate_hz:g} Hz, latency "
                             f"{self.pm.latency_s:g} s)")  # fmt: skip
        x[M.ISOC] = e.soc_pct
        n_rc = len(x) - M.NX_BASE
        i_cell = self.current_a / self.bp.n_parallel
        for j in range(n_rc):  # a baseline's RC pairs: at equilibrium with the current
            rc_r = self.bp.rc[j][0] if j < len(self.bp.rc) else 0.0
            x[M.NX_BASE + j] = e.v_rc_v[j] if j < len(e.v_rc_v) else i_cell * rc_r
        self.margin_v = MARGIN_SIGMAS * self._sigma_v_cell(e, i_cell)
        self.rows.append((t_s, e.soc_pct, true_soc, self.margin_v))
        return x

    def _sigma_v_cell(self, e, i_cell: float) -> float:
        """sigma_V of the module docstring [V per cell]: sqrt(H P H^T) / n_s, the covariance
        through the measurement's Jacobian at the measured current (the correlations kept: the
        voltage the filter has just measured is known far better than SOC alone would say);
        0 for an estimator without a covariance."""
        est = self.estimator
        model, x = getattr(est, "model", None), getattr(est, "x", None)
        P = e.covariance
        if model is None or x is None or P is None or not math.isfinite(e.soc_std_pct):
            return 0.0
        x = np.array(x, float)
        names = tuple(getattr(model, "names", ()))
        if "current_a" in names:  # the pack current as the filter's input state
            x[names.index("current_a")] = self.current_a
        H = np.asarray(model.measure(x)[1], float).ravel()
        if H.shape[0] != P.shape[0]:
            return 0.0
        return math.sqrt(max(float(H @ P @ H), 0.0)) / self.bp.n_series

    def summary(self) -> dict:
        """The estimate against the truth it replaced, over the control steps."""
        if not self.rows:
            return {"battery_estimate": self.kind}
        a = np.asarray(self.rows, float)
        err = a[:, 1] - a[:, 2]
        return {
            "battery_estimate": self.kind,
            "soc_estimate_error_rms_pct": float(np.sqrt(np.mean(err**2))),
            "soc_estimate_error_max_pct": float(np.max(np.abs(err))),
            "soc_estimate_error_final_pct": float(err[-1]),
            "voltage_margin_v_max": float(np.max(a[:, 3])),
            "battery_samples": self.samples,
            "battery_samples_rejected": self.rejected,
        }


class _Truth:
    """No observer: the controller reads the plant's own battery state."""

    def start(self, t0_s, voltage_v, current_a, x0):
        pass

    def observe(self, t_s, voltage_v, current_a):
        pass

    def measure(self, t_s, x):
        return x

    def summary(self) -> dict:
        return {}


TRUTH = _Truth()


def battery_observer(kind: str, params, *, seed: int = 0) -> BatteryObserver | None:
    """The observer of ``--battery-estimate kind`` (None for ``truth``)."""
    return None if check_kind(kind) == "truth" else BatteryObserver(kind, params, seed=seed)


class VoltageMargin:
    """The NMPC with its cell-voltage limit raised by the observer's margin before each step
    (module docstring); ``info["voltage_margin_v"]`` is the margin used."""

    _c_rti = False  # never mistaken for the plain RTI (whose loop could run in C, unobserved)

    def __init__(self, nmpc, observer: BatteryObserver):
        self.inner, self.observer = nmpc, observer
        self.name = getattr(nmpc, "name", "nmpc")
        self.v_min_base = nmpc.cfg.v_min_cell_v
        self._set = self.v_min_base

    def __getattr__(self, name):
        if name.startswith("_") or name in ("inner", "observer"):
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reset(self, x0=None, t0: float = 0.0) -> None:
        """A new run starts at the base limit (a controller reused across runs keeps none of
        the last run's margin)."""
        if self._set != self.v_min_base:
            self.inner.set_v_min_cell_v(self.v_min_base)
            self._set = self.v_min_base
        self.inner.reset(x0, t0)

    def step(self, t: float, x: np.ndarray, reference):
        target = self.v_min_base + self.observer.margin_v
        # the QP's rows are set again only when the limit moves by more than 0.1 mV
        if math.isfinite(self.v_min_base) and abs(target - self._set) > 1e-4:
            self.inner.set_v_min_cell_v(target)
            self._set = target
        u, info = self.inner.step(t, x, reference)
        info["voltage_margin_v"] = self._set - self.v_min_base if math.isfinite(
            self.v_min_base) else 0.0  # fmt: skip
        return u, info
