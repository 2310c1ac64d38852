"""The simulated plant (report 4): the one model of :mod:`energympc.vehicle.model` stepped with RK4
on the plant's (possibly perturbed) parameters in a given wind, with ground contact at z = 0 (NED).

:class:`Plant` advances the state over sub-intervals of constant input and integrates the pack's
electrical energy ``E = sum V I h`` (left point: the pack moves little in one 5 ms plant step)
and the internal losses ``sum P_loss h``; :meth:`Plant.settle` renormalises the quaternion and
applies ground contact after each plant step.
"""

from __future__ import annotations

import numpy as np

from ..vehicle.model import IP, IQ, ISOC, NX, plant_function
from ..vehicle.model import param_vector as _param_vector
from ..vehicle.parameters import Params


def initial_state(params: Params, position_m=(0.0, 0.0, -1.0), q=(1.0, 0.0, 0.0, 0.0),
                  soc_pct: float | None = None):  # fmt: skip
    """The state at rest at ``position_m`` [m, NED] with attitude ``q`` ([qw, qx, qy, qz]), a
    rested pack (RC voltages 0 V) at ``soc_pct`` [%] (default: the parameters' initial SOC).

    Example::

        x0 = initial_state(load_params(), (0.0, 0.0, -1.5))   # hovering height 1.5 m
    """
    x = np.zeros(NX)
    x[IP] = position_m
    x[IQ] = q
    x[ISOC] = params.battery["initial_soc_pct"] if soc_pct is None else float(soc_pct)
    return x


class Plant:
    """The plant on ``plant_params``: :meth:`advance` over a sub-interval of constant input,
    :meth:`outputs` (current [A], voltage [V]) at a state, :meth:`settle` after a plant step.
    ``energy_j`` [J], ``loss_j`` [J] and ``max_impact_mps`` [m/s] accumulate over the run.

    Example::

        plant = Plant(load_params())
        x = plant.advance(x, u, np.zeros(3), 0.005)   # 5 ms at input u, no wind
        touched = plant.settle(x)                     # unit quaternion, ground contact
    """

    def __init__(self, plant_params: Params):
        self.pv = _param_vector(plant_params)
        self.f = plant_function()
        self.energy_j = 0.0
        self.loss_j = 0.0
        self.max_impact_mps = 0.0

    def outputs(self, x: np.ndarray, u: np.ndarray, wind_mps: np.ndarray) -> tuple[float, float]:
        """Pack current [A] and terminal voltage [V] at state ``x`` and input ``u``."""
        _, cur, volt, _ = self.f(x, u, self.pv, wind_mps, 0.0)
        return float(cur), float(volt)

    def advance(self, x: np.ndarray, u: np.ndarray, wind_mps: np.ndarray, h: float) -> np.ndarray:
        """The state ``h`` [s] later at constant ``u`` and wind; adds the interval's energy."""
        xn, cur, volt, loss = self.f(x, u, self.pv, wind_mps, h)
        self.energy_j += float(volt) * float(cur) * h
        self.loss_j += float(loss) * h
        return np.asarray(xn).ravel()

    def settle(self, x: np.ndarray) -> bool:
        """In place: renormalise the quaternion; below ground (NED z > 0) stop on the ground
        (z = 0, velocities and rates 0) and keep the largest vertical impact speed. True on
        ground contact."""
        x[IQ] /= np.linalg.norm(x[IQ])
        if not x[8] > 0.0:  # (a NaN height is no ground contact)
            return False
        self.max_impact_mps = max(self.max_impact_mps, x[2])
        x[8] = 0.0
        x[0:6] = 0.0
        return True
