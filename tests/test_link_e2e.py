"""End to end on loopback (issue 20, must-shows 3, 4 and 5): ``energympc sitl`` and ``energympc
fly`` as two processes over DDS, on relocate_2m; the recorded bags read back; the one-line
errors of a link with no vehicle, a malformed sample and a wrong type.

Each test takes its own random DDS domain so that parallel runs stay apart. Both processes run
under SCHED_FIFO (``--priority``): on this shared 2-core host (load 3-4 from other work) the
normal scheduler preempts the 50 Hz loop; the summary says which scheduler was in force.
"""

import json
import random
import subprocess
import sys
import threading
import time

import numpy as np
import pandas as pd
import pytest

from energympc.io.px4_bag import read_bag_battery
from energympc.simulation.sensors import PowerModule

CLI = [sys.executable, "-m", "energympc.cli"]
RT = ["--priority", "20"]


def _domain() -> int:
    return random.SystemRandom().randint(1, 232)


def _fly_with_sitl(tmp_path, sitl_args=(), fly_args=()):
    dom = str(_domain())
    sitl = subprocess.Popen([*CLI, "sitl", "--link", "dds", "--manoeuvre", "relocate_2m",
                             "--domain", dom, "--duration", "5.3", "--json", *RT, *sitl_args],
                            cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        fly = subprocess.run([*CLI, "fly", "--link", "dds", "--manoeuvre", "relocate_2m",
                              "--domain", dom, "--json", "--timeout", "20", *RT, *fly_args],
                             cwd=tmp_path, capture_output=True, text=True,
                             timeout=120)  # fmt: skip
        s_out, s_err = sitl.communicate(timeout=60)
    finally:
        sitl.kill()
    assert fly.returncode == 0, fly.stderr
    assert sitl.returncode == 0, s_err
    return json.loads(fly.stdout), json.loads(s_out)


def test_fly_against_sitl_ends_on_target_in_real_time_and_its_bag_reads_back(tmp_path):
    f, s = _fly_with_sitl(tmp_path, ["--record", "sitl_bag", "--log", "sitl_log.csv"],
                          ["--record", "fly_bag"])  # fmt: skip
    assert f["final_position_error_m"] < 0.05
    assert f["deadline_miss_fraction"] <= 0.01, (f["scheduler"], f["load_average_1min_start"])
    assert f["periods"] == 250 and {"fallbacks", "rearms"} <= set(f)
    assert s["offboard_events"][0] == {"t_s": 0.0, "event": "offboard engaged"}
    # must-show 4: the bag reads back with fit-battery and estimate ...
    for cmd in (["fit-battery", "fly_bag", "--json"], ["estimate", "fly_bag", "--json"]):
        r = subprocess.run([*CLI, *cmd], cwd=tmp_path, capture_output=True, text=True,
                           timeout=300)  # fmt: skip
        assert r.returncode == 0, r.stderr
        json.loads(r.stdout)
    # ... and its battery trace is the SITL's own log to the sensor's quantisation
    log = pd.read_csv(tmp_path / "sitl_log.csv")
    pm = PowerModule()
    for bag, published_only in (("fly_bag", True), ("sitl_bag", True)):
        d = read_bag_battery(tmp_path / bag, bag)
        mine = log[log["published"]] if published_only else log
        idx = np.searchsorted(mine["t_s"].to_numpy(), d["t_s"] - 5e-7)
        assert len(d["t_s"]) > 50 and (idx < len(mine)).all()
        row = mine.iloc[idx]
        np.testing.assert_allclose(row["t_s"], d["t_s"], atol=1e-6)
        assert np.max(np.abs(row["voltage_v"] - d["voltage_v"])) < pm.voltage_resolution_v / 2
        assert np.max(np.abs(row["current_a"] - d["current_a"])) < pm.current_resolution_a / 2
    assert len(read_bag_battery(tmp_path / "sitl_bag", "s")["t_s"]) == int(log["published"].sum())


def test_a_stream_loss_makes_the_supervisor_fall_back_and_rearm(tmp_path):
    f, s = _fly_with_sitl(tmp_path, ["--drop-stream", "2.0:0.5"])
    assert f["fallbacks"] >= 1 and f["rearms"] >= 1
    first = [e for e in f["fallback_events"] if "nonfinite_state" in e["reason"]]
    assert first and 2.0 <= first[0]["t_s"] <= 2.2
    assert f["final_position_error_m"] < 0.05
    assert s["messages"]["dropped_in"] > 0 and s["messages"]["dropped_out"] > 0
    # 0.5 s < the 1 s loss timeout: the vehicle held the last setpoint, no failsafe in flight
    assert not [e for e in s["offboard_events"] if "lost" in e["event"] and e["t_s"] < 5.0]


def _fly_error(args, timeout_s="4"):
    r = subprocess.run([*CLI, "fly", "--link", "dds", "--timeout", timeout_s, *args],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    return r.stderr


def test_no_vehicle_is_one_line_and_exit_2():
    err = _fly_error(["--domain", str(_domain())], timeout_s="1")
    assert err.startswith("energympc fly: error: no vehicle on the link")


class _Peer:
    """A peer on ``domain`` publishing ``sample`` of ``kind`` on ``topic`` at 20 Hz."""

    def __init__(self, domain: int, topic: str, kind, sample):
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.topic import Topic

        from energympc.link.dds import ensure_loopback

        ensure_loopback()
        self.dp = DomainParticipant(domain)
        self.w = DataWriter(self.dp, Topic(self.dp, topic, kind))
        self.sample, self.stop = sample, threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.is_set():
            self.w.write(self.sample)
            time.sleep(0.05)

    def close(self):
        self.stop.set()
        self.thread.join()


@pytest.mark.parametrize("case", ["malformed", "wrong_type"])
def test_a_malformed_sample_or_a_wrong_type_is_one_line_and_exit_2(case):
    from cyclonedds.idl import make_idl_struct

    from energympc.link import px4_msgs as P
    from energympc.link import samples as S

    dom = _domain()
    if case == "malformed":  # an FRD pose: not what the controller's NED state is
        s = S.odometry(np.r_[np.zeros(9), 1.0, 0, 0, 0, 50.0, 0, 0], 1)
        s.pose_frame = 2
        peer = _Peer(dom, P.VEHICLE_ODOMETRY.dds_topic, type(s), s)
        want = "rt/fmu/out/vehicle_odometry: malformed VehicleOdometry"
    else:
        kind = make_idl_struct("String_", "std_msgs::msg::dds_::String_", {"data": str})
        peer = _Peer(dom, P.VEHICLE_ODOMETRY.dds_topic, kind, kind(data="hello"))
        want = "a peer publishes type 'std_msgs::msg::dds_::String_'"
    try:
        err = _fly_error(["--domain", str(dom)])
    finally:
        peer.close()
    assert want in err
