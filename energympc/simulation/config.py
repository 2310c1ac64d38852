"""The arguments of a closed-loop run, checked and resolved once (:func:`prepare_run`) for the
Python loop (:func:`energympc.simulation.simulate`) and the compiled one
(:func:`energympc.simulation.compiled.simulate_compiled`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..limits import check_run_size
from ..vehicle.model import NU, NX, hover_trim
from ..vehicle.model import param_vector as _param_vector
from ..vehicle.parameters import Params, load_constraints, load_params
from .plant import initial_state


@dataclass(frozen=True)
class RunConfig:
    """A checked run: nominal and plant parameters, plant step ``dt`` [s], plant steps per
    control step ``ratio``, ``n_steps`` plant steps, input delay ``delay_s`` [s], input bounds
    ``lo``/``hi``, initial state ``x0`` and the input held until the first command arrives
    ``u_start`` (clipped to the bounds)."""

    params: Params
    plant_params: Params
    dt: float
    ratio: int
    n_steps: int
    delay_s: float
    lo: np.ndarray
    hi: np.ndarray
    x0: np.ndarray
    u_start: np.ndarray


def control_ratio(plant_rate_hz: float, control_rate_hz: float) -> int:
    """Plant steps per control step; raises :class:`InputError` unless the plant rate [Hz] is a
    positive integer multiple of the control rate [Hz].

    >>> control_ratio(200.0, 50.0)
    4
    """
    ok = plant_rate_hz > 0 and control_rate_hz > 0  # (checked before dividing)
    ratio = plant_rate_hz / control_rate_hz if ok else 0.0
    ok = ok and math.isfinite(ratio)  # 200 Hz / 1e-308 Hz: inf, which round() refuses
    if not ok or abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
        raise InputError(
            f"simulate: plant rate {plant_rate_hz:g} Hz must be a positive integer multiple of "
            f"the control rate {control_rate_hz:g} Hz"
        )
    return int(round(ratio))


def _vector(name: str, v, n: int) -> np.ndarray:
    a = np.asarray(v, float)
    if a.shape != (n,):
        raise InputError(f"simulate: {name} expected {n} values, got shape {a.shape}")
    return a


def prepare_run(reference, duration_s: float, params: Params | None = None, *, x0=None,
                plant_params: Params | None = None, plant_rate_hz: float = 200.0,
                control_rate_hz: float = 50.0, delay_s: float | None = None, u0=None,
                u_bounds: tuple | None = None) -> RunConfig:  # fmt: skip
    """Check and resolve the arguments of :func:`energympc.simulation.simulate` (same names and
    defaults): a positive duration [s] whose records fit in memory
    (:func:`energympc.limits.check_run_size`), commensurate rates [Hz], a delay [s] >= 0, bounds
    (default: constraints.yaml), the initial state (default: at rest at the reference's start)
    and ``u_start`` (default: the nominal hover trim). Bad values raise :class:`InputError`.

    Example::

        cfg = prepare_run(SetPoint((0, 0, -1)), 5.0, load_params())
        cfg.n_steps, cfg.ratio, cfg.delay_s   # (1000, 4, 0.028)
    """
    params = params or load_params()
    plant_params = plant_params or params
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise InputError(
            f"simulate: duration expected a positive number of seconds, got {duration_s}"
        )
    ratio = control_ratio(plant_rate_hz, control_rate_hz)
    # refused before anything is allocated: the records must fit in memory (energympc.limits)
    n_steps = check_run_size(duration_s, plant_rate_hz, control_rate_hz, "simulate")
    delay_s = plant_params.input_delay_s if delay_s is None else float(delay_s)
    if not (math.isfinite(delay_s) and delay_s >= 0):
        raise InputError(f"simulate: delay expected a number of seconds >= 0, got {delay_s}")
    lo, hi = u_bounds or (load_constraints().u_lower, load_constraints().u_upper)
    lo, hi = _vector("lower input bound", lo, NU), _vector("upper input bound", hi, NU)
    x = initial_state(params, reference.position(0.0)) if x0 is None else np.array(x0, float)
    if x.shape != (NX,) or not np.all(np.isfinite(x)):
        raise InputError(f"simulate: initial state expected {NX} finite values")
    u = hover_trim(_param_vector(params), x) if u0 is None else _vector("u0", u0, NU)
    return RunConfig(params, plant_params, 1.0 / plant_rate_hz, ratio, n_steps, delay_s, lo, hi,
                     x, np.clip(u, lo, hi))  # fmt: skip
