"""identify(generate(params)) recovers the coefficients the twin was generated from.

Tolerance (issue 4): 2% of each coefficient; for the offset terms c0, which are near zero
(0.0013 N, 0.0017 N m), 2% of the response range of the fit instead (a relative error of a
near-zero number measures nothing). Delay within 5 ms.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from energympc.identification import synthetic
from energympc.identification.pipeline import identify
from energympc.parameters import load_params

TOL = 0.02


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    out = tmp_path_factory.mktemp("twin")
    synthetic.write(out, seed=0)
    return out


def _run(twin, name):
    return identify(twin / "experiments" / f"{name}.yaml")


def _check_poly(fit, truth: dict, label: str):
    """Each coefficient within 2%; c0 within 2% of the response range."""
    span = float(np.ptp(fit.y))
    for n, c in zip(fit.names, fit.coef, strict=True):
        t = truth[n]
        if n == "c0":
            assert abs(c - t) <= TOL * span, f"{label} {n}: {c} vs {t} (range {span})"
        else:
            assert abs(c - t) <= TOL * abs(t), f"{label} {n}: {c} vs {t}"
        lo, hi = fit.ci95[fit.names.index(n)]
        assert lo <= c <= hi


def test_bias_table1(twin):
    r = _run(twin, "bias")
    for key, v in load_params().data["sensor_bias"].items():
        assert r.updates[f"sensor_bias.{key}"] == pytest.approx(v, rel=TOL)


def test_thrust_eq7(twin):
    r = _run(twin, "thrust")
    truth = load_params().data["thrust_n"]
    _check_poly(r.fits[0], truth, "thrust")
    assert r.fits[0].r2 > 0.999
    assert set(r.updates) == {"thrust_n.c2", "thrust_n.c1", "thrust_n.c0"}


def test_diff_torque_eq8(twin):
    r = _run(twin, "diff_torque")
    _check_poly(r.fits[0], load_params().data["diff_torque_nm"], "diff torque")
    assert r.info["dF_constant"] == pytest.approx(0.5)


def test_vectoring_eq9_10_match_the_model(twin):
    r = _run(twin, "vectoring")
    truth = synthetic.vectoring_truth()
    keys = {"F_N(dP), eq. 9": "fn_dp_n", "F_E(dR), eq. 9": "fe_dr_n",
            "T_y(dP), eq. 10": "ty_dp_nm", "T_x(dR), eq. 10": "tx_dr_nm"}  # fmt: skip
    assert len(r.fits) == 4
    for f in r.fits:
        _check_poly(f, truth[keys[f.label]], f.label)
    # physics of the sign conventions (report 2.2.4): +dP -> +F_N, +T_y; +dR -> -F_E, +T_x
    c = {keys[f.label]: f.coef[0] for f in r.fits}
    assert c["fn_dp_n"] > 0 and c["ty_dp_nm"] > 0 and c["fe_dr_n"] < 0 and c["tx_dr_nm"] > 0


@pytest.mark.parametrize("name", ["gimbal", "gimbal_forces"])
def test_gimbal_eq12_photos_and_forces(twin, name):
    r = _run(twin, name)
    truth = load_params().data["gimbal_deg"]
    for f in r.fits:
        axis = "x" if f.x_name == "dR" else "y"
        _check_poly(f, truth[axis], f.label)
    assert r.updates["gimbal_deg.y.c1"] == pytest.approx(truth["y"]["c1"], rel=TOL)


def test_inertia_eq13(twin):
    r = _run(twin, "inertia")
    truth = load_params().data["inertia_kgm2"]
    for ax in ("xx", "yy", "zz"):
        assert r.updates[f"inertia_kgm2.{ax}"] == pytest.approx(truth[ax], rel=TOL)


def test_delay_within_5ms(twin):
    r = _run(twin, "delay")
    assert abs(r.updates["input_delay_s"] - 0.028) <= 0.005
    lo, hi = r.fits[0].ci95
    assert lo <= r.updates["input_delay_s"] <= hi


def test_current_probe_recovers_the_model_curve(twin):
    r = _run(twin, "current_probe")
    fit = r.obj
    b = load_params().battery["current_a"]
    dF = np.linspace(*fit.throttle_range, 61)
    truth = np.polynomial.polynomial.polyval(dF, b["a"])
    assert np.max(np.abs(fit.predict(dF) - truth)) <= TOL * truth.max()
    assert fit.throttle_range == (0.0, 0.6)
    assert any("extrapolation" in w for w in fit.warnings)  # NMPC may command dF up to 1


def test_roundtrip_follows_the_parameter_file(tmp_path):
    """A perturbed parameter file: the identified values move with it (nothing hard-coded)."""
    d = load_params().to_dict()
    d["thrust_n"].update(c2=-10.0, c1=-16.0)
    d["inertia_kgm2"].update(xx=0.031, zz=0.0052)
    d["input_delay_s"] = 0.045
    src = tmp_path / "perturbed.yaml"
    src.write_text(yaml.safe_dump(d))
    synthetic.write(tmp_path / "twin", params_path=str(src), seed=3)
    exp = tmp_path / "twin" / "experiments"
    th = identify(exp / "thrust.yaml")
    assert th.updates["thrust_n.c2"] == pytest.approx(-10.0, rel=TOL)
    assert th.updates["thrust_n.c1"] == pytest.approx(-16.0, rel=TOL)
    inertia = identify(exp / "inertia.yaml")
    assert inertia.updates["inertia_kgm2.xx"] == pytest.approx(0.031, rel=TOL)
    assert inertia.updates["inertia_kgm2.zz"] == pytest.approx(0.0052, rel=TOL)
    assert abs(identify(exp / "delay.yaml").updates["input_delay_s"] - 0.045) <= 0.005


def test_shipped_datasets_identify_through_the_cli(tmp_path, capsys):
    """The files under identification/ are what the twin writes, and identify recovers
    tvc2.yaml from them; the parameter file keeps the keys it did not fit."""
    import json
    from pathlib import Path

    from energympc.cli import main

    root = Path(__file__).resolve().parents[1] / "identification" / "experiments"
    params = tmp_path / "p.yaml"
    rc = main(["identify", str(root / "thrust.yaml"), str(root / "inertia.yaml"),
               "--params", str(params), "--out", str(tmp_path / "rep"), "--json"])  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["updates"]["thrust_n.c2"] == pytest.approx(-13.3795, rel=TOL)
    p = load_params(params)
    assert p.data["thrust_n"]["c2"] == pytest.approx(-13.3795, rel=TOL)
    assert p.data["gimbal_to_com_m"] == 0.178  # untouched key kept
    assert (tmp_path / "rep" / "thrust.png").stat().st_size > 10_000
    rep = json.loads((tmp_path / "rep" / "thrust.json").read_text())
    assert set(rep["fits"][0]["ci95"]) == {"c2", "c1", "c0"} and rep["fits"][0]["r2"] > 0.999
