"""Bad input exits 2 with one line naming the file and the column/topic, and writes nothing."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from energympc.cli import main

CMD_HEAD = "t_s,dR,dP,dF,dFdiff\n"


def _thrust_files(tmp: Path, ft_text: str | None = None, cmd_text: str | None = None):
    """A small valid thrust experiment (commands + sensor CSV) that tests then corrupt."""
    t = np.arange(0.0, 12.0, 0.02)
    dF = np.where(t < 2, 0.0, np.minimum(np.floor((t - 2) / 2) + 1, 4) / 10)
    rows = "".join(f"{a:.2f},0,0,{b:.1f},0\n" for a, b in np.column_stack([t, dF]))
    (tmp / "cmd.csv").write_text(cmd_text or CMD_HEAD + rows)
    ts = np.arange(0.0, 12.0, 0.005)
    fd = -12 * np.interp(ts, t, dF)
    (tmp / "ft.csv").write_text(
        ft_text or "time,Fz\n" + "".join(f"{a:.3f},{b:.4f}\n" for a, b in np.column_stack([ts, fd]))
    )
    exp = tmp / "thrust.yaml"
    exp.write_text(
        textwrap.dedent("""\
        kind: thrust
        recordings:
          - {file: cmd.csv, columns: [t_s, dR, dP, dF, dFdiff]}
          - {file: ft.csv, columns: {t_s: time, fd_n: Fz}}
        bias: {fd_n: 0.0}
        mass_kg: 1.0e-9
        settle_s: 0.5
        """)
    )
    return exp


def _fails(capsys, tmp: Path, argv: list[str], *must_contain: str):
    out_dir, params = tmp / "out", tmp / "params.yaml"
    rc = main([*argv, "--out", str(out_dir), "--params", str(params)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for s in must_contain:
        assert s in err, err
    assert not out_dir.exists() and not params.exists()  # nothing written
    return err


def test_valid_fixture_works(tmp_path, capsys):
    rc = main(["identify", str(_thrust_files(tmp_path)), "--params", str(tmp_path / "p.yaml")])
    assert rc == 0 and (tmp_path / "p.yaml").exists()
    capsys.readouterr()


def test_misnamed_column(tmp_path, capsys):
    exp = _thrust_files(tmp_path, ft_text="time,Fx\n0,1\n0.005,2\n")
    _fails(capsys, tmp_path, ["identify", str(exp)], "ft.csv", "missing column 'Fz'", "Fx")


def test_missing_channel_for_the_kind(tmp_path, capsys):
    exp = _thrust_files(tmp_path)
    exp.write_text(exp.read_text().replace("fd_n: Fz", "fn_n: Fz"))
    _fails(capsys, tmp_path, ["identify", str(exp)], "thrust.yaml", "fd_n")


@pytest.mark.parametrize(
    "body,what",
    [
        ("0,1\n0.005,nan\n0.010,3\n", "row 2: empty or NaN"),
        ("0,1\n0.005,\n0.010,3\n", "row 2: empty or NaN"),
        ("0,1\n0.005,abc\n0.010,3\n", "row 2: expected a number, got 'abc'"),
        ("0,1\n0.010,2\n0.005,3\n", "unsorted timestamp"),
        ("0,1\n0.005,2\n0.005,3\n", "duplicate timestamp"),
    ],
    ids=["nan", "empty-cell", "non-numeric", "unsorted", "duplicate"],
)
def test_bad_cells_and_timestamps(tmp_path, capsys, body, what):
    exp = _thrust_files(tmp_path, ft_text="time,Fz\n" + body)
    col = "'time'" if "timestamp" in what else "'Fz'"
    _fails(capsys, tmp_path, ["identify", str(exp)], "ft.csv", col, what)


def test_empty_file(tmp_path, capsys):
    exp = _thrust_files(tmp_path)
    (tmp_path / "ft.csv").write_text("")
    _fails(capsys, tmp_path, ["identify", str(exp)], "ft.csv", "file is empty")
    (tmp_path / "e.csv").write_text("")
    _fails(capsys, tmp_path, ["fit-current", str(tmp_path / "e.csv")], "e.csv", "empty")


def test_one_bad_experiment_stops_all_writes(tmp_path, capsys):
    good = _thrust_files(tmp_path)
    bad = tmp_path / "bad.yaml"
    bad.write_text("kind: thrust\nrecordings:\n  - {file: nowhere.csv, columns: [t_s]}\n")
    _fails(capsys, tmp_path, ["identify", str(good), str(bad)], "nowhere.csv", "not found")


def test_unknown_experiment_key(tmp_path, capsys):
    exp = _thrust_files(tmp_path)
    exp.write_text(exp.read_text().replace("settle_s", "setle_s"))
    _fails(capsys, tmp_path, ["identify", str(exp)], "thrust.yaml", "setle_s", "settle_s")


def test_too_few_throttle_levels_for_the_order(tmp_path, capsys):
    f = tmp_path / "few.csv"
    f.write_text("thr,I\n" + "".join(f"{x},{1 + 20 * x * x}\n" for x in (0.2, 0.4, 0.6) * 4))
    argv = ["fit-current", str(f), "--map", "dF=thr", "--map", "current_a=I", "--order", "3"]
    _fails(capsys, tmp_path, argv, "few.csv", "column 'dF'", "3 distinct throttle level(s)",
           "order 3 needs at least 5")  # fmt: skip


def test_tyto_without_current_column(tmp_path, capsys):
    f = tmp_path / "tyto.csv"
    f.write_text("Time (s),ESC signal (µs),Thrust (gf),Voltage (V),\n0,1000,0,16.8,\n1,1500,900,"
                 "16.5,\n")  # fmt: skip
    _fails(capsys, tmp_path, ["fit-current", str(f)], "tyto.csv", "Current (A)")


def test_tyto_nan_current(tmp_path, capsys):
    f = tmp_path / "tyto.csv"
    f.write_text("Time (s),ESC signal (µs),Thrust (gf),Current (A),\n0,1000,0,0.4,\n1,1500,900,"
                 ",\n2,2000,1800,40,\n")  # fmt: skip
    _fails(capsys, tmp_path, ["fit-current", str(f)], "tyto.csv", "'Current (A)' row 2")


def test_bag_without_the_topic(tmp_path, capsys):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    F = ts.types["std_msgs/msg/Float64"]
    with Writer(tmp_path / "bag", version=8) as w:
        c = w.add_connection("/other", F.__msgtype__, typestore=ts)
        w.write(c, 1, ts.serialize_cdr(F(data=1.0), F.__msgtype__))
    exp = tmp_path / "cur.yaml"
    exp.write_text("kind: current\nrecordings:\n  - {file: bag, topics: {/battery: {current_a: "
                   "current}, /cmd: {dF: data}}}\n")  # fmt: skip
    _fails(capsys, tmp_path, ["fit-current", str(exp)], "bag", "topic '/battery' not in the bag",
           "/other")  # fmt: skip
    thrust = tmp_path / "thrust.yaml"
    thrust.write_text("kind: thrust\nrecordings:\n  - {file: bag, topics: {/bota/wrench: {fd_n: "
                      "wrench.force.z}}}\n")  # fmt: skip
    _fails(capsys, tmp_path, ["identify", str(thrust)], "topic '/bota/wrench'")
