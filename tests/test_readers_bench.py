"""Bench exports as users have them (issue 9, "Readers"): each case on a SYNTHETIC file from
tests/data/make_reader_cases.py, read without editing, with a warning saying what was done."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from energympc.cli import main
from energympc.errors import InputError
from energympc.io.bench import read_bench
from energympc.io.esc import dshot_to_throttle
from energympc.io.tyto import read_tyto

DATA = Path(__file__).resolve().parent / "data" / "readers"
A = [0.4, 5.7476, 40.3886, 23.3858]  # the generator's current polynomial (tvc2.yaml)


def _fit(capsys, *argv):
    rc = main(["fit-current", *map(str, argv), "--json"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    return json.loads(out.out)


def _close_to_truth(d, tol=0.03):
    dF = np.linspace(*d["throttle_range"], 41)
    pv = np.polynomial.polynomial.polyval
    err = np.max(np.abs(pv(dF, d["polynomial_a"]) - pv(dF, A)))
    assert err < tol * pv(1.0, A), err


def test_blank_command_cells_are_skipped_with_a_warning(capsys):
    df = read_bench(DATA / "SYNTHETIC_blank_commands.csv")
    assert len(df) == 29 and np.isfinite(df["dF"]).all()
    (w,) = [w for w in df.attrs["warnings"] if w.startswith("skipped 4 rows")]
    assert "4 of them before the first command" in w and "lines 3-6" in w
    d = _fit(capsys, DATA / "SYNTHETIC_blank_commands.csv")
    assert any(x.startswith("skipped 4 rows") for x in d["warnings"])
    _close_to_truth(d)
    with pytest.raises(InputError, match="empty or NaN"):  # the strict reader still refuses
        read_tyto(DATA / "SYNTHETIC_blank_commands.csv")


def test_dshot_detected_and_forced(capsys):
    df = read_bench(DATA / "SYNTHETIC_dshot.csv")
    assert df["dF"].min() == 0.0 and df["dF"].max() == pytest.approx(1.0)
    assert any("read as DShot commands" in w for w in df.attrs["warnings"])
    d = _fit(capsys, DATA / "SYNTHETIC_dshot.csv")
    _close_to_truth(d)
    # forced as PWM, the same values are pulses far outside 1000-2000 us: the error says so
    rc = main(["fit-current", str(DATA / "SYNTHETIC_dshot.csv"), "--esc-protocol", "pwm"])
    err = capsys.readouterr().err
    assert rc == 2 and "--esc-range" in err and err.count("\n") == 1
    thr, n0 = dshot_to_throttle(np.array([0, 20, 48, 1048, 2047]), "x", "c")
    np.testing.assert_allclose(thr, [0, 0, 0, 1000 / 1999, 1.0])
    assert n0 == 2
    with pytest.raises(InputError, match="not a DShot value"):
        dshot_to_throttle(np.array([3000.0]), "x", "c")


def test_pwm_without_unit_is_assumed_pwm_and_said(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("Time (s),ESC signal,Current (A)\n0,1000,0.4\n1,1500,12\n2,2000,70\n")
    df = read_bench(p)
    np.testing.assert_allclose(df["dF"], [0, 0.5, 1])
    assert any("read as PWM pulses" in w for w in df.attrs["warnings"])


def test_header_less_whitespace_text_with_index_map(capsys, tmp_path):
    f = DATA / "SYNTHETIC_noheader.txt"
    d = _fit(
        capsys,
        f,
        "--no-header",
        "--map",
        "t_s=1",
        "--map",
        "dF=2:esc_us",
        "--map",
        "current_a=3:mA",
        "--map",
        "voltage_v=4",
    )
    _close_to_truth(d)
    assert d["n_points"] == 33
    # a column index beyond the file: one line naming the file and the index
    rc = main(
        [
            "fit-current",
            str(f),
            "--no-header",
            "--map",
            "dF=2:esc_us",
            "--map",
            "current_a=9",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "SYNTHETIC_noheader.txt" in err and "index 9 out of range" in err
    assert not (tmp_path / "o").exists()
    rc = main(["fit-current", str(f), "--no-header", "--map", "dF=pwm", "--map", "current_a=3"])
    assert rc == 2 and "1-based column index" in capsys.readouterr().err
    # without --no-header the first data row is not a header: the message suggests the option
    rc = main(["fit-current", str(f)])
    assert rc == 2 and "--no-header" in capsys.readouterr().err


def test_esc_us_header_in_cp1252(capsys):
    f = DATA / "SYNTHETIC_esc_us_cp1252.csv"
    assert b"ESC (\xb5s)" in f.read_bytes()  # really cp1252
    df = read_bench(f)
    assert df.attrs["columns"]["dF"] == "ESC (µs)" and df["dF"].max() == 1.0
    _close_to_truth(_fit(capsys, f))


def test_sweeps_separated_by_blank_lines(capsys):
    f = DATA / "SYNTHETIC_sweeps.csv"
    df = read_bench(f)
    assert list(np.bincount(df["sweep"]))[1:] == [11, 11, 11]
    assert (np.diff(df["t_s"]) > 0).all()  # time shifted to keep increasing
    w = " | ".join(df.attrs["warnings"])
    assert "3 sweeps separated by blank lines" in w and "time restarts in sweep(s) 2, 3" in w
    d = _fit(capsys, f)
    assert d["n_points"] == 33
    d2 = _fit(capsys, f, "--sweep", "2")
    assert d2["n_points"] == 11 and any("sweep 2 of 3 used" in x for x in d2["warnings"])
    rc = main(["fit-current", str(f), "--sweep", "4"])
    assert rc == 2 and "sweeps 1-3" in capsys.readouterr().err


def test_tare_offset_removed_with_its_value():
    df = read_bench(DATA / "SYNTHETIC_tare.csv")
    (w,) = [w for w in df.attrs["warnings"] if w.startswith("tare: thrust_n")]
    off = float(w.split("reads ")[1].split(" N")[0])
    assert off == pytest.approx(15 * 9.80665e-3, abs=0.01)  # the generator's +15 gf
    zero = df["dF"] == 0
    assert abs(df.loc[zero, "thrust_n"].mean()) < 1e-9
    top = df["dF"] == 1.0
    assert df.loc[top, "thrust_n"].mean() == pytest.approx(30.0, rel=0.01)
    # the current at zero command is the electronics' draw, not a tare: kept
    assert df.loc[zero, "current_a"].mean() == pytest.approx(A[0], abs=0.05)
    # a clean export is left alone (its zero-command thrust is within noise)
    clean = read_bench(DATA / "SYNTHETIC_esc_us_cp1252.csv")
    assert not any(w.startswith("tare") for w in clean.attrs["warnings"])


def test_supply_current_limit_excluded(capsys):
    f = DATA / "SYNTHETIC_supply_limit.csv"
    df = read_bench(f)
    (w,) = [w for w in df.attrs["warnings"] if w.startswith("supply current limit")]
    assert "14 samples at 30.0" in w and "excluded" in w
    pv = np.polynomial.polynomial.polyval
    assert pv(df["dF"].max(), A) < 30.0  # every point left is below the limit
    d = _fit(capsys, f)
    _close_to_truth(d, tol=0.02)
    # the battery sag of the shipped export is not a supply limit
    shipped = Path(__file__).resolve().parents[1] / "identification" / "bench"
    assert not any(
        "supply" in w for w in read_bench(shipped / "current_tyto.csv").attrs["warnings"]
    )


def test_pulse_range_beyond_default_names_esc_range(capsys):
    f = DATA / "SYNTHETIC_wide_pulse.csv"
    rc = main(["fit-current", str(f)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert "SYNTHETIC_wide_pulse.csv" in err and "'ESC signal (µs)'" in err and "--esc-range" in err
    d = _fit(capsys, f, "--esc-range", "900", "2100")
    _close_to_truth(d)


def test_motor_stopped_while_commanded_is_excluded(tmp_path):
    rows = ["Time (s),ESC signal (µs),Voltage (V),Current (A),Motor Electrical Speed (RPM)"]
    for k, pwm in enumerate(range(1300, 1700, 28)):
        stopped = pwm >= 1636  # the ESC cuts out (as in a real export that ran the pack flat)
        rows.append(
            f"{3.5 * k},{pwm},{6.9 - 0.01 * k},{0.02 if stopped else 0.6 + 0.05 * k},"
            f"{0 if stopped else 10000 + 500 * k}"
        )
    p = tmp_path / "cut.csv"
    p.write_text("\n".join(rows) + "\n")
    df = read_bench(p)
    assert len(df) == 12 and (df["rpm"] > 0).all()
    assert any("motor stopped while commanded: 3 samples" in w for w in df.attrs["warnings"])


def test_dshot_forced_where_values_look_like_pwm(tmp_path):
    p = tmp_path / "d.csv"
    vals = np.arange(1048, 2048, 100)
    p.write_text(
        "Time (s),ESC signal,Current (A)\n"
        + "\n".join(f"{k},{v},{1 + k}" for k, v in enumerate(vals))
        + "\n"
    )
    auto = read_bench(p)  # 1048-1948: plausible PWM, so assumed PWM, and said so
    assert any("use --esc-protocol dshot" in w for w in auto.attrs["warnings"])
    np.testing.assert_allclose(auto["dF"], (vals - 1000) / 1000)
    forced = read_bench(p, esc_protocol="dshot")
    np.testing.assert_allclose(forced["dF"], (vals - 48) / 1999)
