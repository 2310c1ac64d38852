"""Resource limits and output checks, in the library (the CLI only forwards them)."""

import os
import time

import pytest

from energympc.control.pid import CascadedPID
from energympc.errors import InputError
from energympc.limits import MAX_TASKS, check_run_size, max_record_bytes
from energympc.report.outputs import check_output_dir, check_output_file
from energympc.simulation.manoeuvres import get_manoeuvre
from energympc.studies.bound import BoundProblem, solve_bound
from energympc.studies.robustness import default_tasks
from energympc.studies.spec import StudySpec
from energympc.vehicle.parameters import load_params


def test_a_run_that_would_not_fit_in_memory_is_refused_before_it_starts():
    params = load_params()
    man = get_manoeuvre("hover")
    t0 = time.perf_counter()
    from energympc.simulation import simulate

    with pytest.raises(InputError, match="the limit is 2 GiB"):
        simulate(CascadedPID(params), man.reference(), 1e9, params)
    assert time.perf_counter() - t0 < 5.0  # refused, not attempted
    with pytest.raises(InputError, match="limit"):
        simulate(CascadedPID(params), man.reference(), 5.0, params, plant_rate_hz=1e308,
                 control_rate_hz=1e308)  # fmt: skip


def test_the_limit_is_the_record_size(monkeypatch):
    # 5 s at 200 Hz: 1001 plant steps of ROW_BYTES plus 250 control rows fit easily
    assert check_run_size(5.0, 200.0, 50.0) == 1000
    # a million seconds: 2e8 plant rows of 576 B (107 GiB) + 5e7 control rows of 1 KiB (48 GiB)
    with pytest.raises(InputError, match="155 GiB"):
        check_run_size(1e6, 200.0, 50.0)
    monkeypatch.setenv("ENERGYMPC_MAX_RECORD_MB", "1")
    assert max_record_bytes() == 1 << 20
    with pytest.raises(InputError, match="at most"):
        check_run_size(60.0, 200.0, 50.0)  # 12,000 rows: 7 MB > 1 MB
    monkeypatch.setenv("ENERGYMPC_MAX_RECORD_MB", "lots")
    with pytest.raises(InputError, match="ENERGYMPC_MAX_RECORD_MB"):
        max_record_bytes()


def test_studies_refuse_too_many_tasks():
    with pytest.raises(InputError, match="points"):
        StudySpec(manoeuvre="hover", points=MAX_TASKS + 1).validate()
    with pytest.raises(InputError, match="runs"):
        default_tasks(10**9)
    assert len(default_tasks(2)) == 4


def test_the_bound_refuses_a_program_too_large():
    p = BoundProblem(start_m=(0, 0, -1), target_m=(1, 0, -1), duration_s=1e7)
    with pytest.raises(InputError, match="nodes; the limit is"):
        solve_bound(p, load_params())


def test_output_checks_create_nothing(tmp_path):
    before = sorted(tmp_path.rglob("*"))
    assert check_output_dir(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert check_output_file(tmp_path / "x" / "p.yaml", "--params") == tmp_path / "x" / "p.yaml"
    assert sorted(tmp_path.rglob("*")) == before


@pytest.mark.parametrize(
    "path, expect",
    [("/proc/x", "cannot write '/proc/x'"), ("/sys/none/x", "cannot write"),
     ("FILE", "exists and is not a directory"), ("FILE/sub", "is a file, not a folder"),
     ("N" * 300, "File name too long"), ("", "expected a folder path")],
)  # fmt: skip
def test_output_dir_problems_are_one_line_naming_the_path(tmp_path, path, expect):
    (tmp_path / "FILE").write_text("keep")
    path = str(tmp_path / path) if path and not path.startswith("/") else path
    with pytest.raises(InputError) as e:
        check_output_dir(path, "--out")
    msg = str(e.value)
    assert expect in msg and msg.startswith("--out: ") and "\n" not in msg
    assert (tmp_path / "FILE").read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["FILE"]


def test_output_file_checks(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(InputError, match="is a directory"):
        check_output_file(tmp_path / "d", "--params")
    f = tmp_path / "p.yaml"
    f.write_text("a: 1\n")
    assert check_output_file(f, "--params") == f and f.read_text() == "a: 1\n"
    if os.geteuid() != 0:  # root writes anywhere; the /proc case covers it
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        with pytest.raises(InputError, match="cannot write"):
            check_output_file(ro / "p.yaml", "--params")
