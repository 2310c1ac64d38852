"""--initial-soc on the CLI (validated, passed down to the initial state) and the pareto
comparison with the open-loop optimum (issue 10, items 3-4)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from energympc.cli import main


@pytest.mark.parametrize("cmd", ["simulate", "run", "pareto", "robustness"])
@pytest.mark.parametrize("bad", ["0", "-5", "100.5", "nan", "x"])
def test_bad_initial_soc_is_one_line_exit_2(cmd, bad, capsys):
    argv = [cmd, "--initial-soc", bad]
    if cmd == "pareto":
        argv += ["--manoeuvre", "hover"]
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "--initial-soc" in err and "(0, 100]" in err and "\n" not in err


def test_robustness_soc_range_must_be_ordered(capsys):
    assert main(["robustness", "--runs", "1", "--initial-soc-range", "80", "30"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--initial-soc-range" in err and "\n" not in err


def test_robustness_draws_the_initial_soc_in_the_range():
    from energympc.studies.robustness import draw_case

    socs = [draw_case(s, initial_soc=(30.0, 100.0))["initial_soc_pct"] for s in range(200)]
    assert 30.0 <= min(socs) < 35.0 and 95.0 < max(socs) <= 100.0
    # the other draws do not depend on whether a SOC is drawn
    assert draw_case(3)["wind"] == draw_case(3, initial_soc=(30, 100))["wind"]
    assert draw_case(3)["initial_soc_pct"] is None
    assert draw_case(3, initial_soc=42.0)["initial_soc_pct"] == 42.0


def test_simulate_starts_at_the_given_soc_and_sags_more_when_low(capsys):
    out = {}
    for soc in (100, 30):
        argv = ["simulate", "--manoeuvre", "hover", "--duration", "1", "--initial-soc", str(soc)]
        assert main(argv + ["--json"]) == 0
        out[soc] = json.loads(capsys.readouterr().out)
    assert out[30]["initial_soc_pct"] == 30.0
    assert 29.0 < out[30]["soc_final_pct"] < 30.0
    # lower SOC: lower cell voltage, more current for the same thrust (the model's OCV, R0)
    assert out[30]["min_cell_voltage_v"] < out[100]["min_cell_voltage_v"] - 0.2
    assert out[30]["peak_current_a"] > out[100]["peak_current_a"]


def test_optimum_comparison_ratios_above_hover():
    """The ratios of issue 10 (best and knee energy above hover over the optimum's), on rows of
    known energies and a given optimum; and the note when the optimum is not above hover."""
    from energympc.studies.comparisons import optimum_comparison
    from energympc.studies.measures import hover_use
    from energympc.studies.spec import StudySpec
    from energympc.vehicle.parameters import load_params

    params = load_params().replace(**{"battery.initial_soc_pct": 60.0})
    e_h = hover_use(params, 5.0, 60.0)["energy_wh"]
    df = pd.DataFrame({
        "energy_wh": e_h + np.array([0.010, 0.006, 0.004, 0.001]),
        "charge_mah": [30.0, 28.0, 27.0, 26.0],
        "tracking_rms_m": [0.50, 0.55, 0.60, 0.90],
        "reached": [True, True, True, False],  # the cheapest one does not reach the target
        "pareto": [True, True, True, False],
    })  # fmt: skip
    opt = {"energy_wh": e_h + 0.002, "reason": None}
    c = optimum_comparison(StudySpec("relocate_2m"), df, params, optimum=opt)
    assert c["initial_soc_pct"] == 60.0 and c["v_min_cell"] == 3.3
    assert c["best_index"] == 2 and c["best_above_hover_ratio"] == pytest.approx(2.0)
    assert c["knee_above_hover_ratio"] in (pytest.approx(5.0), pytest.approx(3.0),
                                           pytest.approx(2.0))  # fmt: skip
    flat = optimum_comparison(StudySpec("relocate_2m"), df, params,
                              optimum={"energy_wh": e_h - 1e-4})  # fmt: skip
    assert flat["best_above_hover_ratio"] is None and "undefined" in flat["ratio_note"]


def test_optimum_cli_bad_soc_and_unknown_manoeuvre_are_one_line_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["optimum", "--manoeuvre", "hover", "--initial-soc", "0"])
    assert e.value.code == 2
    assert main(["optimum", "--manoeuvre", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "unknown manoeuvre 'nope'" in err[-1]


def test_run_json_from_25_pct_soc_reports_the_cell_voltage_and_the_final_error(tmp_path, capsys):
    # CPU-time deadlines: on a loaded machine preemption, not the solver, misses wall deadlines.
    # In-process, after whatever ran before in the suite: the first supervised run of a process
    # once built compiled calls inside its first timed step and flew differently from later
    # runs (tests/test_run_state.py, issue 17 item 7).
    argv = ["run", "--manoeuvre", "relocate_2m", "--initial-soc", "25", "--json", "--no-report",
            "--clock", "cpu", "--out", str(tmp_path / "run")]  # fmt: skip
    assert main(argv) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["initial_soc_pct"] == 25.0
    assert 3.3 < d["min_cell_voltage_v"] < 3.65  # loaded below the 25 % OCV (3.74 V per cell)
    assert d["final_position_error_m"] <= 0.1
    assert not any("low_voltage" in str(e) for e in d["reference_events"])
