"""The SITL vehicle (energympc/link/sitl.py) in this process on a stand-in link: its rates, its
engagement rule, the dropout; the DDS transport itself is tests/test_link_e2e.py's."""

import time

import numpy as np
import pytest

from energympc.errors import InputError
from energympc.link import samples as S
from energympc.link.sitl import SitlOptions, Vehicle


class _Link:
    """The companion's side, in the vehicle's loop: heartbeats every ``beat_s`` seconds and a
    hover command with each; keeps what the vehicle publishes."""

    domain_id = 0

    def __init__(self, beat_s: float, command=(0.0, 0.0, 0.55, 0.0), stop_s: float = 1e9):
        self.beat_s, self.command, self.stop_s = beat_s, command, stop_s
        self.next = self.stop = None  # from the vehicle's first look
        self.sent: dict[str, list] = {"VehicleOdometry": [], "BatteryStatus": []}
        self._due: list = []

    def take(self, name):
        now = time.monotonic()
        if self.next is None:
            self.next, self.stop = now, now + self.stop_s
        if name == "OffboardControlMode" and self.stop > now >= self.next:
            self.next += self.beat_s
            sv, mo = S.actuators(self.command, S.now_us(now), 0)
            self._due = [("ActuatorServos", sv), ("ActuatorMotors", mo)]
            return [(now, S.offboard(S.now_us(now)))]
        out = [(now, s) for n, s in self._due if n == name]
        self._due = [(n, s) for n, s in self._due if n != name]
        return out

    def write(self, name, sample):
        self.sent[name].append(sample)


def test_rates_engagement_and_dropout():
    opts = SitlOptions(battery_rate_hz=20.0, duration_s=1.0, drop_stream=(0.4, 0.2))
    veh = Vehicle(opts)
    link = _Link(beat_s=0.02)
    out = veh.serve(link)
    assert out["offboard_events"][0] == {"t_s": 0.0, "event": "offboard engaged"}
    odo = np.array([s.timestamp for s in link.sent["VehicleOdometry"]]) * 1e-6
    bat = np.array([s.timestamp for s in link.sent["BatteryStatus"]]) * 1e-6
    assert np.median(np.diff(odo)) == pytest.approx(0.01, abs=1e-3)  # 100 Hz
    gaps = np.diff(bat)
    assert np.median(gaps) == pytest.approx(0.05, abs=1e-6)  # stamped when taken: 20 Hz
    # the 0.2 s dropout: 4 samples lost (3 or 5 when one arrives within its jitter of an edge)
    assert 0.19 < gaps.max() < 0.31
    assert out["messages"]["dropped_out"] > 0 and out["messages"]["dropped_in"] > 0
    log = veh.battery_log()
    assert 3 <= (~log["published"]).sum() <= 5 and log["published"].sum() == len(bat)
    assert out["plant_time_s"] == pytest.approx(1.0, abs=1e-9)


def test_a_stream_slower_than_2_hz_is_refused():
    veh = Vehicle(SitlOptions(wait_s=1.6))
    with pytest.raises(InputError, match="offboard refused: heartbeat 1.2 Hz") as e:
        veh.serve(_Link(beat_s=0.8))
    assert "\n" not in str(e.value)


def test_offboard_loss_holds_position_after_the_timeout():
    """The stream stops at 0.3 s: the last setpoint (a little above the hover throttle: a slow
    climb) is flown until the 0.2 s timeout, then the vehicle's own position hold (PX4's Hold)
    stops the climb near where the loss was declared."""
    from energympc.vehicle.model import hover_trim, param_vector
    from energympc.vehicle.parameters import load_params

    climb = hover_trim(param_vector(load_params())) + np.array([0.0, 0.0, 0.05, 0.0])
    veh = Vehicle(SitlOptions(duration_s=3.0, loss_timeout_s=0.2))
    out = veh.serve(_Link(beat_s=0.02, command=tuple(climb), stop_s=0.3))
    events = [e["event"] for e in out["offboard_events"]]
    assert events[0] == "offboard engaged" and events[1].startswith("offboard lost")
    lost_t = out["offboard_events"][1]["t_s"]
    assert 0.45 < lost_t < 0.6  # 0.3 s + the 0.2 s timeout, on the plant's clock
    held = veh.p.hold_ref.position(0.0)
    assert held[2] < -1.05  # it was climbing when the loss was declared
    assert np.linalg.norm(np.array(out["final_position_m"]) - held) < 0.3
    assert abs(veh.p.x[2]) < 0.2  # the climb stopped (vertical speed [m/s], NED)
