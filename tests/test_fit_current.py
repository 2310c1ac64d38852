"""fit-current: models, cross-validated order, cvxpy constraints, warnings, parameter update."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from energympc.cli import main
from energympc.identification.current import fit_current
from energympc.io.ulog import write_ulog
from energympc.vehicle.model import ISOC, NX, get_model, param_vector
from energympc.vehicle.parameters import load_params

BENCH = Path(__file__).resolve().parents[1] / "identification" / "bench"
TYTO = BENCH / "current_tyto.csv"
SATURATED = BENCH / "current_tyto_saturated.csv"


def _json(capsys, argv):
    rc = main(argv)
    out = capsys.readouterr()
    assert rc == 0, out.err
    return json.loads(out.out)


def _levels(fn, levels=None, reps=5, noise=0.05, seed=0, **cols):
    levels = np.linspace(0, 1, 11) if levels is None else levels
    rng = np.random.default_rng(seed)
    x = np.repeat(levels, reps)
    df = pd.DataFrame({"dF": x, "current_a": fn(x) + rng.normal(0, noise, len(x)), **cols})
    df.attrs["source"] = "synthetic-test"
    return df


def test_tyto_export_with_no_column_options(capsys):
    d = _json(capsys, ["fit-current", str(TYTO), "--json"])
    for key in ("model", "coefficients", "throttle_range", "r2", "rmse_a", "n_points", "warnings"):
        assert key in d
    assert d["model"] == "poly" and d["order"] == 3  # the twin's truth is the cubic of tvc2.yaml
    assert d["throttle_range"] == [0.0, 1.0] and d["n_points"] == 84 and d["r2"] > 0.999
    truth = load_params().battery["current_a"]["a"]
    dF = np.linspace(0, 1, 51)
    pv = np.polynomial.polynomial.polyval
    assert np.max(np.abs(pv(dF, d["polynomial_a"]) - pv(dF, truth))) < 0.02 * pv(1.0, truth)
    assert not any("saturation" in w for w in d["warnings"])
    # the synthetic bench is a stiff supply at V_ref (identification/synthetic.py): no sag
    assert not any("voltage sag" in w for w in d["warnings"])


def test_saturating_bench_says_so(capsys):
    d = _json(capsys, ["fit-current", str(SATURATED), "--json"])
    sat = [w for w in d["warnings"] if w.startswith("saturation")]
    assert any("current plateaus" in w for w in sat) and any("thrust plateaus" in w for w in sat)
    # a cubic cannot bend into a plateau without dipping at low throttle: constraint active
    assert d["constraint_active"] and "monotonicity" in d["constraint"]
    dF = np.linspace(0, 1, 201)
    cur = np.polynomial.polynomial.polyval(dF, d["polynomial_a"])
    assert np.all(np.diff(cur) >= -1e-6) and np.all(cur >= -1e-6)


def test_cross_validation_picks_the_true_order():
    lin = fit_current(_levels(lambda x: 1.0 + 12.0 * x))
    assert lin.order == 1 and lin.a[0] == pytest.approx(1.0, abs=0.05)
    quad = fit_current(_levels(lambda x: 0.5 + 2.0 * x + 30.0 * x**2))
    assert quad.order == 2 and quad.a[2] == pytest.approx(30.0, rel=0.02)


def test_dfdiff_term_and_nonnegative_a_diff():
    rng = np.random.default_rng(1)
    x = np.repeat(np.linspace(0.2, 0.8, 7), 6)
    dd = np.tile([-0.2, -0.1, 0, 0, 0.1, 0.2], 7)
    y = 0.5 + 5 * x + 40 * x**2 + 15.0 * dd**2 + rng.normal(0, 0.02, len(x))
    df = pd.DataFrame({"dF": x, "dFdiff": dd, "current_a": y})
    f = fit_current(df, order=2, with_diff=True)
    assert f.a_diff == pytest.approx(15.0, rel=0.05)
    assert f.battery_section()["current_a"]["a_diff"] == f.a_diff


def test_physics_model_converted_to_the_polynomial(capsys):
    d = _json(capsys, ["fit-current", str(TYTO), "--model", "physics", "--json"])
    conv = d["conversion_to_polynomial"]
    assert conv["polynomial_order"] == 3 and conv["max_abs_error_a"] < 0.5
    assert d["coefficients"]["I0_a"] >= 0 and d["coefficients"]["k_a_v_per_n1.5"] > 0
    assert d["r2"] > 0.99


def test_warnings_poor_fit_few_levels_extrapolation():
    f = fit_current(_levels(lambda x: 2 + 10 * x, levels=np.linspace(0.3, 0.6, 4), noise=1.0))
    text = " | ".join(f.warnings)
    assert "too few distinct throttle levels (4)" in text
    assert "extrapolation: measured dF in [0.30, 0.60]" in text
    assert "poor fit" in text and f.r2 < 0.95


def test_params_update_feeds_the_model_soc_at_once(tmp_path, capsys):
    params = tmp_path / "p.yaml"
    d = _json(capsys, ["fit-current", str(SATURATED), "--params", str(params), "--json"])
    p = load_params(params)
    b = p.battery
    assert b["current_a"]["a"] == pytest.approx(d["polynomial_a"], rel=1e-5)
    assert b["current_a"]["throttle_range"] == [0.0, 1.0]
    assert "fit-current current_tyto_saturated.csv" in b["source"]
    assert p.data["thrust_n"] == load_params().data["thrust_n"]  # other keys kept
    x = np.zeros(NX)
    x[9], x[ISOC] = 1.0, 80.0
    u = np.array([0.0, 0.0, 0.7, 0.0])
    model = get_model()
    pv = param_vector(p)
    # at the bench voltage the model draws the fitted polynomial; in flight the pack voltage
    # sets the current (P = V I, battery package), and the SOC integrates that current
    i_bench = float(model.current_bench(u, pv))
    assert i_bench == pytest.approx(np.polynomial.polynomial.polyval(0.7, b["current_a"]["a"]))
    i_model = float(model.current(x, u, pv))
    soc_rate = float(model.f(x, u, pv, np.zeros(3))[ISOC])
    assert soc_rate == pytest.approx(-100 * i_model / (3600 * b["capacity_ah"]))


def test_ulog_and_generic_csv_inputs(tmp_path, capsys):
    t = np.arange(0.0, 8.0, 0.05)
    thr = np.floor(t) / 8
    tm = (1e6 * t).astype(np.uint64)
    write_ulog(tmp_path / "f.ulg", {
        "actuator_motors": {"timestamp": tm, "control[0]": thr},
        "battery_status": {"timestamp": tm + 1000, "current_a": 0.6 + 25 * thr**2,
                           "voltage_v": 16.5 - thr}})  # fmt: skip
    d = _json(capsys, ["fit-current", str(tmp_path / "f.ulg"), "--order", "2", "--json"])
    assert d["coefficients"]["a2"] == pytest.approx(25.0, rel=1e-3)
    csv = tmp_path / "g.csv"
    pd.DataFrame({"pwm": 1000 + 1000 * thr, "I": 1000 * (0.6 + 25 * thr**2)}).to_csv(csv)
    d2 = _json(capsys, ["fit-current", str(csv), "--map", "dF=pwm:esc_us",
                        "--map", "current_a=I:mA", "--order", "2", "--json"])  # fmt: skip
    assert d2["coefficients"]["a2"] == pytest.approx(25.0, rel=1e-3)  # solver tolerance


def test_report_files(tmp_path, capsys):
    rc = main(["fit-current", str(TYTO), "--out", str(tmp_path / "r")])
    assert rc == 0
    assert "constraint (I >= 0, dI/ddF >= 0)" in capsys.readouterr().out
    names = sorted(p.name for p in (tmp_path / "r").iterdir())
    assert names == ["fit_current.json", "fit_current.png", "fit_current.txt"]


def _failing(monkeypatch, names):
    """cvxpy's Problem.solve raising SolverError for the solvers in ``names``."""
    import cvxpy as cp

    solve = cp.Problem.solve

    def fake(self, *args, solver=None, **kw):
        if solver in names:
            raise cp.error.SolverError(f"{solver} broken for the test")
        return solve(self, *args, solver=solver, **kw)

    monkeypatch.setattr(cp.Problem, "solve", fake)


def test_the_solver_that_ran_is_recorded(capsys):
    d = _json(capsys, ["fit-current", str(TYTO), "--json"])
    assert d["solver"] == "CLARABEL" and "notes" not in d
    p = _json(capsys, ["fit-current", str(TYTO), "--model", "physics", "--json"])
    assert p["solver"] == "CLARABEL" and p["conversion_to_polynomial"]["solver"] == "CLARABEL"
    assert main(["fit-current", str(TYTO)]) == 0
    assert "solved with CLARABEL (cvxpy)" in capsys.readouterr().out


def test_solver_fallback_is_the_named_list_and_is_noted(monkeypatch):
    from energympc.identification.current import SOLVERS

    assert SOLVERS[0] == "CLARABEL"
    _failing(monkeypatch, {"CLARABEL"})
    f = fit_current(_levels(lambda x: 1.0 + 12.0 * x))
    assert f.solver == SOLVERS[1] and f.as_dict()["solver"] == SOLVERS[1]
    assert any("CLARABEL failed" in n and f"solved with {SOLVERS[1]}" in n for n in f.notes)
    assert f.a[1] == pytest.approx(12.0, rel=0.02)


def test_no_solver_of_the_list_left_is_one_line_naming_the_file(monkeypatch, capsys):
    import cvxpy as cp

    from energympc.identification.current import SOLVERS

    _failing(monkeypatch, set(SOLVERS) - {"SCS"})
    # a solver outside the list is never tried, even when it is installed
    monkeypatch.setattr(cp, "installed_solvers", lambda: ["CLARABEL", "OSQP", "SCIPY", "HIGHS"])
    assert main(["fit-current", str(TYTO)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(TYTO) in err and "current_a" in err
    assert "CLARABEL failed" in err and "SCS is not installed" in err
