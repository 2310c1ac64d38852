"""Executors and the resumable store: same rows on every executor, resume skips finished runs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from energympc.errors import InputError
from energympc.studies.executors import parse_executor, run_tasks
from energympc.studies.store import ResultStore


def hover_task(task: dict) -> dict:
    """A real closed-loop run (PID, 0.4 s) from a tilted start: deterministic numbers."""
    from energympc.control.pid import CascadedPID
    from energympc.control.reference import SetPoint
    from energympc.simulation import initial_state, simulate
    from energympc.vehicle import quaternion as quat
    from energympc.vehicle.parameters import load_params

    params = load_params()
    x0 = initial_state(
        params, (0.0, 0.0, -1.0), quat.from_euler(0.0, np.radians(task["pitch_deg"]), 0.0)
    )
    res = simulate(CascadedPID(params), SetPoint((0.0, 0.0, -1.0)), 0.4, params, x0=x0)
    m = res.metrics
    if task.get("marker_dir"):
        Path(task["marker_dir"], f"{task['task_id']}.{os.getpid()}.{time.time_ns()}").touch()
    return {"charge_mah": m["charge_used_mah"], "tracking_rms_m": m["tracking_rms_m"],
            "max_tilt_deg": m["max_tilt_deg"]}  # fmt: skip


def _tasks(n, marker_dir=None):
    return [{"task_id": f"p{i}", "pitch_deg": -5.0 * i, "marker_dir": marker_dir} for i in range(n)]


def _ran(marker_dir: Path) -> list[str]:
    return sorted(p.name.split(".")[0] for p in marker_dir.iterdir())


def test_serial_and_local_pool_give_the_same_rows():
    """(dask-local with NMPC runs: tests/test_pareto.py)"""
    tasks = _tasks(4)
    serial = run_tasks(hover_task, tasks, executor="serial", progress=False)
    local = run_tasks(hover_task, tasks, executor="local", workers=2, progress=False)
    assert [r["task_id"] for r in local] == [t["task_id"] for t in tasks]
    for a, b in zip(serial, local, strict=True):
        assert "error" not in a
        assert a == b  # bit-identical: the runs are deterministic
    # the runs differ from each other (a real study, not one number repeated)
    assert len({r["max_tilt_deg"] for r in serial}) == 4


def test_interrupted_study_resumes_without_redoing_finished_runs(tmp_path):
    marks = tmp_path / "marks"
    marks.mkdir()
    tasks = _tasks(5, str(marks))
    store = ResultStore(tmp_path / "out", "s1", {"what": "test"})
    seen = []

    def stop_after_two(row):
        seen.append(row["task_id"])
        if len(seen) == 2:
            raise KeyboardInterrupt  # what Ctrl-C does half-way through a study

    with pytest.raises(KeyboardInterrupt):
        run_tasks(hover_task, tasks, executor="serial", store=store, progress=False,
                  on_result=stop_after_two)  # fmt: skip
    assert sorted(store.done()) == ["p0", "p1"]
    assert _ran(marks) == ["p0", "p1"]
    rows = run_tasks(hover_task, tasks, executor="local", workers=2, store=store, progress=False)
    assert _ran(marks) == ["p0", "p1", "p2", "p3", "p4"]  # each task ran exactly once
    assert [r["task_id"] for r in rows] == [t["task_id"] for t in tasks]
    ref = run_tasks(hover_task, _tasks(5), executor="serial", progress=False)
    assert rows == [dict(r) for r in ref]


KILL_SCRIPT = textwrap.dedent(
    """
    import sys, time
    from energympc.studies.executors import run_tasks
    from energympc.studies.store import ResultStore

    def slow(task):
        time.sleep(0.3)
        open(task["log"], "a").write(task["task_id"] + "\\n")
        return {"y": task["x"] ** 2}

    if __name__ == "__main__":
        out, log = sys.argv[1], sys.argv[2]
        tasks = [{"task_id": f"t{i}", "x": i, "log": log} for i in range(8)]
        run_tasks(slow, tasks, executor="serial", store=ResultStore(out, "k", {"n": 8}),
                  progress=False)
    """
)


def test_study_killed_with_sigkill_resumes_where_it_stopped(tmp_path):
    script = tmp_path / "study.py"
    script.write_text(KILL_SCRIPT)
    log = tmp_path / "ran.log"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parents[1])] + sys.path))
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path), str(log)], env=env)
    store = ResultStore(tmp_path, "k")
    deadline = time.time() + 60
    while len(store.done()) < 3 and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = store.done()
    assert 3 <= len(done_before) < 8
    subprocess.run([sys.executable, str(script), str(tmp_path), str(log)], env=env, check=True)
    ran = log.read_text().split()
    rows = store.rows()
    assert sorted(rows) == sorted(f"t{i}" for i in range(8))
    assert all(rows[f"t{i}"]["y"] == i * i for i in range(8))
    # finished runs were not redone (a run killed mid-way, not yet stored, may run twice)
    assert all(ran.count(t) == 1 for t in done_before)
    assert len(ran) <= 9


def test_torn_last_line_is_ignored_and_repaired(tmp_path):
    store = ResultStore(tmp_path, "torn")
    store.append({"task_id": "a", "y": 1.0})
    with open(store.path, "a") as fh:
        fh.write('{"task_id": "b", "y"')  # a writer killed mid-row
    assert store.done() == {"a"}
    store.append({"task_id": "c", "y": float("nan")})
    rows = store.rows()
    assert set(rows) == {"a", "c"} and rows["c"]["y"] is None
    assert all(
        json.loads(x) for x in store.path.read_text().splitlines() if x.startswith('{"task_id":"')
    )


def test_resume_with_other_settings_is_refused(tmp_path):
    ResultStore(tmp_path, "s", {"points": 15}).open()
    with pytest.raises(InputError, match="other settings"):
        ResultStore(tmp_path, "s", {"points": 16}).open()


@pytest.mark.parametrize("bad", ["dask:/x:1", "pool", "dask://host", "dask://h:0", ""])
def test_bad_executor_string_is_an_input_error(bad):
    with pytest.raises(InputError, match="--executor"):
        parse_executor(bad)


def test_failing_task_is_reported_not_stored(tmp_path):
    store = ResultStore(tmp_path, "f")
    rows = run_tasks(hover_task, [{"task_id": "x"}], executor="serial", store=store,
                     progress=False)  # fmt: skip
    assert "KeyError" in rows[0]["error"]
    assert store.done() == set()
