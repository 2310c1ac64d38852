"""The simulated plant of a command-line run (report 4.1): wind on top of the manoeuvre's, model
mismatch (the plant's parameters scaled while the controller keeps the nominal ones), gust seed,
input delay and the plant / control rates, checked before anything runs."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import InputError


@dataclass(frozen=True)
class PlantOptions:
    """Plant options of ``energympc simulate`` and ``run``; ``None`` keeps the manoeuvre's wind
    field, the parameter file's input delay. Rates [Hz], wind [m/s, deg from North], delay [ms]."""

    wind_speed_mps: float | None = None
    wind_from_deg: float | None = None
    gust_std_mps: float | None = None
    mismatch: str | None = None  # e.g. "mass=1.2,inertia=0.7" (Mismatch.parse)
    seed: int = 0
    delay_ms: float | None = None
    plant_rate_hz: float = 200.0
    control_rate_hz: float = 50.0


def plant_setup(opts: PlantOptions, params, wind=None):
    """(wind, mismatch, plant_params, delay_s [s]) of ``opts`` on top of the manoeuvre's
    ``wind``; the plant rate must be an integer multiple of the control rate."""
    from ..vehicle.mismatch import Mismatch
    from .wind import Wind

    given = (opts.wind_speed_mps, opts.wind_from_deg, opts.gust_std_mps)
    if any(v is not None for v in given):
        base = wind or Wind(0.0, 45.0, 0.0)
        wind = Wind(
            base.speed_mps if opts.wind_speed_mps is None else opts.wind_speed_mps,
            base.from_deg if opts.wind_from_deg is None else opts.wind_from_deg,
            base.gust_std_mps if opts.gust_std_mps is None else opts.gust_std_mps,
        )
    mismatch = Mismatch.parse(opts.mismatch) if opts.mismatch else Mismatch()
    ratio = opts.plant_rate_hz / opts.control_rate_hz
    if not math.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
        raise InputError(
            f"--plant-rate/--control-rate: plant rate {opts.plant_rate_hz:g} Hz must be an "
            f"integer multiple of the control rate {opts.control_rate_hz:g} Hz"
        )
    delay_s = params.input_delay_s if opts.delay_ms is None else opts.delay_ms / 1000.0
    return wind, mismatch, mismatch.apply(params), delay_s


def wind_record(wind) -> dict | None:
    """The wind of a run's summary (None: no wind)."""
    if wind is None:
        return None
    return {"speed_mps": wind.speed_mps, "from_deg": wind.from_deg,
            "gust_std_mps": wind.gust_std_mps}  # fmt: skip
