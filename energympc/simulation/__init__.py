"""Closed-loop simulator (report 4): plant at 200 Hz, controller at 50 Hz, identified input delay.

One job per module:

- :mod:`.wind`: :class:`Wind`, mean wind and Gauss-Markov gusts (report 4.1.1);
- :mod:`.plant`: the plant step of the one model (:func:`plant_function`), :func:`initial_state`,
  :class:`Plant` (RK4 sub-intervals, energy, ground contact at z = 0, NED);
- :mod:`.actuators`: :class:`CommandSanitiser` (non-finite keeps the previous command, clip to
  the bounds) and :class:`DelayLine` (exact transport delay, no overtaking, 2.2.7);
- :mod:`.config`: :func:`prepare_run`, the run's arguments checked once;
- :mod:`.records`: the rows a run records;
- :mod:`.results`: :class:`SimResult`, :func:`assemble_result`, :func:`summarise` (metrics);
- :mod:`.loop`: :func:`simulate`, the scheduling of the closed loop.
"""

from ..vehicle.model import PI, param_vector
from .actuators import CommandSanitiser, DelayLine, release_latency_s
from .battery_estimate import BatteryObserver, battery_observer
from .config import RunConfig, prepare_run
from .loop import simulate
from .plant import Plant, initial_state, plant_function
from .records import ExceptionLog, PlantRecord, control_row
from .results import SimResult, assemble_result, summarise
from .wind import Wind

__all__ = [
    "Wind",
    "SimResult",
    "simulate",
    "battery_observer",
    "BatteryObserver",
    "initial_state",
    "summarise",
    "param_vector",
    "PI",
    "assemble_result",
    "plant_function",
    "Plant",
    "CommandSanitiser",
    "DelayLine",
    "release_latency_s",
    "RunConfig",
    "prepare_run",
    "ExceptionLog",
    "PlantRecord",
    "control_row",
]
