"""``energympc simulate``: the JSON contract, outputs, options, bad CLI values (exit 2, one line,
nothing written)."""

import json
import os
import subprocess
import sys

import pandas as pd
import pytest

from energympc.cli import main

REQUIRED = ("final_position_error_m", "max_position_error_m", "soc_used_pct", "charge_used_mah",
            "energy_used_wh", "duration_s")  # fmt: skip


def run_json(capsys, *argv):
    assert main(["simulate", *argv, "--json"]) == 0
    out = capsys.readouterr().out
    return json.loads(out)


def test_issue_command_prints_one_json_object_with_the_required_keys(capsys):
    m = run_json(capsys, "--manoeuvre", "hover", "--controller", "pid", "--duration", "10")
    for k in REQUIRED:
        assert isinstance(m[k], float), k
    assert m["duration_s"] == pytest.approx(10.0)
    assert m["max_position_error_m"] < 0.01  # the PID holds hover
    assert 0 < m["soc_used_pct"] < 5 and m["charge_used_mah"] > 0 and m["energy_used_wh"] > 0
    assert m["manoeuvre"] == "hover" and m["controller"] == "pid" and m["reached"] is True


def test_console_script_smoke(tmp_path):
    """One real subprocess run through ``python -m energympc.cli`` (what the console script
    calls), with strict JSON (no NaN)."""
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    p = subprocess.run(
        [sys.executable, "-m", "energympc.cli", "simulate", "--manoeuvre", "relocate_2m",
         "--duration", "1", "--json"],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    m = json.loads(p.stdout, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert m["settling_time_s"] is None  # not settled after 1 s: null, not NaN
    assert m["reached"] is False


def test_options_reach_the_run(capsys):
    m = run_json(capsys, "--manoeuvre", "hover", "--duration", "2", "--wind-speed", "5",
                 "--wind-from", "90", "--gust", "0.5", "--seed", "4")  # fmt: skip
    assert m["wind"] == {"speed_mps": 5.0, "from_deg": 90.0, "gust_std_mps": 0.5}
    assert m["seed"] == 4 and m["max_position_error_m"] > 0.001
    m = run_json(capsys, "--duration", "2", "--mismatch", "mass=1.1,thrust=0.95")
    assert m["mismatch"]["mass_kg"] == 1.1 and m["mismatch"]["thrust_n.c1"] == 0.95
    assert m["max_position_error_m"] > 0.01  # the heavier, weaker plant sags at first
    m = run_json(capsys, "--duration", "1", "--plant-rate", "400", "--control-rate", "100",
                 "--delay-ms", "10")  # fmt: skip
    assert (m["plant_rate_hz"], m["control_rate_hz"], m["delay_s"]) == (400.0, 100.0, 0.01)
    # The library's wind variant carries the report's wind; flags override one field at a time.
    m = run_json(capsys, "--manoeuvre", "hover_wind", "--duration", "1", "--gust", "0")
    assert m["wind"] == {"speed_mps": 5.0, "from_deg": 45.0, "gust_std_mps": 0.0}


def test_out_writes_logs_metrics_and_plots(tmp_path, capsys):
    out = tmp_path / "run1"
    assert main(["simulate", "--manoeuvre", "yaw_90", "--duration", "1", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "yaw_90 with pid" in text and "SOC used" in text
    names = sorted(p.name for p in out.iterdir())
    assert names == ["controls.csv", "current.png", "inputs.png", "metrics.json", "run.csv",
                     "soc.png", "states.png"]  # fmt: skip
    run = pd.read_csv(out / "run.csv")
    assert len(run) == 201 and {"t_s", "pn_m", "qw", "soc_pct", "current_a", "dF"} <= set(run)
    assert len(pd.read_csv(out / "controls.csv")) == 50
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["manoeuvre"] == "yaw_90" and "energy_used_wh" in metrics
    for png in ("states", "inputs", "current", "soc"):
        assert (out / f"{png}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "argv,expect",
    [
        (["--duration", "-1"], "--duration"),
        (["--duration", "nan"], "--duration"),
        (["--manoeuvre", "hoverr"], "unknown manoeuvre 'hoverr' (did you mean 'hover'?)"),
        (["--manoeuvre", "loop"], "available: circle, circle_wind, climb_1m"),
        (["--mismatch", "mass=heavy"], "--mismatch"),
        (["--mismatch", "wings=1.1"], "unknown mismatch 'wings'"),
        (["--mismatch", "mass=-1"], "--mismatch"),
        (["--control-rate", "60"], "integer multiple"),
        (["--plant-rate", "0"], "--plant-rate"),
        (["--controller", "lqr"], "unknown controller 'lqr'; available: "),
        (["--wind-speed", "-3"], "--wind-speed"),
        (["--gust", "x"], "--gust"),
        (["--delay-ms", "-5"], "--delay-ms"),
        (["--seed", "1.5"], "--seed"),
        (["--manoeuvres", "/nonexistent/lib.yaml"], "/nonexistent/lib.yaml: file not found"),
    ],
)
def test_bad_cli_values_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, argv, expect):
    out = tmp_path / "out"
    try:
        code = main(["simulate", *argv, "--out", str(out)])
    except SystemExit as e:  # argparse-level errors exit from parse_args
        code = e.code
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert expect in err and "Traceback" not in err
    assert not out.exists()


def test_out_pointing_at_a_file_fails_before_running(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("keep me")
    assert main(["simulate", "--duration", "0.1", "--out", str(f)]) == 2
    assert "is not a directory" in capsys.readouterr().err
    assert f.read_text() == "keep me"


@pytest.mark.parametrize("controller", ["nmpc", "supervised"])
def test_nmpc_controllers_fly_the_relocation_from_the_cli(capsys, controller):
    """The registry's NMPC (embedded RTI, delay-compensated) and the supervised NMPC reach the
    2 m relocation target through ``simulate``."""
    m = run_json(capsys, "--manoeuvre", "relocate_2m", "--controller", controller)
    assert m["controller_failures"] == 0 or controller == "supervised"
    assert m["reached"] is True and m["final_position_error_m"] < 0.05
