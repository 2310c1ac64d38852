"""Monte Carlo robustness study: the draws, the per-run row and the CLI contract."""

import json
import subprocess
import sys

import numpy as np
import pytest

from energympc.studies.robustness import default_tasks, draw_case, run_case, summarise
from energympc.vehicle.mismatch import GROUPS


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
             "solve_ms_median": 0.7, "solve_ms_p99": 2.0, "deadline_misses": 0,
             "min_cell_voltage_v": 3.6 - 0.1 * i, "v_min_cell_v": 3.3, "initial_soc_pct": 30 + i}
            for i in range(5)]  # fmt: skip
    s = summarise(rows)["energy"]
    assert s["runs"] == 5 and s["success_rate"] == 0.8 and s["failures"] == [3]
    assert s["fallback_rate"] == 0.4 and s["fallback_time_fraction"] == pytest.approx(0.02)
    assert s["charge_mah_p50"] == 22 and s["charge_mah_p95"] == pytest.approx(23.8)
    assert s["cutoff_crossings"] == [4] and s["min_cell_voltage_v_min"] == pytest.approx(3.2)
    assert s["initial_soc_pct_range"] == [30, 34]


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


def test_two_manoeuvres_in_one_worker_match_separate_runs():
    """The worker's controller cache is keyed by everything that shapes the controller: a
    worker that flies relocate_2m and then climb_1m (one study, one process) gives the numbers
    two separate studies give. With the manoeuvre missing from the key, the climb reused the
    relocation's normalised tuning and its numbers changed."""
    from energympc.studies import robustness as R

    def tasks(man):  # short, unsupervised runs: deterministic (no deadline clock involved)
        return [dict(t, duration_s=1.0) for t in default_tasks(
            1, manoeuvre=man, settings=("energy",), supervisor=False, w_energy=0.5)]  # fmt: skip

    def numbers(row):
        return {k: v for k, v in row.items() if not k.startswith("solve_ms") and k != "wall_s"}

    R._CACHE.clear()
    together = [run_case(t) for t in tasks("relocate_2m") + tasks("climb_1m")]
    separate = []
    for man in ("relocate_2m", "climb_1m"):
        R._CACHE.clear()
        separate += [run_case(t) for t in tasks(man)]
    assert len(R._CACHE) == 1
    assert [numbers(r) for r in together] == [numbers(r) for r in separate]
    R._CACHE.clear()


def test_controller_key_covers_what_shapes_the_controller(tmp_path):
    from energympc.studies.robustness import controller_key

    base = default_tasks(1, settings=("energy",))[0]
    variants = [{"manoeuvre": "climb_1m"}, {"w_energy": 0.2}, {"clock": "wall"},
                {"integral_gain_per_s": 0.5}, {"solver": "ipopt"}, {"mode": "converged"},
                {"supervisor": False}, {"params_file": "a.yaml"}, {"constraints_file": "c.yaml"},
                {"manoeuvres_file": "m.yaml"}]  # fmt: skip
    keys = {controller_key({**base, **v}) for v in variants}
    assert len(keys | {controller_key(base)}) == len(variants) + 1
    # the run-only entries do not
    assert controller_key({**base, "seed": 9, "task_id": "y", "wind_max_mps": 1.0}) == (
        controller_key(base)
    )
    # an edited file (same path) is another controller
    f = tmp_path / "p.yaml"
    f.write_text("a: 1\n")
    k1 = controller_key({**base, "params_file": str(f)})
    f.write_text("a: 2\n")
    assert controller_key({**base, "params_file": str(f)}) != k1
