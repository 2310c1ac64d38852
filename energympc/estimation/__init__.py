"""The battery state from what the vehicle measures: estimators of SOC (and the RC voltages, the
resistance, the current-sensor bias) that read only measured pack voltage and current.

- :mod:`.common`    the result record (:class:`Estimate`), the protocol the estimators share
  (:class:`BatteryEstimator`), the sample-order rule (:class:`SampleClock`), :func:`run`
- :mod:`.model`     the estimator's equations, built as CasADi functions from the one pack model
  (:mod:`energympc.battery.thevenin`), with their Jacobians
- :mod:`.ekf`       :class:`BatteryEKF`, an extended Kalman filter over SOC, V_RC, R0 scale, bias
- :mod:`.px4`       :class:`Px4Estimator`, PX4's documented algorithm (RLS resistance, blended SOC)
- :mod:`.ardupilot` :class:`ArduPilotEstimator`, ArduPilot's (filtered resistance, sag-compensated
  resting voltage, coulomb counting)

    >>> from energympc.battery import BatteryParams
    >>> from energympc.estimation import BatteryEKF
    >>> ekf = BatteryEKF(BatteryParams.default(), initial_soc_pct=80.0)
    >>> est = ekf.update(0.0, 16.2, 0.5)
    >>> est.accepted, 0.0 <= est.soc_pct <= 100.0
    (True, True)
"""

from .ardupilot import ArduPilotEstimator
from .common import BatteryEstimator, Estimate, SampleClock, run
from .ekf import BatteryEKF, EkfNoise
from .px4 import Px4Estimator

ESTIMATORS = {"ekf": BatteryEKF, "px4": Px4Estimator, "ardupilot": ArduPilotEstimator}

__all__ = [
    "ESTIMATORS", "ArduPilotEstimator", "BatteryEKF", "BatteryEstimator", "EkfNoise", "Estimate",
    "Px4Estimator", "SampleClock", "run",
]  # fmt: skip
