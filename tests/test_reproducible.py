"""Reproducible flights (issue 18, build item 4): a simulated step's computation time is a model
of its own work (SupervisorConfig.clock == "model", the default), not the host's clock.

Here the host's clocks are replaced by a jittery one (``jittery_host``: every read advances by a
pseudo-random 0-12 ms, a loaded machine at its worst), so a flight that still read them would
miss deadlines at random and fly differently. Under the model two runs give the same bytes;
under ``--clock wall`` the jitter reaches the flight, and the output says so.
"""

from __future__ import annotations

import io
import json
import math
from contextlib import redirect_stderr, redirect_stdout

import numpy as np
import pytest

from energympc.cli import main
from energympc.supervisor import SupervisorConfig
from energympc.supervisor import config as sup_config

RUN = ["run", "--manoeuvre", "relocate_2m_wind", "--duration", "1.0", "--json", "--no-report"]


@pytest.fixture
def jittery_host(monkeypatch):
    """The supervisor's host clocks ("wall", "cpu") advance 0-12 ms a read, differently in
    every run (a fresh stream each time the fixture's clock restarts is not wanted: one stream
    for the whole test, so that two runs see different host timings)."""
    rng = np.random.default_rng(18)
    now = [0.0]

    def clock():
        now[0] += float(rng.uniform(0.0, 0.012))
        return now[0]

    for name in ("wall", "cpu"):
        monkeypatch.setitem(sup_config.CLOCKS, name, clock)


def _cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        assert main(argv) == 0, err.getvalue()
    return out.getvalue(), err.getvalue()


def test_two_runs_write_the_same_bytes_whatever_the_host_clock(tmp_path, jittery_host):
    outs = []
    for name in ("a", "b"):
        stdout, stderr = _cli([*RUN, "--out", str(tmp_path / name)])
        outs.append(stdout)
        assert "depend" not in stderr  # no host-timing note under the model
    assert outs[0] == outs[1]
    for f in ("metrics.json", "events.json", "run.csv"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    d = json.loads(outs[0])
    assert d["clock"] == "model" and "host_timing" not in d and "wall_s" not in d
    # the modelled NMPC step: base + one SQP iteration + its QP iterations (>= 1)
    cfg = SupervisorConfig()
    rti_ms = cfg.compute_base_ms + cfg.compute_per_sqp_iteration_ms
    assert d["solve_ms_median"] >= rti_ms + cfg.compute_per_qp_iteration_ms - 1e-12
    assert d["deadline_misses"] == 0 and d["fallback_events"] == []
    # the host's timings are kept apart, in timing.json (and in the JSON on request)
    timing = json.loads((tmp_path / "a" / "timing.json").read_text())
    assert timing["wall_s"] > 0 and timing["solve_ms_median"] > 0
    stdout, _ = _cli([*RUN, "--host-timing", "--out", str(tmp_path / "c")])
    assert json.loads(stdout)["host_timing"]["wall_s"] > 0


def test_the_wall_clock_still_flies_and_is_labelled(tmp_path, jittery_host):
    stdout, stderr = _cli([*RUN, "--clock", "wall", "--out", str(tmp_path / "w")])
    d = json.loads(stdout)
    assert d["clock"] == "wall"
    assert "--clock wall" in stderr and "depend on its timing" in stderr
    # the (jittery) host clock is in the loop: its times are what the deadline saw
    model, _ = _cli([*RUN, "--out", str(tmp_path / "m")])
    assert json.loads(model)["solve_ms_median"] != d["solve_ms_median"]
    ctl = (tmp_path / "w" / "controls.csv").read_text()
    assert ctl != (tmp_path / "m" / "controls.csv").read_text()


def test_a_fixed_latency_is_a_model_too(tmp_path):
    import pandas as pd

    stdout, _ = _cli([*RUN, "--compute-ms", "6", "--out", str(tmp_path / "f")])
    d = json.loads(stdout)
    assert d["solve_ms_median"] == d["solve_ms_max"] == 6.0 and d["deadline_misses"] == 0
    # every command leaves 6 ms + the supervisor's own modelled work after its sample
    cfg = SupervisorConfig()
    latency = pd.read_csv(tmp_path / "f" / "controls.csv")["latency_s"].to_numpy()
    assert np.allclose(latency, (6.0 + cfg.compute_supervisor_ms) * 1e-3, rtol=0, atol=1e-15)


def test_the_cost_model():
    cfg = SupervisorConfig()
    assert cfg.clock == "model"
    ms = cfg.modelled_primary_ms({"iterations": 3, "qp_iterations": 7})
    assert math.isclose(ms, cfg.compute_base_ms + 3 * cfg.compute_per_sqp_iteration_ms
                        + 7 * cfg.compute_per_qp_iteration_ms)  # fmt: skip
    # counts absent or not finite: one RTI iteration with one QP iteration
    one = cfg.modelled_primary_ms({"iterations": 1, "qp_iterations": 1})
    assert cfg.modelled_primary_ms({}) == one
    assert cfg.modelled_primary_ms({"iterations": math.nan, "qp_iterations": None}) == one


def test_a_draw_alone_gives_the_full_studys_result(tmp_path):
    """A Monte Carlo failure names its draw (the seed): run alone (``--draw K``, a fresh
    controller) it gives exactly the row it gave in the study, where the controller had flown
    the draws before it."""
    from energympc.studies import robustness as R

    def numbers(row):  # all but the host's wall time
        return {k: v for k, v in row.items() if k != "wall_s"}

    req = R.StudyRequest(runs=3, settings="energy", executor="serial", progress=False,
                         wind_max_mps=8.0, gust_max_mps=2.0)  # fmt: skip
    R._CACHE.clear()
    full = R.run_study(req, tmp_path / "full")
    R._CACHE.clear()
    alone = R.run_study(R.StudyRequest(**{**req.__dict__, "draw": 2}), tmp_path / "alone")
    assert [r["seed"] for r in full.rows] == [0, 1, 2] and len(alone.rows) == 1
    assert numbers(alone.rows[0]) == numbers(full.rows[2])
    assert alone.summary["draw"] == 2 and alone.summary["study_id"].endswith("-draw2")
    assert full.summary["settings"]["energy"]["failures"] == [
        r["seed"] for r in full.rows if not r["success"]
    ]
    R._CACHE.clear()
