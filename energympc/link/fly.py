"""``energympc fly``: the supervised controller in real time at 50 Hz against a vehicle on the
DDS link (``energympc sitl``, or PX4 through its uXRCE-DDS agent).

The controller is the one the studies fly (:func:`energympc.simulation.flight.build_controller`:
the energy-aware NMPC under the supervisor with the PID fallback, its voltage limit widened by
the battery estimate's margin), and the battery observer of
:mod:`energympc.simulation.battery_estimate` runs on the received ``battery_status``
(:class:`.inbox.ReceivedSamples` in place of the simulated power module). Until the supervisor
is exported to C this is the Python supervised controller, the same object the simulator drives;
each period runs as :func:`energympc.simulation.simulate` runs it:

    measure (newest odometry + the battery estimate) -> supervisor.step -> publish

What the link does wrong reaches the supervisor as the faults it already knows:

- stream loss and stale odometry (none received for ``stale_s``), or a malformed newest
  sample: the estimate is non-finite (its ``nonfinite_state``): it dead-reckons, falls back
  to the PID and re-arms once the estimate is back and the plans agree;
- a period that starts late (the host was busy, the last period overran): the lateness is
  added to the NMPC's computation time (:class:`PeriodLatency`), so that past the deadline
  the supervisor counts a ``deadline_miss`` and falls back.

A deadline miss in the summary is a period whose work (from its scheduled start to the last
message sent) took longer than the period; periods skipped because the loop woke more than a
period late count as missed. Before the flight the companion streams the offboard heartbeat for
``preroll_s`` (the vehicle engages only on a stream faster than 2 Hz) while the battery samples
of the vehicle at rest reach the estimator; step 0 (with the NMPC's untimed pre-flight solve)
is computed from the waiting vehicle, and its command, published, starts the flight's clock.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from . import samples as S
from .inbox import Inbox, wait_for_vehicle


@dataclass(frozen=True)
class FlyOptions:
    """The flight: manoeuvre on the parameter files, the battery estimator, the energy weight
    (None: the studies' default), DDS domain, how long to wait for a vehicle [s], odometry
    older than ``stale_s`` [s] is stale, the heartbeat before the flight [s], the bag."""

    manoeuvre: str = "relocate_2m"
    manoeuvres_file: str | None = None
    params_file: str | None = None
    constraints_file: str | None = None
    battery_estimate: str = "ekf"
    w_energy: float | None = None
    domain_id: int = 0
    timeout_s: float = 10.0
    duration_s: float | None = None
    stale_s: float = 0.05
    preroll_s: float = 1.0
    control_rate_hz: float = 50.0
    record: str | None = None
    priority: int = 0


class PeriodLatency:
    """The NMPC with the period's late start [ms] (``late_ms``, set by the loop) added to its
    computation time, as an injected latency is (:class:`energympc.simulation.faults.
    LatencySpikes`): the supervisor's deadline check then sees the whole delay since the
    period's scheduled start."""

    def __init__(self, inner):
        self.inner, self.name, self.late_ms = inner, getattr(inner, "name", "nmpc"), 0.0

    def __getattr__(self, name):
        if name in ("inner", "late_ms"):
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reset(self, x0, t0=0.0):
        self.inner.reset(x0, t0)

    def step(self, t, x, reference):
        u, info = self.inner.step(t, x, reference)
        info = dict(info or {})
        if self.late_ms > 0:
            info["injected_latency_ms"] = info.get("injected_latency_ms", 0.0) + self.late_ms
            info["solve_ms"] = float(info.get("solve_ms", 0.0)) + self.late_ms
        return u, info


def _check(opts: FlyOptions) -> None:
    from ..estimation import ESTIMATORS

    if opts.battery_estimate not in ESTIMATORS:
        raise InputError(f"--battery-estimate: expected one of {', '.join(ESTIMATORS)} (the "
                         f"link carries no truth), got {opts.battery_estimate!r}")  # fmt: skip
    for name, v in (
        ("--timeout", opts.timeout_s),
        ("--stale", opts.stale_s),
        ("--duration", opts.duration_s if opts.duration_s is not None else 1.0),
    ):
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise InputError(f"{name}: expected a number of seconds > 0, got {v!r}")


class Companion:
    """The controller's side of the link: :meth:`fly` runs a flight, :attr:`rows` its
    periods."""

    def __init__(self, opts: FlyOptions, link, recorder, req, prep):
        from ..simulation.battery_estimate import BatteryObserver
        from ..simulation.flight import build_controller

        self.opts, self.link, self.rec, self.prep = opts, link, recorder, prep
        self.period_s = 1.0 / opts.control_rate_hz
        self.inbox = Inbox(link, recorder)
        self.observer = BatteryObserver(opts.battery_estimate, self.prep.params)
        self.observer.stream = self.inbox.battery  # the received samples, not a simulation
        self.ctrl = build_controller(req, prep, self.observer)
        self.timed = PeriodLatency(self.ctrl.primary)
        self.ctrl.primary = self.timed
        self.rows: list[dict] = []
        self.missed = 0

    def _publish(self, now: float, u=None) -> None:
        samples = [("OffboardControlMode", S.offboard(S.now_us(now)))]
        if u is not None:
            sv, mo = S.actuators(u, S.now_us(now), int(self.inbox.x_sample_us))
            samples += [("ActuatorServos", sv), ("ActuatorMotors", mo)]
        for name, s in samples:
            self.link.write(name, s)
            if self.rec is not None:
                self.rec.add(name, s)

    def _measure(self, t: float, now: float) -> tuple[np.ndarray, str]:
        from ..vehicle.layout import NX

        w = time.monotonic()
        self.inbox.poll(t)
        self._poll_ms = (time.monotonic() - w) * 1e3
        x, why = self.inbox.state(now, self.opts.stale_s)
        x = np.full(NX, np.nan) if x is None else x.copy()
        return self.observer.measure(t, x), why

    def preroll(self) -> None:
        """The heartbeat for ``preroll_s`` at the control rate, the battery samples coming in."""
        t_end = time.monotonic() + self.opts.preroll_s
        self.inbox.t0_s = t_end  # provisional origin (the samples before it are the pre-roll)
        while (now := time.monotonic()) < t_end:
            self._publish(now)
            self.inbox.poll()
            time.sleep(self.period_s)

    def _period(self, k: int, tick: float, ref) -> None:
        now = time.monotonic()
        t = k * self.period_s
        x, why = self._measure(t, now)
        self.timed.late_ms = max(time.monotonic() - tick, 0.0) * 1e3 if k else 0.0
        w = time.monotonic()
        u, info = self.ctrl.step(t, x, ref)
        w_step = time.monotonic()
        if k == 0:  # the flight's clock starts with the first command
            self.inbox.t0_s, tick = w_step, w_step
        self._publish(w_step, u)
        end = time.monotonic()
        self.rows.append({
            "t_s": t, "mode": info.get("mode", ""), "status": str(info.get("status", "")),
            "link": why, "late_ms": (now - tick) * 1e3, "measure_ms": (w - now) * 1e3,
            "poll_ms": self._poll_ms, "supervisor_ms": float(info.get("supervisor_ms", np.nan)),
            "step_ms": (w_step - w) * 1e3, "publish_ms": (end - w_step) * 1e3,
            "work_ms": (end - tick) * 1e3, "pn_m": x[6], "pe_m": x[7], "pd_m": x[8],
        })  # fmt: skip

    def fly(self) -> None:
        """Step 0 from the waiting vehicle, then the periods at the control rate in real time."""
        ref = self.prep.reference
        n = int(round(self.prep.duration_s / self.period_s))
        x0, why = self._measure(0.0, time.monotonic())
        if why:
            raise InputError(f"rt/fmu/out/vehicle_odometry: {why.replace('_', ' ')} when the "
                             "flight was to start (the vehicle left the link?)")  # fmt: skip
        self.ctrl.reset(x0, 0.0)
        self._period(0, time.monotonic(), ref)
        t0 = self.inbox.t0_s
        k = 1
        while k <= n:
            tick = t0 + k * self.period_s
            now = time.monotonic()
            if now < tick:
                time.sleep(tick - now)
            elif now - tick > self.period_s:  # woke a period late or more: those are lost
                skip = int((now - tick) // self.period_s)
                self.missed += skip
                k += skip
                continue
            self._period(k, tick, ref)
            k += 1
        self.inbox.poll(n * self.period_s)

    def summary(self) -> dict:
        """The flight's figures (``final_position_error_m`` from the newest odometry)."""
        import pandas as pd

        from ..simulation.flight import json_safe

        rows = pd.DataFrame(self.rows)
        flown = rows.iloc[1:]
        target = self.prep.reference.position(self.prep.duration_s)
        x = self.inbox.x
        err = float(np.linalg.norm(x[6:9] - target)) if x is not None else math.nan
        over = int((flown["work_ms"] > self.period_s * 1e3).sum()) + self.missed
        periods = len(flown) + self.missed
        modes = rows["mode"].tolist()
        pairs = list(zip(modes, modes[1:], strict=False))
        events = self.ctrl.events(self.prep.duration_s) if hasattr(self.ctrl, "events") else []
        est = self.observer.rows[-1][1] if self.observer.rows else math.nan
        return json_safe({
            "manoeuvre": self.opts.manoeuvre,
            "controller": getattr(self.ctrl, "name", "supervised nmpc") + " (Python)",
            "final_position_error_m": err,
            "final_position_m": [float(v) for v in x[6:9]] if x is not None else None,
            "deadline_miss_fraction": over / max(periods, 1),
            "deadline_misses": over, "periods": periods, "periods_skipped": self.missed,
            "supervisor_deadline_misses": int(getattr(self.ctrl, "deadline_misses", 0)),
            "fallbacks": sum(1 for a, b in pairs if a == "nmpc" and b == "fallback"),
            "rearms": sum(1 for a, b in pairs if a == "fallback" and b == "nmpc"),
            "fallback_events": [e for e in events if e["mode"] == "fallback"],
            "link_faulty_periods": int((flown["link"] != "").sum()),
            "link_events": self.inbox.events,
            "received": dict(self.inbox.counts),
            "soc_estimate_final_pct": est, "battery_estimate": self.opts.battery_estimate,
            **{f"{c}_median": float(flown[c].median()) for c in
               ("work_ms", "late_ms", "measure_ms", "poll_ms", "step_ms", "supervisor_ms",
                "publish_ms")},
            "work_ms_p99": float(np.percentile(flown["work_ms"], 99)),
            "work_ms_max": float(flown["work_ms"].max()),
            "step_ms_max": float(flown["step_ms"].max()),
            "load_average_1min": os.getloadavg()[0],
            "control_rate_hz": self.opts.control_rate_hz,
        })  # fmt: skip


def _foreign_writers(link) -> list[dict]:
    """The peers seen publishing another type on a vehicle topic (they never reached the
    controller: DDS matches a reader only with its own type)."""
    from . import px4_msgs as P

    out = []
    for topic, types in link.peer_types().items():
        want = next(m.dds_type for m in P.MESSAGES.values() if m.dds_topic == topic)
        out += [{"t_s": None, "event": f"{topic}: a peer publishes type '{t}', expected "
                 f"'{want}' (ignored)"} for t in sorted(types) if t != want]  # fmt: skip
    return out


def request(opts: FlyOptions):
    """The :class:`~energympc.simulation.flight.FlightRequest` of ``opts`` on the deadline clock
    "wall" (real time), and its prepared inputs (files loaded and checked)."""
    from ..simulation.flight import FlightRequest, prepare_flight
    from ..simulation.plant_options import PlantOptions

    req = FlightRequest(manoeuvre=opts.manoeuvre, manoeuvres_file=opts.manoeuvres_file,
                        params_file=opts.params_file, constraints_file=opts.constraints_file,
                        duration_s=opts.duration_s, battery_estimate=opts.battery_estimate,
                        w_energy=opts.w_energy, clock="wall",
                        plant=PlantOptions(control_rate_hz=opts.control_rate_hz))  # fmt: skip
    return req, prepare_flight(req)


def fly(opts: FlyOptions) -> dict:
    """Check every input, then :func:`run_flight`; returns the summary."""
    from .bag import Recorder
    from .dds import check_domain
    from .realtime import check_priority

    _check(opts)
    check_domain(opts.domain_id)
    check_priority(opts.priority)
    rec = Recorder(opts.record) if opts.record else None
    req, prep = request(opts)
    return run_flight(opts, req, prep, rec)


def run_flight(opts: FlyOptions, req, prep, rec) -> dict:
    """Wait for the vehicle, build the controller, fly, write the bag; returns the summary."""
    from .dds import Link
    from .realtime import freeze_heap, set_priority

    scheduler = set_priority(opts.priority)
    link = Link(opts.domain_id, "companion")
    load0 = os.getloadavg()[0]
    probe = Inbox(link)  # nothing recorded before the flight is built
    wait_for_vehicle(probe, opts.timeout_s, link.domain_id)
    comp = Companion(opts, link, rec, req, prep)
    comp.inbox.offset_s = probe.offset_s
    freeze_heap()
    comp.preroll()
    comp.fly()
    out = comp.summary()
    out["link_events"] += _foreign_writers(link)
    out["load_average_1min_start"] = load0
    out["scheduler"] = scheduler
    if rec is not None:
        out["record"] = str(rec.write())
        out["recorded"] = rec.counts()
    return out
