"""HTML run report: self-contained, valid data, and (in headless Chromium) the slider works."""

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from energympc.control.pid import CascadedPID
from energympc.control.reference import SetPoint
from energympc.report.html import render, report_data, write_report
from energympc.simulation import initial_state, simulate
from energympc.simulation.faults import FailingSolver
from energympc.supervisor import Supervisor
from energympc.vehicle import quaternion as quat
from energympc.vehicle.model import NX
from energympc.vehicle.parameters import load_params

P = load_params()
ROOT = Path(__file__).resolve().parents[1]


class Planner:
    """Test double with the NMPC's info fields: a plan from the state onto the reference."""

    name = "planner"

    def __init__(self):
        self.pid = CascadedPID(P, delay_s=0.0)

    def reset(self, x0, t0=0.0):
        self.pid.reset(x0, t0)

    def step(self, t, x, ref):
        u, _ = self.pid.step(t, x, ref)
        tt = t + 0.08 * np.arange(26)
        a = np.exp(-(tt - t) / 0.3)[:, None]
        plan = np.zeros((26, NX))
        plan[:, :13] = a * x[:13] + (1 - a) * ref.states(tt)
        return u, {"status": "ok", "solve_ms": 0.5, "predicted_x": plan, "predicted_t": tt}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    sup = Supervisor(FailingSolver(Planner(), t_start_s=0.6, t_end_s=0.9), CascadedPID(P), P)
    x0 = initial_state(P, (0, 0, -1), quat.from_euler(0, np.radians(-30), 0))
    res = simulate(sup, SetPoint((0.5, 0.3, -1.3)), 2.0, P, x0=x0)
    path = tmp_path_factory.mktemp("report") / "report.html"
    write_report(path, res, events=sup.events(2.0), notes=sup.notes(),
                 metrics=res.metrics, meta={"case": "test"}, deadline_ms=16.0)  # fmt: skip
    return res, sup, path


def test_report_is_self_contained_and_carries_every_prediction(run):
    res, sup, path = run
    text = path.read_text()
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", text)  # no CDN, no network
    blob = re.search(r'<script id="data" type="application/json">(.*?)</script>', text, re.S)
    data = json.loads(blob.group(1).replace("<\\/", "</"))
    assert len(data["predictions"]) == len(res.controls) == 100
    k = 40
    assert np.allclose(data["predictions"][k]["p"], np.asarray(res.steps[k]["predicted_x"])[:, 6:9],
                       atol=1e-4)  # fmt: skip
    assert data["events"][0]["mode"] == "fallback" and data["events"][0]["duration_s"] > 0
    assert set(data["controls"]["mode"]) == {"nmpc", "fallback"}


def test_non_finite_values_become_null():
    import pandas as pd

    df = pd.DataFrame({c: [0.0, np.nan] for c in ("t_s", "pn_m", "pe_m", "pd_m", "qw", "qx",
                                                    "qy", "qz")})  # fmt: skip
    df["t_s"], df["qw"] = [0.0, 0.005], [1.0, 1.0]
    ctl = pd.DataFrame({"t_s": [0.0, 0.02], "solve_ms": [np.inf, 1e308], "mode": ["nmpc"] * 2})
    data = report_data(df, ctl, [{}, {}])
    # 1e308 is finite but its rounding overflows: null too (found by the CLI fuzz suite)
    assert data["plant"]["pn_m"] == [0.0, None] and data["controls"]["solve_ms"] == [None] * 2
    render(data)  # strict JSON (allow_nan=False): raises on any NaN left


# .ci/run installs chromium and sets ENERGYMPC_REQUIRE_CHROMIUM: there the test runs, never skips
@pytest.mark.skipif(shutil.which("chromium") is None and not os.environ.get(
                    "ENERGYMPC_REQUIRE_CHROMIUM"),
                    reason="chromium not installed (apt-get install -y chromium)")  # fmt: skip
def test_slider_works_in_headless_chromium(run, tmp_path):
    res, _, path = run
    script = ROOT / "scripts" / "check_report_chromium.sh"
    outs = {}
    for step in (10, 35):
        out = subprocess.run(["bash", str(script), str(path), str(step)], capture_output=True,
                             text=True, timeout=180)  # fmt: skip
        assert out.returncode == 0, out.stderr
        outs[step] = out.stdout
        t = res.controls["t_s"].iloc[step]
        assert f"t = {t:.3f} s" in out.stdout
        assert "prediction drawn in the top view: 26 points" in out.stdout
    assert "mode nmpc" in outs[10] and "mode fallback" in outs[35]


# ---- energympc run: reference CSV validation and the --json contract ---------------------------
def _cli(*args, timeout=300):
    import sys

    return subprocess.run([sys.executable, "-m", "energympc.cli", "run", *args],
                          capture_output=True, text=True, timeout=timeout)  # fmt: skip


@pytest.mark.parametrize(
    "text, needle",
    [
        ("t,x,y,z,yaw\n0,0,0,-1,0\n1,0,0,0.4,0\n", "column 'z' row 3: reference below ground"),
        ("t,x,y,yaw\n0,0,0,0\n1,0,0,0\n", "missing column 'z'"),
        ("t,x,y,z,yaw\n0,0,0,-1,0\n1,abc,0,-1,0\n", "column 'x' row 3: expected a number"),
        ("t,x,y,z,yaw\n0,0,0,-1,0\n0,0,0,-1,0\n", "column 't' row 3: times must increase"),
    ],
)
def test_run_refuses_bad_reference_csv_in_one_line(tmp_path, capsys, text, needle):
    from energympc.cli import main

    f = tmp_path / "ref.csv"
    f.write_text(text)
    assert main(["run", "--reference", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(f) in err and needle in err
    assert not (tmp_path / "out").exists()  # nothing half-written


def test_run_json_contract_with_injected_failures(tmp_path):
    f = tmp_path / "ref.csv"
    f.write_text("t,x,y,z,yaw_deg\n0,0,0,-1,0\n1.0,0.5,0,-1.2,20\n2.0,0.5,0,-1.2,20\n")
    # deadline on CPU time: on a loaded machine a wall-clock deadline miss (not the injected
    # failures under test) would otherwise decide the events
    out = _cli("--reference", str(f), "--duration", "2.5", "--inject-fail-every", "40",
               "--w-energy", "0.3", "--clock", "cpu", "--out", str(tmp_path / "out"),
               "--json")  # fmt: skip
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    for k in ("tracking_rms_m", "charge_used_mah", "soc_final_pct", "fallback_events",
              "deadline_misses", "solve_ms_median", "solve_ms_p99"):  # fmt: skip
        assert k in d
    assert len(d["fallback_events"]) >= 2
    e = d["fallback_events"][0]
    assert "injected_solver_failure" in e["reason"] and e["duration_s"] > 0 and e["t_s"] > 0
    assert d["final_position_error_m"] < 0.1 and d["commands_finite"]
    for name in ("run.csv", "controls.csv", "metrics.json", "events.json", "report.html"):
        assert (tmp_path / "out" / name).exists()
