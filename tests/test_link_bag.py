"""The link's ROS 2 bag (energympc/link/bag.py) read back by the battery-log readers
(energympc/io/px4_bag.py through read_battery_log): the battery trace, the pack's settings, the
throttle; the received samples' checks (energympc/link/inbox.py)."""

import numpy as np
import pytest

from energympc.battery import BatteryParams, simulate_current_profile
from energympc.errors import InputError
from energympc.io import read_battery_log
from energympc.io.px4_bag import read_bag_battery
from energympc.link import samples as S
from energympc.link.bag import Recorder
from energympc.link.inbox import Inbox
from energympc.simulation.sensors import PowerModule, measure
from energympc.vehicle.parameters import load_params


def _power_module_samples(seed: int = 4) -> "object":
    """Power-module samples (noise, quantisation) of a simulated 30 s flight profile."""
    bp = BatteryParams.from_params(load_params())
    t = np.arange(0.0, 30.0, 0.01)
    i = np.where(t < 2.0, 0.0, np.where(t < 20.0, 18.0, 25.0))
    truth = simulate_current_profile(bp, t, i, soc0_pct=90.0)
    return measure(truth, PowerModule(), seed=seed), bp


def _write_bag(path, n_motors: int = 50):
    m, bp = _power_module_samples()
    rec = Recorder(path)
    t0_us = 5_000_000
    for k, (tk, v, i) in enumerate(m[["t_s", "voltage_v", "current_a"]].itertuples(index=False)):
        rec.add("BatteryStatus", S.battery(t0_us + S.now_us(tk), v, i, 0.5 * k, bp.n_series,
                                           bp.capacity_ah * 1e3), t_ns=10**9 + k)  # fmt: skip
    for k in range(n_motors):  # throttle 0.5 +- 0.1 differential: mean 0.5
        sv, mo = S.actuators([0.0, 0.0, 0.5, 0.2], t0_us + k * 600_000, t0_us)
        rec.add("ActuatorMotors", mo, t_ns=10**9 + k)
    return rec.write(), m, bp


def test_bag_round_trip_battery_trace_equal(tmp_path):
    bag, m, bp = _write_bag(tmp_path / "flight")
    assert (bag / "metadata.yaml").is_file() and not list(tmp_path.glob(".*tmp"))
    df = read_battery_log(bag)
    assert len(df) == len(m)
    np.testing.assert_allclose(df["t_s"], m["t_s"] - m["t_s"].iloc[0], atol=1e-6)  # us stamps
    # float32 on the wire: far below the power module's quantisation (14.6 mV, 29 mA)
    np.testing.assert_allclose(df["voltage_v"], m["voltage_v"], rtol=0, atol=2e-6)
    np.testing.assert_allclose(df["current_a"], m["current_a"], rtol=0, atol=4e-6)
    lp = df.attrs["log_params"]
    assert (lp.cells, lp.capacity_ah) == (bp.n_series, pytest.approx(bp.capacity_ah))
    thr = df["throttle"].dropna()
    assert len(thr) > 0 and np.allclose(thr, 0.5, atol=1e-6)


def test_bag_without_battery_topic_is_one_line(tmp_path):
    rec = Recorder(tmp_path / "nobat")
    rec.add("OffboardControlMode", S.offboard(1), t_ns=1)
    bag = rec.write()
    with pytest.raises(InputError, match="/fmu/out/battery_status' not in the bag") as e:
        read_battery_log(bag)
    assert "\n" not in str(e.value)


def test_an_existing_bag_is_refused_before_anything_runs(tmp_path):
    (tmp_path / "b").mkdir()
    with pytest.raises(InputError, match="exists"):
        Recorder(tmp_path / "b")


def test_a_file_of_the_bag_reads_as_the_bag(tmp_path):
    bag, m, _ = _write_bag(tmp_path / "f2", n_motors=0)
    d = read_bag_battery(next(bag.glob("*.db3")), "x")
    assert len(d["t_s"]) == len(m) and d["throttle"] is None


class _FakeLink:
    def __init__(self, batches):
        self.batches = batches

    def take(self, name):
        return self.batches.pop(name, [])


def test_a_malformed_sample_in_flight_is_logged_and_makes_the_estimate_missing():
    x = np.zeros(16)
    x[9] = 1.0
    good = S.odometry(x, 1_000_000)
    bad = S.odometry(np.full(16, np.nan), 1_010_000)
    inbox = Inbox(_FakeLink({"VehicleOdometry": [(1.0, good)]}))
    inbox.poll(0.0)
    assert inbox.state(1.0, 0.05)[1] == ""
    inbox.link = _FakeLink({"VehicleOdometry": [(1.01, bad)]})
    inbox.poll(0.5)
    assert inbox.state(1.01, 0.05) == (None, "malformed_odometry")
    assert len(inbox.events) == 1 and "malformed VehicleOdometry" in inbox.events[0]["event"]
    assert inbox.state(1.2, 0.05)[1] == "malformed_odometry"
    with pytest.raises(InputError, match="malformed VehicleOdometry"):  # before a flight
        Inbox(_FakeLink({"VehicleOdometry": [(1.0, bad)]})).poll()


def test_stale_odometry_is_missing():
    x = np.zeros(16)
    x[9] = 1.0
    inbox = Inbox(_FakeLink({"VehicleOdometry": [(1.0, S.odometry(x, 1))]}))
    inbox.poll(0.0)
    assert inbox.state(1.04, 0.05)[1] == "" and inbox.state(1.06, 0.05) == (None, "stale_odometry")
