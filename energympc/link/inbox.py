"""What the companion computer receives from the vehicle (``energympc fly``): the newest valid
odometry and its age, the battery samples for the estimator, the malformed samples (logged),
and the check that a vehicle is there before a flight (:func:`wait_for_vehicle`).

The vehicle's clock: a sample's ``timestamp`` [us] is on the vehicle's clock. The offset to the
companion's monotonic clock is the smallest (receive time - ``timestamp_sample``) of the
odometry seen so far (the transport's latency is in it: well under a millisecond on loopback),
so that the two ends need not share a clock.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import InputError
from . import px4_msgs as P
from . import samples as S

ODOM, BATT = "VehicleOdometry", "BatteryStatus"
MATCH_GRACE_S = 1.5  # a writer of the right type name not matched after this: another layout


class ReceivedSamples:
    """The battery samples received, as the observer's sample stream
    (:class:`~energympc.simulation.battery_estimate.BatteryObserver` reads ``arrived(t)``):
    ``(t_s, voltage_v, current_a)`` on the flight's clock, in arrival order."""

    def __init__(self):
        self._new: list[tuple[float, float, float]] = []

    def add(self, t_s: float, voltage_v: float, current_a: float) -> None:
        self._new.append((t_s, voltage_v, current_a))

    def arrived(self, t_s: float) -> list[tuple[float, float, float]]:
        """Every sample received since the last call (they have all arrived by now)."""
        out, self._new = self._new, []
        return out


class Inbox:
    """The vehicle's topics as received: :meth:`poll` takes what came since the last call."""

    def __init__(self, link, recorder=None):
        self.link, self.rec = link, recorder
        self.offset_s = math.inf  # companion monotonic - vehicle clock [s]
        self.x: np.ndarray | None = None  # the newest valid odometry's state
        self.x_rx_s = -math.inf  # when it was received [s, monotonic]
        self.x_sample_us = 0
        self.newest_bad = ""  # the newest odometry sample was malformed: why
        self.battery = ReceivedSamples()
        self.t0_s = 0.0  # the flight's time origin [s, monotonic]
        self.events: list[dict] = []  # malformed samples, in flight
        self.counts = {"odometry": 0, "battery_status": 0, "malformed": 0}
        self.battery_seen = 0

    def flight_time(self, vehicle_us: int) -> float:
        """A vehicle timestamp [us] on the flight's clock [s]."""
        return vehicle_us * 1e-6 + self.offset_s - self.t0_s

    def poll(self, t_flight: float | None = None) -> None:
        """Take the new samples; a malformed one raises (before a flight, ``t_flight`` None)
        or is logged as an event at ``t_flight``."""
        for rx, s in self.link.take(ODOM):
            self.counts["odometry"] += 1
            if self.rec is not None:
                self.rec.add(ODOM, s)
            x, why = S.state_of(s)
            if x is None:
                self._malformed(ODOM, why, t_flight)
                self.newest_bad = why
                continue
            self.offset_s = min(self.offset_s, rx - int(s.timestamp_sample) * 1e-6)
            self.x, self.x_rx_s, self.x_sample_us, self.newest_bad = x, rx, s.timestamp_sample, ""
        for _, s in self.link.take(BATT):
            self.counts["battery_status"] += 1
            if self.rec is not None:
                self.rec.add(BATT, s)
            r, why = S.reading_of(s)
            if r is None:
                self._malformed(BATT, why, t_flight)
                continue
            self.battery_seen += 1
            if math.isfinite(self.offset_s):
                self.battery.add(self.flight_time(r[0]), r[1], r[2])

    def _malformed(self, name: str, why: str, t_flight: float | None) -> None:
        self.counts["malformed"] += 1
        msg = P.MESSAGES[name]
        text = f"{msg.dds_topic}: malformed {msg.name} ({P.PX4_RELEASE}): {why}"
        if t_flight is None:
            raise InputError(text)
        self.events.append({"t_s": round(t_flight, 4), "event": text})

    def state(self, now_s: float, stale_s: float) -> tuple[np.ndarray | None, str]:
        """(the odometry's state, "") or (None, why not: stale, malformed, none yet)."""
        if self.newest_bad:
            return None, "malformed_odometry"
        if self.x is None:
            return None, "no_odometry"
        if now_s - self.x_rx_s > stale_s:
            return None, "stale_odometry"
        return self.x, ""


def _wrong_types(link) -> None:
    """A peer publishing another type on a vehicle topic is an InputError."""
    for topic, types in link.peer_types().items():
        msg = next(m for m in P.MESSAGES.values() if m.dds_topic == topic)
        wrong = sorted(t for t in types if t != msg.dds_type)
        if wrong:
            raise InputError(f"{topic}: a peer publishes type '{wrong[0]}', expected "
                             f"'{msg.dds_type}' (px4_msgs {P.PX4_RELEASE})")  # fmt: skip


def _other_layout(link, seen_s: dict, now: float) -> None:
    """A writer with the px4_msgs type name that the reader never matched has another layout
    (XTypes found it not assignable: e.g. another PX4 release's message)."""
    types = link.peer_types()
    for name in (ODOM, BATT):
        msg = P.MESSAGES[name]
        if msg.dds_type in types.get(msg.dds_topic, ()) and not link.matched(name):
            first = seen_s.setdefault(name, now)
            if now - first > MATCH_GRACE_S:
                raise InputError(f"{msg.dds_topic}: a peer publishes '{msg.dds_type}' with a "
                                 f"layout that is not px4_msgs {P.PX4_RELEASE}'s (another PX4 "
                                 "release?)")  # fmt: skip


def wait_for_vehicle(inbox: Inbox, timeout_s: float, domain_id: int) -> None:
    """Until a valid odometry sample and a valid battery sample have arrived; none within
    ``timeout_s`` [s], a wrong type or layout on the topics or a malformed sample: a one-line
    InputError."""
    t_start = time.monotonic()
    seen: dict = {}
    while True:
        now = time.monotonic()
        _wrong_types(inbox.link)
        _other_layout(inbox.link, seen, now)
        inbox.poll()
        if inbox.x is not None and inbox.battery_seen:
            return
        if now - t_start > timeout_s:
            missing = [
                P.MESSAGES[n].dds_topic
                for n, ok in ((ODOM, inbox.x is not None), (BATT, inbox.battery_seen > 0))
                if not ok
            ]
            raise InputError(f"no vehicle on the link: nothing valid on {' and '.join(missing)} "
                             f"within {timeout_s:g} s (DDS domain {domain_id}; is 'energympc "
                             "sitl' or the PX4 agent running on that domain?)")  # fmt: skip
        time.sleep(0.02)
