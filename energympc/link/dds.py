"""The DDS link (Cyclone DDS) on the ROS 2 names of the PX4 topics, as the uXRCE-DDS bridge
of PX4 v1.15 serves them to a ROS 2 companion computer:

    out of the vehicle:  rt/fmu/out/vehicle_odometry, rt/fmu/out/battery_status
    into the vehicle:    rt/fmu/in/offboard_control_mode, rt/fmu/in/actuator_motors,
                         rt/fmu/in/actuator_servos

with the px4_msgs types of :mod:`.px4_msgs`. Why Cyclone DDS: it is what ROS 2's default RMW
speaks, so the ROS 2 topic and type names interoperate with ``ros2 topic echo`` and the PX4
agent, it installs from PyPI with its C library inside the wheel, and it needs no broker
(Zenoh would need a router or a bridge to reach ROS 2 nodes).

Loopback only: unless the user has set ``CYCLONEDDS_URI``, :func:`ensure_loopback` sets the
configuration of ``shared/design/dds-loopback.md`` (the ``lo`` interface, no multicast,
127.0.0.1 the only peer) before the first participant exists. The QoS is PX4's for its bridge
topics: best effort, volatile, keep last; a reader keeps the last ``READER_DEPTH`` samples so
that one that polls at 50 Hz misses none of a 100 Hz stream.
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque

from ..errors import InputError
from . import px4_msgs as P

LOOPBACK_URI = (
    '<CycloneDDS><Domain><General><Interfaces><NetworkInterface name="lo"/></Interfaces>'
    "<AllowMulticast>false</AllowMulticast></General><Discovery><Peers><Peer "
    'address="127.0.0.1"/></Peers><ParticipantIndex>auto</ParticipantIndex></Discovery>'
    "</Domain></CycloneDDS>"
)
READER_DEPTH = 64
OUT = (P.VEHICLE_ODOMETRY, P.BATTERY_STATUS)  # what the vehicle publishes
IN = (P.OFFBOARD_CONTROL_MODE, P.ACTUATOR_MOTORS, P.ACTUATOR_SERVOS)  # what it takes


def ensure_loopback() -> str:
    """The Cyclone DDS configuration in force: the user's ``CYCLONEDDS_URI``, else the
    loopback one (set in this process's environment, read by the library at its first
    participant)."""
    if not os.environ.get("CYCLONEDDS_URI"):
        os.environ["CYCLONEDDS_URI"] = LOOPBACK_URI
    return os.environ["CYCLONEDDS_URI"]


def check_domain(domain_id) -> int:
    """A DDS domain id: an integer in [0, 232] (the range the RTPS port mapping allows); None:
    ``ROS_DOMAIN_ID`` when set (as a ROS 2 node would), else 0."""
    if domain_id is None:
        text = os.environ.get("ROS_DOMAIN_ID", "").strip()
        try:
            domain_id = int(text) if text else 0
        except ValueError:
            raise InputError(f"ROS_DOMAIN_ID: expected an integer DDS domain id in [0, 232], "
                             f"got {text!r}") from None  # fmt: skip
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not 0 <= domain_id <= 232:
        raise InputError(f"--domain: expected an integer DDS domain id in [0, 232], got "
                         f"{domain_id!r}")  # fmt: skip
    return domain_id


class Link:
    """One end of the link on DDS domain ``domain_id``: ``side`` "vehicle" publishes ``OUT``
    and takes ``IN``, "companion" the reverse. :meth:`write` publishes a sample; :meth:`take`
    returns ``(receive time [s, time.monotonic], sample)`` pairs of a topic received since the
    last call (the vehicle stamps them on arrival, in the DDS receive thread, so that a command
    enters the plant when it arrived and not when the plant loop next looked)."""

    def __init__(self, domain_id: int, side: str):
        ensure_loopback()
        try:
            import cyclonedds  # noqa: F401  (the base install has it: pyproject's dependencies)
        except ImportError:
            raise InputError("--link dds: the Python package cyclonedds is not installed "
                             "(pip install cyclonedds==11.0.1)") from None  # fmt: skip
        from cyclonedds.core import Listener, Policy, Qos
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        if side not in ("vehicle", "companion"):
            raise ValueError(f"Link: side 'vehicle' or 'companion', got {side!r}")
        self.domain_id, self.side = check_domain(domain_id), side
        try:
            self.dp = DomainParticipant(self.domain_id)
        except Exception as e:  # the library's own errors: a bad CYCLONEDDS_URI, no interface
            raise InputError(f"CYCLONEDDS_URI: cannot start DDS on domain {domain_id} "
                             f"({e.__class__.__name__}: {e})") from None  # fmt: skip
        rep = Policy.DataRepresentation(use_cdrv0_representation=True)  # XCDR1, as ROS 2
        wq = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1), rep)
        rq = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(READER_DEPTH), rep)
        pub, sub = (OUT, IN) if side == "vehicle" else (IN, OUT)
        self.writers = {m.name: DataWriter(self.dp, Topic(self.dp, m.dds_topic,
                                                          P.dds_type(m.name)), qos=wq)
                        for m in pub}  # fmt: skip
        self._lock = threading.Lock()
        self._queues: dict[str, deque] = {m.name: deque() for m in sub}
        self.readers = {}
        for m in sub:
            listener = Listener(on_data_available=self._stamp(m.name)) if side == "vehicle" \
                else None  # fmt: skip
            topic = Topic(self.dp, m.dds_topic, P.dds_type(m.name))
            self.readers[m.name] = DataReader(self.dp, topic, qos=rq, listener=listener)
        self._pubs = None

    def _stamp(self, name: str):
        queue, lock, kind = self._queues[name], self._lock, P.dds_type(name)

        def on_data_available(reader):
            t = time.monotonic()
            samples = [s for s in reader.take(N=READER_DEPTH) if isinstance(s, kind)]
            with lock:
                queue.extend((t, s) for s in samples)

        return on_data_available

    def write(self, name: str, sample) -> None:
        self.writers[name].write(sample)

    def take(self, name: str) -> list[tuple[float, object]]:
        """The samples of ``name`` received since the last call, oldest first."""
        if self.side == "companion":
            t, kind = time.monotonic(), P.dds_type(name)
            # a writer that leaves shows as an invalid sample (its instance's state): no data
            return [(t, s) for s in self.readers[name].take(N=READER_DEPTH) if isinstance(s, kind)]
        with self._lock:
            out = list(self._queues[name])
            self._queues[name].clear()
        return out

    def matched(self, name: str) -> bool:
        """Whether a writer of the right type and layout feeds the reader of ``name``."""
        return bool(self.readers[name].get_matched_publications())

    def peer_types(self) -> dict[str, set[str]]:
        """Topic -> the type names of the writers (of any peer) seen on the topics this end
        reads: a type name that is not the px4_msgs one is a wrong type on the topic."""
        from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication

        if self._pubs is None:
            self._pubs = BuiltinDataReader(self.dp, BuiltinTopicDcpsPublication)
        wanted = {P.MESSAGES[n].dds_topic for n in self.readers}
        out: dict[str, set[str]] = {}
        for pub in self._pubs.read(N=256):
            if pub.topic_name in wanted:
                out.setdefault(pub.topic_name, set()).add(pub.type_name)
        return out
