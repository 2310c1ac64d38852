"""The closed loop (report 4): plant at 200 Hz, controller at 50 Hz, identified input delay.

:func:`simulate` only schedules: every ``ratio``-th plant step it measures the state, calls the
controller and sends the sanitised command down the delay line (:mod:`.actuators`); every plant
step it advances the plant (:mod:`.plant`) in the wind (:mod:`.wind`) over the pieces the delay
line splits it into, so the 28 ms delay (2.2.7) is exact rather than rounded to the grid, and
records a row (:mod:`.records`). The result and its metrics are built by :mod:`.results`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pandas as pd

from ..control.protocol import Controller
from ..control.reference import Reference
from ..vehicle.parameters import Params
from .actuators import CommandSanitiser, DelayLine, release_latency_s
from .battery_estimate import TRUTH
from .config import prepare_run
from .plant import Plant
from .records import ExceptionLog, PlantRecord, control_row
from .results import SimResult, assemble_result
from .wind import Wind


def _call(controller: Controller, t: float, x_meas: np.ndarray, reference: Reference):
    """The controller's command, its info dict (by default ``solve_ms`` is the wall time of the
    call and ``status`` is ``"ok"``) and the wall time [ms]."""
    t_wall = time.perf_counter()
    u_cmd, info = controller.step(t, x_meas, reference)
    wall_ms = (time.perf_counter() - t_wall) * 1e3
    info = dict(info or {})
    info.setdefault("solve_ms", wall_ms)
    info.setdefault("status", "ok")
    return u_cmd, info, wall_ms


def simulate(
    controller: Controller,
    reference: Reference,
    duration_s: float,
    params: Params | None = None,
    *,
    x0: np.ndarray | None = None,
    plant_params: Params | None = None,
    plant_rate_hz: float = 200.0,
    control_rate_hz: float = 50.0,
    delay_s: float | None = None,
    wind: Wind | None = None,
    seed: int = 0,
    u0: np.ndarray | None = None,
    measure: Callable[[float, np.ndarray], np.ndarray] | None = None,
    u_bounds: tuple | None = None,
    position_tolerance_m: float = 0.05,
    battery=None,
) -> SimResult:
    """Run ``controller`` in closed loop on the plant for ``duration_s`` seconds.

    ``params`` are the nominal parameters (used for the default initial state and trim input);
    ``plant_params`` the plant's (model mismatch), default ``params``. ``measure(t, x)`` maps the
    true state to what the controller sees (default: the true state). Commands are sanitised
    before they reach the actuators: non-finite entries keep the previous command, all are clipped
    to ``u_bounds`` (default: constraints.yaml). ``battery``: a
    :class:`~energympc.simulation.battery_estimate.BatteryObserver`, whose estimate replaces the
    true SOC and RC voltages in what the controller sees (None: the truth). ``u0`` is the input
    applied before the first command arrives (default: the nominal hover trim). Rates in [Hz],
    ``delay_s`` [s] (default: the plant parameters' identified input delay). A run whose records
    would not fit in memory is refused up front (:func:`energympc.limits.check_run_size`).

    Example::

        params = load_params()
        man = get_manoeuvre("relocate_2m")
        ctrl = make_controller("pid", params, load_constraints())
        res = simulate(ctrl, man.reference(), man.duration_s, params, x0=man.x0(params),
                       wind=Wind(speed_mps=3.0, from_deg=90.0, gust_std_mps=0.5))
        res.metrics["charge_used_mah"], res.metrics["final_position_error_m"]
        res.df[["t_s", "pn_m", "current_a", "soc_pct"]]
    """
    cfg = prepare_run(reference, duration_s, params, x0=x0, plant_params=plant_params,
                      plant_rate_hz=plant_rate_hz, control_rate_hz=control_rate_hz,
                      delay_s=delay_s, u0=u0, u_bounds=u_bounds)  # fmt: skip
    dt, period_s = cfg.dt, 1 / control_rate_hz
    plant = Plant(cfg.plant_params)
    sanitise = CommandSanitiser(cfg.lo, cfg.hi, cfg.u_start)
    line = DelayLine(sanitise.last.copy(), cfg.delay_s)
    next_wind = (wind or Wind()).sampler(dt, seed)
    rec, exceptions = PlantRecord(cfg.n_steps), ExceptionLog()
    controls, steps = [], []
    x = cfg.x0.copy()
    controller.reset(x.copy(), 0.0)

    wind_v = next_wind()
    out = plant.outputs(x, line.applied, wind_v)
    rec.put(0, x, line.applied, wind_v, *out)
    battery = battery or TRUTH  # the truth: the estimate's entries as the plant has them
    battery.start(0.0, out[1], out[0], x)
    for k in range(cfg.n_steps):
        t = k * dt
        if k % cfg.ratio == 0:
            x_meas = x.copy() if measure is None else np.asarray(measure(t, x.copy()), float)
            x_meas = battery.measure(t, x_meas)
            u_cmd, info, wall_ms = _call(controller, t, x_meas, reference)
            u_cmd, sanitised = sanitise(u_cmd)
            # A controller that models its computation time reports when the command was
            # released (``latency_s``, at most one period): it reaches the actuators that much
            # later.
            latency_s = release_latency_s(info.get("latency_s"), period_s)
            line.push(t, u_cmd, latency_s)
            mode = info.get("mode", getattr(controller, "name", ""))
            controls.append(
                control_row(t, u_cmd, status=str(info["status"]), solve_ms=float(info["solve_ms"]),
                            wall_ms=wall_ms, iterations=info.get("iterations", np.nan),
                            cost=info.get("cost", np.nan), sanitised=sanitised, mode=mode,
                            latency_s=latency_s)
            )  # fmt: skip
            steps.append(info)
            exceptions.add(t, info)

        for h, u in line.segments(t, t + dt):
            x = plant.advance(x, u, wind_v, h)
        ground = plant.settle(x)
        wind_v = next_wind()
        out = plant.outputs(x, line.applied, wind_v)
        rec.put(k + 1, x, line.applied, wind_v, *out, ground)
        battery.observe(t + dt, out[1], out[0])
        if not np.all(np.isfinite(x)):
            rec.truncate(k + 2)
            break

    res = assemble_result(rec.x, rec.u, rec.i, rec.v, rec.w, rec.ground, dt, reference,
                          pd.DataFrame(controls), steps, cfg.plant_params, plant.energy_j,
                          position_tolerance_m, plant.max_impact_mps, plant.loss_j,
                          exceptions.entries())  # fmt: skip
    res.metrics.update(battery.summary())
    return res
