"""The escapes of issue 17 (Build item 9): an output path that cannot be written and YAML numbers
that PyYAML leaves as text end in one line on stderr and exit 2, with no traceback; an
interrupted command leaves its output folder complete or absent, never half-written."""

import os
import signal

import pytest

import energympc.io.atomic as atomic
from energympc.cli import main
from energympc.errors import InputError
from energympc.vehicle.parameters import DATA, load_constraints, load_params, read_yaml


def _one_line_exit_2(capsys, argv, *expect):
    try:
        code = main(argv)
    except SystemExit as e:  # argparse-level errors
        code = e.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for text in expect:
        assert text in err, err
    return err


# ---- output paths that cannot be written --------------------------------------------------
# every command that writes a folder, with the option naming it; inputs need not exist, as the
# outputs are checked first
OUT_DIRS = [
    (["export-c", "{}"], "DIR"),
    (["bench", "--emit-c", "{}"], "--emit-c"),
    (["simulate", "--duration", "0.1", "--out", "{}"], "--out"),
    (["run", "--duration", "0.1", "--out", "{}"], "--out"),
    (["pareto", "--manoeuvre", "hover", "--points", "3", "--out", "{}"], "--out"),
    (["robustness", "--runs", "1", "--out", "{}"], "--out"),
    (["demo", "--points", "3", "--out", "{}"], "--out"),
    (["fit-battery", "log.csv", "--cells", "4", "--out", "{}"], "--out"),
    (["fit-current", "bench.csv", "--out", "{}"], "--out"),
    (["fit-propulsion", "bench.csv", "--out", "{}"], "--out"),
    (["identify", "experiment.yaml", "--out", "{}"], "--out"),
]
PARAMS_FILES = [  # the commands that write a parameter file back
    ["fit-battery", "log.csv", "--cells", "4", "--params", "{}"],
    ["fit-current", "bench.csv", "--params", "{}"],
    ["fit-propulsion", "bench.csv", "--params", "{}"],
    ["identify", "experiment.yaml", "--params", "{}"],
]


def _argv(template, path):
    return [a.format(path) for a in template]


@pytest.mark.parametrize("template, option", OUT_DIRS, ids=[t[0] for t, _ in OUT_DIRS])
def test_an_output_folder_that_is_a_file_or_under_one_is_one_line(tmp_path, capsys, monkeypatch,
                                                                   template, option):  # fmt: skip
    monkeypatch.chdir(tmp_path)
    f = tmp_path / "afile"
    f.write_text("keep me")
    _one_line_exit_2(capsys, _argv(template, f), f"{option}: ", str(f), "is not a directory")
    _one_line_exit_2(capsys, _argv(template, f / "sub"), f"{option}: ", "is a file, not a folder")
    assert f.read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing created


@pytest.mark.parametrize("template, option", OUT_DIRS, ids=[t[0] for t, _ in OUT_DIRS])
def test_an_output_folder_in_a_read_only_place_is_one_line(tmp_path, capsys, monkeypatch,
                                                           template, option):  # fmt: skip
    monkeypatch.chdir(tmp_path)
    # /proc takes no new entries, even from root (who writes through any mode bits)
    _one_line_exit_2(capsys, _argv(template, "/proc/energympc-out"), f"{option}: ",
                     "cannot write '/proc/energympc-out'")  # fmt: skip
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        _one_line_exit_2(capsys, _argv(template, ro / "out"), f"{option}: ", "cannot write")
        assert list(ro.iterdir()) == []


@pytest.mark.parametrize("template", PARAMS_FILES, ids=[t[0] for t in PARAMS_FILES])
def test_a_parameter_file_that_cannot_be_written_is_one_line(tmp_path, capsys, monkeypatch,
                                                             template):  # fmt: skip
    monkeypatch.chdir(tmp_path)
    (tmp_path / "adir").mkdir()
    _one_line_exit_2(capsys, _argv(template, tmp_path / "adir"), "--params: ", "is a directory")
    _one_line_exit_2(capsys, _argv(template, "/proc/energympc.yaml"), "--params: ",
                     "cannot write '/proc/energympc.yaml'")  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir"]


# ---- YAML numbers in the forms YAML 1.1 leaves as text ------------------------------------
FORMS = [("1e6", 1e6), ("1E6", 1e6), ("-2e-3", -2e-3), ("+5e2", 500.0), (".5e3", 500.0),
         ("-.5", -0.5), ("+.5E+1", 5.0), ("1_000.5e-3", 1.0005), ("1.0e+6", 1e6), ("3.", 3.0),
         ("1e06", 1e6)]  # fmt: skip


def _constraints_with(tmp_path, key_line, new_line):
    text = (DATA / "constraints.yaml").read_text()
    assert text.count(key_line) == 1
    p = tmp_path / "constraints.yaml"
    p.write_text(text.replace(key_line, new_line))
    return p


def _params_with(tmp_path, key_line, new_line):
    text = (DATA / "tvc2.yaml").read_text()
    assert text.count(key_line) == 1
    p = tmp_path / "tvc2.yaml"
    p.write_text(text.replace(key_line, new_line))
    return p


@pytest.mark.parametrize("form, value", FORMS)
def test_every_float_form_is_a_number_in_a_constraints_file(tmp_path, form, value):
    p = _constraints_with(tmp_path, "z_max_m: 0.0 ", f"z_max_m: {form} ")
    z = load_constraints(p).z_max_m
    assert isinstance(z, float) and z == pytest.approx(value, rel=1e-15)


def test_the_issues_horizon_and_an_integer_in_exponent_form(tmp_path):
    c = load_constraints(_constraints_with(tmp_path, "horizon_s: 2.0", "horizon_s: 25e-1"))
    assert c.nmpc["horizon_s"] == 2.5
    c = load_constraints(_constraints_with(tmp_path, "nodes: 25", "nodes: 2.5e1"))
    assert c.nmpc["nodes"] == 25 and isinstance(c.nmpc["nodes"], int)
    assert read_yaml(_constraints_with(tmp_path, "horizon_s: 2.0", "horizon_s: 1e6"))["nmpc"][
        "horizon_s"] == 1e6  # fmt: skip


@pytest.mark.parametrize("form", ["104e-2", "1.04E0", "+1.04e0", ".104e1", "10_4e-2"])
def test_float_forms_in_a_params_file(tmp_path, form):
    p = load_params(_params_with(tmp_path, "mass_kg: 1.04 ", f"mass_kg: {form} "))
    assert p.mass_kg == pytest.approx(1.04, rel=1e-15)


def test_infinities_are_numbers_as_yaml_has_them_and_are_refused_as_such(tmp_path):
    for form, sign in ((".inf", 1), ("-.inf", -1), ("+.inf", 1)):
        p = _constraints_with(tmp_path, "z_max_m: 0.0 ", f"z_max_m: {form} ")
        z = read_yaml(p)["bounds"]["z_max_m"]
        assert isinstance(z, float) and z == sign * float("inf")
        with pytest.raises(InputError, match="key 'bounds.z_max_m': expected a finite number"):
            load_constraints(p)


def test_text_that_is_no_number_stays_text(tmp_path):
    for plain in ("1e6x", "e5", "1e", "..5", "1_e5", "inf", "nan", "0x1.8p1"):
        p = _params_with(tmp_path, "  source: momentum-theory prior (synthetic default)",
                         f"  source: {plain}")  # fmt: skip
        assert load_params(p).battery["source"] == plain
    p = _params_with(tmp_path, "  source: momentum-theory prior (synthetic default)",
                     "  source: '1e6'")  # fmt: skip
    assert load_params(p).battery["source"] == "1e6"  # quoted: a string, as YAML says
    # and YAML's own readings stay: ints, octal, dates
    p = _constraints_with(tmp_path, "nodes: 25", "nodes: 0x19")
    assert read_yaml(p)["nmpc"]["nodes"] == 25


def test_a_number_key_given_text_is_one_line_from_the_cli(tmp_path, capsys):
    p = _constraints_with(tmp_path, "horizon_s: 2.0", "horizon_s: 1e6x")
    out = tmp_path / "out"
    _one_line_exit_2(capsys, ["simulate", "--constraints", str(p), "--out", str(out)], str(p),
                     "key 'nmpc.horizon_s'", "'1e6x'")  # fmt: skip
    assert not out.exists()


# ---- nothing half-written -------------------------------------------------------------------
def _interrupt_on_call(monkeypatch, module, name, n):
    """``module.name`` raises KeyboardInterrupt (Ctrl-C) on its ``n``-th call."""
    real, calls = getattr(module, name), []

    def writer(*args, **kwargs):
        calls.append(1)
        if len(calls) == n:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, writer)
    return calls


def _snapshot(folder):
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else None
            for p in sorted(folder.rglob("*"))}  # fmt: skip


SIMULATE = ["simulate", "--manoeuvre", "hover", "--controller", "pid", "--duration", "0.2"]
SIMULATE_FILES = ["controls.csv", "current.png", "inputs.png", "metrics.json", "run.csv",
                  "soc.png", "states.png"]  # fmt: skip


def test_ctrl_c_between_two_writes_of_simulate_leaves_the_folder_complete_or_absent(
    tmp_path, capsys, monkeypatch
):
    out = tmp_path / "runs" / "hover"
    with monkeypatch.context() as m:  # Ctrl-C while controls.csv is written, after run.csv
        calls = _interrupt_on_call(m, atomic, "write_csv", 2)
        assert main([*SIMULATE, "--out", str(out)]) == 130
        assert len(calls) == 2
    assert "interrupted" in capsys.readouterr().err
    assert not out.exists()
    assert [p.name for p in tmp_path.rglob("*")] == ["runs"]  # no temporary folder left

    assert main([*SIMULATE, "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == SIMULATE_FILES
    before = _snapshot(out)
    with monkeypatch.context() as m:  # the second run into the complete folder: cut short
        _interrupt_on_call(m, atomic, "write_json", 1)  # metrics.json, the last file
        assert main([*SIMULATE, "--duration", "0.4", "--out", str(out)]) == 130
    assert _snapshot(out) == before  # the earlier run, whole
    assert [p.name for p in (tmp_path / "runs").iterdir()] == ["hover"]


def test_ctrl_c_between_two_writes_of_run_leaves_no_folder(tmp_path, capsys, monkeypatch):
    out = tmp_path / "flight"
    calls = _interrupt_on_call(monkeypatch, atomic, "write_json", 2)  # metrics.json, after events
    argv = ["run", "--manoeuvre", "hover", "--duration", "0.2", "--no-report", "--out", str(out)]
    assert main(argv) == 130
    assert len(calls) == 2 and list(tmp_path.iterdir()) == []


def test_export_c_interrupted_writes_no_project(tmp_path, monkeypatch):
    from energympc.bench.export import export_project

    out = tmp_path / "nmpc_c"
    calls = _interrupt_on_call(monkeypatch, atomic, "write_text", 3)
    with pytest.raises(KeyboardInterrupt):
        export_project(out)
    assert len(calls) == 3 and list(tmp_path.iterdir()) == []


def test_staged_folder_moves_all_or_nothing(tmp_path):
    dest = tmp_path / "a" / "out"
    with pytest.raises(ValueError), atomic.staged_folder(dest) as tmp:
        atomic.write_text(tmp / "one.txt", "1")
        raise ValueError("a writer failed")
    assert not dest.exists() and list((tmp_path / "a").iterdir()) == []
    with atomic.staged_folder(dest) as tmp:
        atomic.write_text(tmp / "one.txt", "1")
        atomic.write_text(tmp / "sub" / "two.txt", "2")
        assert not dest.exists()  # nothing in place before the block ends
        paths = atomic.final_paths([tmp / "one.txt", tmp / "sub" / "two.txt"], tmp, dest)
    assert paths == [dest / "one.txt", dest / "sub" / "two.txt"]
    assert [p.read_text() for p in paths] == ["1", "2"]
    assert oct(dest.stat().st_mode & 0o777) == oct(0o777 & ~atomic._umask())
    # into the existing folder: same names replaced, other files (a study's store) kept
    (dest / "store.jsonl").write_text("keep")
    with atomic.staged_folder(dest) as tmp:
        atomic.write_text(tmp / "one.txt", "new")
        assert (dest / "one.txt").read_text() == "1"
    assert (dest / "one.txt").read_text() == "new" and (dest / "store.jsonl").read_text() == "keep"
    assert sorted(p.name for p in dest.iterdir()) == ["one.txt", "store.jsonl", "sub"]


def test_a_file_may_not_replace_a_folder_and_nothing_moves(tmp_path):
    (tmp_path / "sub").mkdir()
    with pytest.raises(InputError, match="is a folder, cannot be replaced"), \
            atomic.staged_folder(tmp_path) as tmp:  # fmt: skip
        atomic.write_text(tmp / "first.txt", "1")
        atomic.write_text(tmp / "sub", "a file where a folder is")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub"]


def test_ctrl_c_during_the_moves_waits_for_the_last(tmp_path, monkeypatch):
    dest = tmp_path / "out"
    dest.mkdir()
    real, moved = os.replace, []

    def replace(src, dst):  # Ctrl-C right after the first file is in place
        real(src, dst)
        moved.append(dst)
        if len(moved) == 1:
            signal.raise_signal(signal.SIGINT)

    with pytest.raises(KeyboardInterrupt):
        with atomic.staged_folder(dest) as tmp:
            for name in ("a.csv", "b.csv", "c.json"):
                atomic.write_text(tmp / name, name)
            monkeypatch.setattr(atomic.os, "replace", replace)
    monkeypatch.undo()
    assert len(moved) == 3
    assert sorted(p.name for p in dest.iterdir()) == ["a.csv", "b.csv", "c.json"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
