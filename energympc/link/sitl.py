"""``energympc sitl``: the simulator served as a PX4-like vehicle on the DDS link, in real time.

The vehicle is the simulated flight of :mod:`energympc.simulation`: the plant (its `plant`,
200 Hz RK4, the manoeuvre's wind), the pack, the power module's sensor model
(:class:`~energympc.simulation.sensors.SampleStream`: noise, quantisation, rate, latency) and the
identified 28 ms actuator delay (:class:`~energympc.simulation.actuators.DelayLine`). On the link
(:mod:`.dds`) it publishes

- ``vehicle_odometry`` at 100 Hz: the plant's state (:func:`.samples.odometry`);
- ``battery_status`` at ``battery_rate_hz``: each power-module sample when it arrives, stamped
  with the time it was taken;

and takes the offboard stream: the heartbeat decides whether it flies the commands
(:mod:`.offboard`: engaged above 2 Hz, PX4's Hold after ``loss_timeout_s`` without it), the
actuator setpoints are the commands (:mod:`.mixer`), each entering the delay line at the instant
it arrived.

Before offboard engages the vehicle waits at the manoeuvre's initial state (the plant's time
stands still; a simulated flight starts there too) with its pack at rest, measured by the power
module as it is (no current; the estimators' pre-roll). The plant's time 0 is the engagement.

``drop_stream="START:LEN"`` (or a pair): a radio dropout from START for LEN seconds of plant
time. The link is silent both ways: the vehicle publishes nothing (no odometry, no battery
status: the samples taken meanwhile are lost) and discards what it receives (heartbeats and
setpoints), so it keeps flying the last setpoint and its loss timer runs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from . import samples as S
from .offboard import FAILSAFE, OFFBOARD, WAITING, OffboardState


@dataclass(frozen=True)
class SitlOptions:
    """What the vehicle serves: the manoeuvre (initial state, wind) on the parameter files,
    the DDS domain, the power module's rate [Hz], a dropout (start [s], length [s]), how long
    it flies after engaging (``duration_s`` [s]; None: the manoeuvre's duration plus the loss
    timeout plus 0.5 s), how long it waits for an offboard stream (``wait_s`` [s]), the loss
    timeout [s], the bag and the battery log (CSV) to write."""

    manoeuvre: str = "relocate_2m"
    manoeuvres_file: str | None = None
    params_file: str | None = None
    constraints_file: str | None = None
    domain_id: int = 0
    battery_rate_hz: float = 10.0
    drop_stream: str | tuple[float, float] | None = None
    duration_s: float | None = None
    wait_s: float = 60.0
    loss_timeout_s: float = 1.0
    record: str | None = None
    log: str | None = None
    seed: int = 0
    priority: int = 0
    plant_rate_hz: float = 200.0
    odometry_rate_hz: float = 100.0


def parse_drop(text) -> tuple[float, float] | None:
    """``START:LEN`` [s] of ``--drop-stream`` (None: no dropout; a pair is taken as it is)."""
    if text is None:
        return None
    parts = list(text) if isinstance(text, tuple | list) else str(text).split(":")
    try:
        start, length = (float(p) for p in parts) if len(parts) == 2 else (math.nan, math.nan)
    except ValueError:
        start = length = math.nan
    if not (math.isfinite(start) and math.isfinite(length) and start >= 0 and length > 0):
        raise InputError(f"--drop-stream: expected START:LEN in seconds (start >= 0, length > 0,"
                         f" e.g. 2.0:0.5), got {text!r}")  # fmt: skip
    return start, length


def _positive(name: str, v: float) -> float:
    if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
        raise InputError(f"{name}: expected a number > 0, got {v!r}")
    return float(v)


@dataclass
class _Plant:
    """The simulated vehicle's physical side: state, plant, delay line, wind, power module."""

    x: np.ndarray
    plant: object
    line: object
    sanitise: object
    wind: object
    stream: object
    rest_v: float
    hold: object
    dt: float
    t: float = 0.0  # plant time since engagement [s]
    wind_v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    hold_ref: object = None
    discharged_mah: float = 0.0


class Vehicle:
    """The SITL vehicle of ``opts`` (module docstring): :meth:`serve` runs it on a link."""

    def __init__(self, opts: SitlOptions):
        from ..battery import BatteryParams, thevenin
        from ..control.pid import CascadedPID
        from ..simulation.actuators import CommandSanitiser, DelayLine
        from ..simulation.manoeuvres import get_manoeuvre
        from ..simulation.plant import Plant
        from ..simulation.sensors import PowerModule, SampleStream
        from ..simulation.wind import Wind
        from ..vehicle.model import ISOC, hover_trim, param_vector
        from ..vehicle.parameters import load_constraints, load_params

        self.opts = opts
        if isinstance(opts.seed, bool) or not isinstance(opts.seed, int) or opts.seed < 0:
            raise InputError(f"--seed: expected an integer >= 0, got {opts.seed!r}")
        _positive("--battery-rate-hz", opts.battery_rate_hz)
        self.drop = parse_drop(opts.drop_stream)
        _positive("--loss-timeout", opts.loss_timeout_s)
        params = load_params(opts.params_file)
        cons = load_constraints(opts.constraints_file)
        man = get_manoeuvre(opts.manoeuvre, opts.manoeuvres_file)
        self.duration_s = (_positive("--duration", opts.duration_s) if opts.duration_s is not None
                           else man.duration_s + opts.loss_timeout_s + 0.5)  # fmt: skip
        self.target = man.target_position()
        self.bp = BatteryParams.from_params(params)
        self.pm = PowerModule.from_params(params).replace(rate_hz=float(opts.battery_rate_hz))
        x0 = man.x0(params)
        dt = 1.0 / opts.plant_rate_hz
        u0 = np.clip(hover_trim(param_vector(params)), cons.u_lower, cons.u_upper)
        sanitise = CommandSanitiser(cons.u_lower, cons.u_upper, u0)
        rest_v = self.bp.n_series * float(thevenin.ocv_cell_v(float(x0[ISOC]), self.bp))
        hold = CascadedPID(params, cons, delay_s=params.input_delay_s, control_rate_hz=50.0)
        line = DelayLine(sanitise.last.copy(), params.input_delay_s)
        wind = (man.wind_model() or Wind()).sampler(dt, opts.seed)
        stream = SampleStream(self.pm, 0.0, seed=opts.seed)
        self.p = _Plant(x0.copy(), Plant(params), line, sanitise, wind, stream, rest_v, hold, dt)
        self.off = OffboardState(loss_timeout_s=opts.loss_timeout_s)
        self.log: list[tuple] = []  # battery samples: t_s, voltage_v, current_a, published
        self.counts = {"odometry": 0, "battery_status": 0, "received": 0, "dropped_in": 0,
                       "dropped_out": 0, "late_ticks": 0}  # fmt: skip
        self._servos = np.full(8, np.nan)
        self._motors = np.full(12, np.nan)
        self._engaged_mono: float | None = None

    # ----------------------------------------------------------------------------------------
    def dropped(self) -> bool:
        """The dropout is on (at the plant's present time)."""
        d = self.drop
        return d is not None and self._engaged_mono is not None and d[0] <= self.p.t < sum(d)

    def _receive(self, link, rec) -> None:
        """The offboard stream received since the last tick (dropped during a dropout)."""
        for name in ("OffboardControlMode", "ActuatorServos", "ActuatorMotors"):
            for t_arr, s in link.take(name):
                self.counts["received"] += 1
                if self.dropped():
                    self.counts["dropped_in"] += 1
                    continue
                if rec is not None:
                    rec.add(name, s)
                if name == "OffboardControlMode":
                    if S.direct_actuator(s):
                        self.off.heartbeat(t_arr)
                    continue
                if name == "ActuatorServos":
                    self._servos = np.asarray(s.control, float)
                else:
                    self._motors = np.asarray(s.control, float)
                self.off.setpoint(t_arr)
                if self.off.mode == OFFBOARD:
                    self._command(t_arr - self._engaged_mono)

    def _command(self, t_plant: float) -> None:
        """The setpoints held now, as a command entering the delay line at ``t_plant``."""
        from .mixer import to_inputs

        u, _ = self.p.sanitise(to_inputs(self._servos, self._motors))
        self.p.line.push(max(t_plant, self.p.t - self.p.dt), u)

    def _modes(self, now: float) -> None:
        """The offboard logic at ``now``; engagement starts the plant's clock."""
        from ..control.reference import SetPoint
        from ..vehicle import quaternion as quat
        from ..vehicle.model import IP, IQ

        before = self.off.mode
        mode = self.off.update(now)
        if mode == OFFBOARD and before != OFFBOARD:
            if self._engaged_mono is None:
                self._engaged_mono = now
            self._command(now - self._engaged_mono)
        elif mode == FAILSAFE and before != FAILSAFE:
            x = self.p.x
            yaw = float(quat.to_euler(x[IQ])[2])
            self.p.hold_ref = SetPoint(tuple(float(v) for v in x[IP]), yaw)
            self.p.hold.handover(self.p.line.applied, x.copy(), self.p.t, self.p.hold_ref)

    def _step_plant(self, k: int) -> tuple[float, float]:
        """One plant step (frozen before engagement); the pack's (voltage, current)."""
        p = self.p
        if self._engaged_mono is None:
            return p.rest_v, 0.0
        if self.off.mode == FAILSAFE and k % 4 == 0:  # the vehicle's own hold at 50 Hz
            u, _ = p.hold.step(p.t, p.x.copy(), p.hold_ref)
            u, _ = p.sanitise(u)
            p.line.push(p.t, u)
        for h, u in p.line.segments(p.t, p.t + p.dt):
            p.x = p.plant.advance(p.x, u, p.wind_v, h)
        p.plant.settle(p.x)
        p.t += p.dt
        p.wind_v = p.wind()
        cur, volt = p.plant.outputs(p.x, p.line.applied, p.wind_v)
        return volt, cur

    def _publish(self, link, rec, now: float, t_rel: float, volt: float, cur: float,
                 odometry: bool) -> None:  # fmt: skip
        """The power module's arrived samples and (``odometry``) the state, unless dropped."""
        p, silent = self.p, self.dropped()
        p.stream.feed(t_rel, volt, cur)
        for tk, v, i in p.stream.arrived(t_rel):
            p.discharged_mah += i * (1.0 / self.pm.rate_hz) / 3.6
            t_us = S.now_us(self._t0 + tk)
            self.log.append((t_us * 1e-6, v, i, not silent))
            if silent:
                self.counts["dropped_out"] += 1
                continue
            s = S.battery(t_us, v, i, p.discharged_mah, self.bp.n_series,
                          self.bp.capacity_ah * 1e3)  # fmt: skip
            link.write("BatteryStatus", s)
            self.counts["battery_status"] += 1
            if rec is not None:
                rec.add("BatteryStatus", s)
        if odometry and not silent:
            s = S.odometry(p.x, S.now_us(now))
            link.write("VehicleOdometry", s)
            self.counts["odometry"] += 1
            if rec is not None:
                rec.add("VehicleOdometry", s)
        elif odometry:
            self.counts["dropped_out"] += 1

    # ----------------------------------------------------------------------------------------
    def serve(self, link, rec=None) -> dict:
        """Run in real time until ``duration_s`` of plant time after engagement; an offboard
        stream that never engages within ``wait_s`` is an InputError. Returns the summary."""
        opts, p = self.opts, self.p
        self._domain = link.domain_id
        every = max(1, int(round(opts.plant_rate_hz / opts.odometry_rate_hz)))
        self._t0 = time.monotonic()
        k = 0
        while True:
            tick = self._t0 + k * p.dt
            now = time.monotonic()
            if now < tick:
                time.sleep(tick - now)
                now = time.monotonic()
            elif now - tick > p.dt:
                self.counts["late_ticks"] += 1
            self._receive(link, rec)
            self._modes(now)
            volt, cur = self._step_plant(k)
            self._publish(link, rec, now, tick - self._t0 + p.dt, volt, cur, k % every == 0)
            k += 1
            if self._engaged_mono is not None and p.t >= self.duration_s - 1e-9:
                break
            if self._engaged_mono is None and now - self._t0 > opts.wait_s:
                raise InputError(self._no_stream_message())
        return self.summary()

    def _no_stream_message(self) -> str:
        why = "; ".join(e for _, e in self.off.events) or "no heartbeat received"
        return (
            f"no offboard stream engaged within {self.opts.wait_s:g} s on "
            f"rt/fmu/in/offboard_control_mode (DDS domain {self._domain}): {why}"
        )

    def summary(self) -> dict:
        """The vehicle's record: final position error (the plant's truth) [m], the offboard
        events (times [s] of plant time), message counts."""
        from ..vehicle.model import IP, ISOC

        t0 = self._engaged_mono
        err = float(np.linalg.norm(self.p.x[IP] - self.target))
        return {
            "final_position_error_m": err,
            "final_position_m": [float(v) for v in self.p.x[IP]],
            "final_soc_pct": float(self.p.x[ISOC]),
            "plant_time_s": self.p.t,
            "energy_wh": self.p.plant.energy_j / 3600.0,
            "offboard_events": [
                {"t_s": round(t - t0, 4) if t0 is not None else None, "event": e}
                for t, e in self.off.events
            ],  # fmt: skip
            "failsafe": any(e.startswith("offboard lost") for _, e in self.off.events),
            "messages": dict(self.counts),
            "battery_rate_hz": self.pm.rate_hz,
            "drop_stream": list(self.drop) if self.drop else None,
        }

    def battery_log(self):
        """The power module's samples as a DataFrame: ``t_s`` [s] (the link's timestamp),
        ``voltage_v``, ``current_a``, ``published`` (False: lost in the dropout)."""
        import pandas as pd

        return pd.DataFrame(self.log, columns=["t_s", "voltage_v", "current_a", "published"])


def serve(opts: SitlOptions) -> dict:
    """Check every input and build the vehicle of ``opts``, then :func:`run_vehicle`."""
    from .bag import Recorder
    from .dds import check_domain
    from .realtime import check_priority

    check_domain(opts.domain_id)
    check_priority(opts.priority)
    if opts.log is not None and str(opts.log) == str(opts.record):
        raise InputError("--log and --record: expected two different paths")
    rec = Recorder(opts.record) if opts.record else None
    return run_vehicle(Vehicle(opts), rec)


def run_vehicle(vehicle: Vehicle, rec=None) -> dict:
    """Serve ``vehicle`` on the DDS link, write the bag and the battery log (atomically);
    returns the summary (with the paths written)."""
    from .dds import Link
    from .realtime import freeze_heap, set_priority

    opts = vehicle.opts
    scheduler = set_priority(opts.priority)
    link = Link(opts.domain_id, "vehicle")
    freeze_heap()
    out = vehicle.serve(link, rec)
    out["scheduler"] = scheduler
    out["state"] = {WAITING: "never engaged"}.get(vehicle.off.mode, vehicle.off.mode)
    if rec is not None:
        out["record"] = str(rec.write())
    if opts.log is not None:
        from ..io.atomic import write_csv

        out["log"] = str(write_csv(opts.log, vehicle.battery_log()))
    return out
