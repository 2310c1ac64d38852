"""A run whose every solve fails ends in one line and exit 2, writing nothing, in ``energympc
simulate`` and ``energympc run`` (it used to fly the fallback, or nothing, and exit 0)."""

import json

import numpy as np
import pytest

from energympc.cli import main
from energympc.simulation import registry
from energympc.vehicle.parameters import DATA


class NeverSolves:
    """A controller whose every step fails (status not "ok"), holding the hover throttle."""

    name = "never-solves"

    def reset(self, x0, t0=0.0):
        pass

    def step(self, t, x, reference):
        return np.array([0.0, 0.0, 0.5, 0.0]), {"status": "solver_failed", "ok": False}


class FailsOnce(NeverSolves):
    name = "fails-once"

    def __init__(self):
        self.k = 0

    def step(self, t, x, reference):
        self.k += 1
        u, info = super().step(t, x, reference)
        return u, (info if self.k == 1 else {"status": "ok", "ok": True})


def _one_line_exit_2(capsys, argv, out):
    assert main(argv + ["--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert not out.exists()  # nothing written
    return err


@pytest.fixture
def never_solves(monkeypatch):
    for name, cls in (("never-solves", NeverSolves), ("fails-once", FailsOnce)):
        monkeypatch.setitem(registry._FACTORIES, name, (lambda p, c, cls=cls: cls(), "test"))


def test_simulate_whose_every_solve_failed_exits_2(tmp_path, capsys, never_solves):
    argv = ["simulate", "--controller", "never-solves", "--duration", "0.2"]
    err = _one_line_exit_2(capsys, argv, tmp_path / "out")
    assert "every solve of the controller 'never-solves' failed (10 of 10 control steps" in err
    assert "solver_failed" in err and str(DATA / "constraints.yaml") in err
    # one good step is a run: it exits 0 as before
    assert main(["simulate", "--controller", "fails-once", "--duration", "0.2", "--json"]) == 0
    assert '"controller_failures": 1' in capsys.readouterr().out


def test_simulate_with_an_nmpc_horizon_it_cannot_solve_exits_2(tmp_path, capsys):
    """The issue's case: ``horizon_s: 1.0e+6`` (refused when the file is read, or every solve
    fails): one line naming the constraints file, exit 2."""
    text = (DATA / "constraints.yaml").read_text()
    f = tmp_path / "c.yaml"
    f.write_text(text.replace("horizon_s: 2.0", "horizon_s: 1.0e+6", 1))
    assert "1.0e+6" in f.read_text()
    argv = ["simulate", "--controller", "nmpc", "--constraints", str(f), "--duration", "0.2"]
    err = _one_line_exit_2(capsys, argv, tmp_path / "out")
    assert str(f) in err


def test_run_whose_every_solve_fails_by_injection_flies_the_fallback(tmp_path, capsys):
    """Every NMPC solve fails because the user injected it: that is the run asked for (the PID
    flies it from start to end), not an error."""
    out = tmp_path / "out"
    argv = ["run", "--manoeuvre", "hover", "--duration", "0.2", "--inject-fail-every", "1",
            "--clock", "cpu", "--no-report", "--out", str(out), "--json"]  # fmt: skip
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["fallback_time_s"] > 0.15 and (out / "metrics.json").exists()


def test_run_that_cannot_fly_its_energy_cap_exits_2(tmp_path, capsys):
    # a horizon energy cap of 1 mWh: the QP meets it with its soft row (it once failed here, and
    # the cold start flew that failure), but no plan under it stays in the flight envelope
    argv = ["run", "--manoeuvre", "hover", "--duration", "0.2", "--eps", "0.001", "--no-report"]
    err = _one_line_exit_2(capsys, argv, tmp_path / "out")
    assert "every solve" in err and "plan_out_of_envelope" in err and "'nmpc'" in err
