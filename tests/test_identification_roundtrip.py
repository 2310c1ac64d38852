"""identify(generate(params)) recovers the coefficients the twin was generated from.

Tolerance (issue 4): 2% of each coefficient; for the offset terms c0, which are near zero
(0.0013 N, 0.0017 N m), 2% of the response range of the fit instead (a relative error of a
near-zero number measures nothing). Delay within 5 ms.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from energympc.identification import synthetic
from energympc.identification.pipeline import identify
from energympc.vehicle.parameters import load_params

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


def test_thrust_from_a_ros1_bag_like_the_reports(tmp_path):
    """The report's recording: commands and a Bota WrenchStamped in one bag (ROS 1)."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    run = synthetic.Bench(seed=5).thrust()
    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    W, V, C = (T[n] for n in ("geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/Vector3",
                              "std_msgs/msg/Float32MultiArray"))  # fmt: skip
    t0 = 1_690_000_000 * 10**9
    with Writer(tmp_path / "thrust.bag") as w:
        cw = w.add_connection("/bota/wrench", W.__msgtype__, typestore=ts)
        cc = w.add_connection("/tvc/inputs", C.__msgtype__, typestore=ts)
        msgs = []
        for t, fd in run["ft"][["t_s", "fd_n"]].to_numpy():
            ns = t0 + int(round(t * 1e9))
            stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            m = W(header=T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="bota"),
                  wrench=T["geometry_msgs/msg/Wrench"](force=V(x=0.0, y=0.0, z=fd),
                                                       torque=V(x=0.0, y=0.0, z=0.0)))  # fmt: skip
            msgs.append((ns, cw, ts.serialize_ros1(m, W.__msgtype__)))
        lay = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
        for row in run["cmd"].to_numpy():
            ns = t0 + int(round(row[0] * 1e9))
            m = C(layout=lay, data=row[1:].astype(np.float32))
            msgs.append((ns, cc, ts.serialize_ros1(m, C.__msgtype__)))
        for ns, conn, raw in sorted(msgs, key=lambda m: m[0]):
            w.write(conn, ns, raw)
    exp = tmp_path / "thrust.yaml"
    exp.write_text(yaml.safe_dump({
        "kind": "thrust",
        "recordings": [{"file": "thrust.bag", "topics": {
            "/bota/wrench": {"fd_n": "wrench.force.z"},
            "/tvc/inputs": {"dR": "data[0]", "dP": "data[1]", "dF": "data[2]",
                            "dFdiff": "data[3]"}}}],
    }))  # fmt: skip
    r = identify(exp)
    _check_poly(r.fits[0], load_params().data["thrust_n"], "thrust from bag")
    d = identify_delay_from(exp)
    assert abs(d - 0.028) <= 0.005


def identify_delay_from(exp_path):
    d = yaml.safe_load(exp_path.read_text())
    d["kind"] = "delay"
    p = exp_path.with_name("delay.yaml")
    p.write_text(yaml.safe_dump(d))
    return identify(p).updates["input_delay_s"]


def test_shipped_files_are_what_the_generator_writes(twin):
    """identification/bench is reproducible from code (regenerate.sh), to the rounding unit."""
    import pandas as pd

    shipped = Path(__file__).resolve().parents[1] / "identification" / "bench"
    names = sorted(p.name for p in (twin / "bench").iterdir())
    # (the folder also holds the SYNTHETIC files of make_fits_synthetic.py, tested elsewhere)
    assert set(names) <= {p.name for p in shipped.iterdir()}
    for name in names:
        a, b = pd.read_csv(twin / "bench" / name), pd.read_csv(shipped / name)
        assert list(a.columns) == list(b.columns), name
        num = a.select_dtypes("number").columns
        np.testing.assert_allclose(a[num], b[num], rtol=0, atol=1.01e-2, err_msg=name)
