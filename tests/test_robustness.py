"""Monte Carlo robustness study: the draws, the per-run row and the CLI contract."""

import json
import subprocess
import sys

import numpy as np
import pytest

from energympc.mismatch import GROUPS
from energympc.studies.robustness import default_tasks, draw_case, run_case, summarise


def test_draws_cover_the_report_cases_and_are_paired_across_settings():
    cases = [draw_case(s) for s in range(300)]
    speed = np.array([c["wind"]["speed_mps"] for c in cases])
    frm = np.array([c["wind"]["from_deg"] for c in cases])
    assert speed.min() >= 0 and speed.max() <= 5 and speed.max() > 4.9 and speed.min() < 0.1
    assert frm.min() < 10 and frm.max() > 350  # any direction
    f = {k: np.array([c["mismatch"][k] for c in cases]) for k in cases[0]["mismatch"]}
    assert np.all(np.abs(f["mass_kg"] - 1) <= 0.2) and np.max(np.abs(f["mass_kg"] - 1)) > 0.19
    assert np.all(np.abs(f["inertia_kgm2.xx"] - 1) <= 0.3)
    for g in ("thrust", "diff_torque", "gimbal"):
        for k in GROUPS[g]:
            assert np.all(np.abs(f[k] - 1) <= 0.1)
    assert draw_case(7) == draw_case(7) and draw_case(7) != draw_case(8)
    tasks = default_tasks(3)
    assert len({t["task_id"] for t in tasks}) == 6
    assert [t["seed"] for t in tasks if t["setting"] == "energy"] == [0, 1, 2]
    assert {t["w_energy"] for t in tasks if t["setting"] == "tracking"} == {0.0}


def test_summary_statistics():
    # labelled synthetic rows: the summary is arithmetic on them
    rows = [{"setting": "energy", "seed": i, "success": i != 3, "fallback_events": int(i < 2),
             "fallback_steps": 5 * (i < 2), "control_steps": 100,
             "final_position_error_m": 0.01 * i, "tracking_rms_m": 0.5, "charge_used_mah": 20 + i,
             "solve_ms_median": 0.7, "solve_ms_p99": 2.0, "deadline_misses": 0}
            for i in range(5)]  # fmt: skip
    s = summarise(rows)["energy"]
    assert s["runs"] == 5 and s["success_rate"] == 0.8 and s["failures"] == [3]
    assert s["fallback_rate"] == 0.4 and s["fallback_time_fraction"] == pytest.approx(0.02)
    assert s["charge_mah_p50"] == 22 and s["charge_mah_p95"] == pytest.approx(23.8)


def test_one_run_in_strong_wind_and_mismatch():
    row = run_case({"task_id": "x", "setting": "energy", "seed": 1, "manoeuvre": "relocate_2m",
                    "w_energy": 0.5})  # fmt: skip
    assert row["wind_mps"] > 4 and row["mass_factor"] > 1.1  # seed 1 is a hard case
    assert row["success"] and row["final_position_error_m"] < 0.3 and row["airborne"]
    assert row["control_steps"] == 250


def test_cli_json_contract(tmp_path):
    cmd = [
        sys.executable,
        "-m",
        "energympc.cli",
        "robustness",
        "--runs",
        "1",
        "--settings",
        "tracking",
        "--executor",
        "serial",
        "--out",
        str(tmp_path),
        "--no-progress",
        "--json",
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    for k in ("runs", "success_rate", "fallback_rate", "charge_mah_p50", "charge_mah_p95"):
        assert k in d
    assert d["runs"] == 1 and d["success_rate"] == 1.0
    bad = subprocess.run(cmd[:-1] + ["--settings", "fast"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--settings" in bad.stderr
