"""Two runs in one process fly the same (issue 17, item 7: the state leak).

The leak ``tests/test_initial_soc.py`` once worked around: the supervised flight's command goes
out after the step's measured time (its release latency), and the first supervised run of a
process built a compiled call that an lru_cache keeps (the plan's voltage map of the battery
check, 86 ms) inside its first *timed* control step. That step took the whole period; later
runs found the call built, so the first run of a process flew differently from every later
one (13 mV on the predicted cell voltage at t = 0.06 s: 3.3486 V in the later runs fired the
3.35 V hold-and-land trigger, the first run's did not). The supervisor now builds its calls in
the untimed pre-flight step (``Supervisor._preflight``: the plan call, since 4123d72).

Here the deadline clock charges 50 ms for every compiled call built or loaded
(``codegen.compile_shared`` looks up its cache folder for each) and nothing else, so a build
inside a timed step shows up as a late command, and two runs must agree bit for bit.
"""

from __future__ import annotations

import io
import sys
from contextlib import redirect_stdout

import pandas as pd
import pytest

from energympc.cli import main
from energympc.solvers import codegen
from energympc.supervisor import config as sup_config

BUILD_S = 0.05  # what one build costs on the fake clock: more than a control period


@pytest.fixture
def build_clock(monkeypatch):
    """The supervisor's "cpu" clock: 50 ms a compiled build, no time otherwise."""
    builds = [0]
    cache_dir = codegen.cache_dir

    def counting_cache_dir():
        builds[0] += 1
        return cache_dir()

    monkeypatch.setattr(codegen, "cache_dir", counting_cache_dir)
    monkeypatch.setitem(sup_config.CLOCKS, "cpu", lambda: BUILD_S * builds[0])
    return builds


def _forget_built_calls() -> None:
    """Empty every lru_cache of the package, as in a fresh process (the compiled libraries on
    disk stay: loading one is a build on the fake clock too)."""
    for name, mod in list(sys.modules.items()):
        if name == "energympc" or name.startswith("energympc."):
            for obj in list(vars(mod).values()):
                if callable(getattr(obj, "cache_clear", None)) and hasattr(obj, "cache_info"):
                    obj.cache_clear()


def _fly(out) -> pd.DataFrame:
    """The 25 % SOC case of tests/test_initial_soc.py, 0.5 s of it: (plant rows, control rows
    without the wall-clock columns)."""
    argv = ["run", "--manoeuvre", "relocate_2m", "--initial-soc", "25", "--duration", "0.5",
            "--json", "--no-report", "--clock", "cpu", "--out", str(out)]  # fmt: skip
    with redirect_stdout(io.StringIO()):
        assert main(argv) == 0
    ctl = pd.read_csv(out / "controls.csv").drop(columns=["solve_ms", "wall_ms"])
    return pd.read_csv(out / "run.csv"), ctl


def _failing_supervised_flight() -> None:
    """The run the leak was first seen after: a supervised flight whose primary fails for a
    while (the fallback flies), as in tests/test_report_html.py."""
    from energympc.simulation import simulate
    from energympc.simulation.faults import FailingSolver
    from energympc.simulation.manoeuvres import get_manoeuvre
    from energympc.supervisor.build import build_nmpc, build_supervised
    from energympc.vehicle.parameters import load_constraints, load_params

    params, constraints = load_params(), load_constraints()
    man = get_manoeuvre("hover")
    nmpc = FailingSolver(build_nmpc(params, constraints), t_start_s=0.1, t_end_s=0.2)
    sup = build_supervised(params, constraints, nmpc)
    simulate(sup, man.reference(), 0.3, params, x0=man.x0(params))
    assert any(e["mode"] == "fallback" for e in sup.events(0.3))


def test_the_first_run_of_a_process_flies_as_the_later_ones(tmp_path, build_clock):
    _forget_built_calls()
    first = _fly(tmp_path / "first")
    assert build_clock[0] > 0  # the fake clock sees the builds
    _failing_supervised_flight()
    again = _fly(tmp_path / "again")
    # no build fell inside a timed step: no command went out late
    assert (first[1]["latency_s"] == 0.0).all()
    assert not first[1]["mode"].eq("fallback").any()
    pd.testing.assert_frame_equal(first[0], again[0], check_exact=True)
    pd.testing.assert_frame_equal(first[1], again[1], check_exact=True)
