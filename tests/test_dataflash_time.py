"""Old ArduPilot CURR records without a time field (ArduCopter 3.0 text logs): the clock rebuilt
from the on-board charge integral CurrTot (energympc.io.dataflash.charge_clock).

All logs here are SYNTHETIC, written by write_dataflash in the ArduCopter 3.0 CURR layout
('hIhhhf': Thr, ThrInt, Volt [cV], Curr [cA], Vcc, CurrTot [mAh]). Assumptions: the record is
logged every P0 seconds exactly; the current is a smooth profile I(t) = I0 (1 + 0.6 sin(2 pi t /
60 s)); CurrTot is the exact charge integral rounded down to whole mAh (as a firmware that logs
integer mAh does); Volt = 12.6 V - 0.02 ohm x I."""

from __future__ import annotations

import numpy as np
import pytest

from energympc.io.battery_log import read_battery_log
from energympc.io.dataflash import charge_clock, read_dataflash, write_dataflash

W = 2 * np.pi / 60.0


def _current(t, i0):
    return i0 * (1 + 0.6 * np.sin(W * t))


def _charge_mah(t, i0):
    """Exact integral of _current from 0 to t, in mAh."""
    return i0 * (t + 0.6 * (1 - np.cos(W * t)) / W) / 3.6


def _rows(t, i0, *, mah=None):
    i = _current(t, i0)
    q = np.floor(_charge_mah(t, i0)) if mah is None else mah
    v = 12.6 - 0.02 * i
    return [
        (int(300 + 10 * ik), 0, int(round(100 * vk)), int(round(100 * ik)), 5000, float(qk))
        for ik, vk, qk in zip(i, v, q, strict=True)
    ]


def _write(path, rows, fmt="hIhhhf", cols=("Thr", "ThrInt", "Volt", "Curr", "Vcc", "CurrTot")):
    write_dataflash(path, {"CURR": (fmt, list(cols), rows)})
    return path


def _clock_warning(warnings):
    return [w for w in warnings if "TimeUS/TimeMS" in w]


@pytest.mark.parametrize(
    ("period_s", "i0_a", "n"),
    [(0.5, 6.0, 600), (0.5, 20.0, 300), (1.0, 15.0, 300)],  # 6 A at 0.5 s: < 1 mAh a record
)
def test_period_recovered_from_integer_currtot(tmp_path, period_s, i0_a, n):
    t_true = period_s * np.arange(n)
    p = _write(tmp_path / "old.log", _rows(t_true, i0_a))
    df = read_battery_log(p)
    t = df["t_s"].to_numpy()
    assert len(t) == n
    dt = np.diff(t)
    np.testing.assert_allclose(dt, dt[0], rtol=1e-9)  # uniform k*P
    assert dt[0] == pytest.approx(period_s, rel=0.01)
    assert np.max(np.abs(t - t_true)) < 0.01 * t_true[-1]
    (w,) = _clock_warning(df.attrs["warnings"])
    assert "reconstructed from CurrTot" in w and f"P = {dt[0]:.4g} s" in w
    assert f"over {n - 1} intervals" in w and "IQR" in w
    assert "pymavlink's estimate" not in w
    # the log's own throttle is kept (no RCOU/CTUN alignment by estimated times)
    assert any("CURR.Thr (in the battery record itself" in w for w in df.attrs["warnings"])


def test_charge_on_the_rebuilt_clock_matches_currtot_and_the_truth(tmp_path):
    # conservation: integrating the logged current over the rebuilt times gives the charge
    # CurrTot counted on board, and the true charge of the profile, to a few %
    t_true = 1.0 * np.arange(400)
    p = _write(tmp_path / "q.log", _rows(t_true, 12.0))
    df = read_battery_log(p)
    q_int = np.trapezoid(df["current_a"], df["t_s"]) / 3.6
    q_log = df["discharged_mah"].iloc[-1] - df["discharged_mah"].iloc[0]
    q_true = _charge_mah(t_true[-1], 12.0)
    assert q_int == pytest.approx(q_log, rel=0.02)
    assert q_int == pytest.approx(q_true, rel=0.02)


def test_no_current_keeps_pymavlink_estimate_and_says_why(tmp_path):
    t = 1.0 * np.arange(50)
    p = _write(tmp_path / "zero.log", _rows(t, 0.0, mah=np.zeros(50)))
    d = read_dataflash(p)
    (w,) = _clock_warning(d["warnings"])
    assert "times are pymavlink's estimate" in w and "not measured" in w
    assert "not reconstructed from CurrTot: no current flows" in w


def test_too_few_intervals_keeps_pymavlink_estimate(tmp_path):
    t = 1.0 * np.arange(8)
    p = _write(tmp_path / "short.log", _rows(t, 30.0))
    (w,) = _clock_warning(read_dataflash(p)["warnings"])
    assert "pymavlink's estimate" in w and "fewer than 10" in w


def test_logging_gap_makes_the_estimates_disagree_and_falls_back(tmp_path):
    # 1 s records, but no record for 150 s in the middle while 20 A flow: the record-wide
    # period takes the gap's charge, the median does not -> not a fixed rate, no rebuilt clock
    t = np.r_[np.arange(0, 150.0), np.arange(300, 450.0)]
    p = _write(tmp_path / "gap.log", _rows(t, 20.0))
    (w,) = _clock_warning(read_dataflash(p)["warnings"])
    assert "pymavlink's estimate" in w and "differ by more than 10 %" in w


def test_time_field_is_never_replaced(tmp_path):
    # TimeMS present (jittered, not a fixed rate) with a CurrTot: the logged times are used as is
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.5, 1.5, 200))
    rows = [(int(round(1000 * tk)),) + r for tk, r in zip(t, _rows(t, 15.0), strict=True)]
    cols = ("TimeMS", "Thr", "ThrInt", "Volt", "Curr", "Vcc", "CurrTot")
    p = _write(tmp_path / "ms.log", rows, fmt="IhIhhhf", cols=cols)
    d = read_dataflash(p)
    np.testing.assert_array_equal(d["t_s"], np.array([r[0] for r in rows]) * 1e-3)
    assert not _clock_warning(d["warnings"])


def test_charge_clock_skips_a_currtot_reset():
    t = 1.0 * np.arange(200)
    i = _current(t, 10.0)
    q = np.floor(_charge_mah(t, 10.0))
    q[120:] -= q[120]  # the counter restarts (e.g. a reboot): that interval is skipped
    period, info = charge_clock(i, q)
    assert period == pytest.approx(1.0, rel=0.01)
    assert info["n_intervals"] == 198 and info["n_resets"] == 1
