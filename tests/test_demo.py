"""`energympc demo`: the main job end to end on built-in defaults."""

from __future__ import annotations

import json

import numpy as np

from energympc.cli import main
from energympc.identification.current_samples import shipped_bench_csv
from energympc.vehicle.parameters import load_params


def test_demo_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--points", "3", "--no-progress", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["manoeuvre"] == "relocate_2m" and s["solver"] == "sqp-rti/riccati-pdas"
    assert len(s["points"]) == 3 and all(p["reached"] for p in s["points"])
    # the energy weight buys battery at the price of tracking, in the demo too
    a, b = s["points"][0], s["points"][-1]
    assert b["charge_mah"] < a["charge_mah"] and b["tracking_rms_m"] > a["tracking_rms_m"]
    assert s["bound"]["charge_mah"] < min(p["charge_mah"] for p in s["points"])
    # the current curve is the fit of the shipped bench recording, in a valid parameter file
    assert s["current_fit"]["source"] == str(shipped_bench_csv())
    fitted = load_params(out / "params_fitted.yaml")
    assert np.allclose(fitted.battery["current_a"]["a"], s["current_fit"]["polynomial_a"],
                       rtol=1e-5)  # fmt: skip
    assert s["current_fit"]["r2"] > 0.99
    for name in ("relocate_2m_runs.csv", "relocate_2m_front.png", "relocate_2m_summary.md",
                 "relocate_2m_timeseries.png", "summary.json", "fit_current.json"):  # fmt: skip
        assert (out / name).stat().st_size > 200, name


def test_demo_bad_bench_file_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--bench", str(tmp_path / "none.csv")]) == 2
    err = capsys.readouterr().err.strip()
    assert "none.csv" in err and "\n" not in err
    assert not out.exists()


def test_use_against_hover_reads_in_words():
    """The bound may sit below hover (studies/bound.py: drag and a final sink carry weight): the
    demo says "below", not "-0.003 above"."""
    from energympc.studies.demo import vs_hover

    assert vs_hover(-0.00309, "Wh") == "0.00309 Wh below hovering as long"
    assert vs_hover(0.0267, "Wh") == "0.0267 Wh above hovering as long"
