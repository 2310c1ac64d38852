"""Parameter and constraint files: the shipped values, and every bad-input case exiting 2 with one
line on stderr naming the file and the key (via ``energympc simulate --params/--constraints``)."""

import copy
import math

import pytest
import yaml

from energympc.cli import main
from energympc.errors import InputError
from energympc.vehicle.parameters import DATA, load_constraints, load_params

SHIPPED = yaml.safe_load((DATA / "tvc2.yaml").read_text())
SHIPPED_C = yaml.safe_load((DATA / "constraints.yaml").read_text())


def test_shipped_values_are_the_reports():
    p = load_params()
    d = p.data
    assert p.mass_kg == 1.04
    assert d["inertia_kgm2"] == {"xx": 0.0265, "yy": 0.0265, "zz": 0.0037}
    assert d["gimbal_to_com_m"] == 0.178
    assert d["thrust_n"] == {"c2": -13.3795, "c1": -12.9215, "c0": 0.0013}
    assert d["diff_torque_nm"] == {"c2": 0.0753, "c1": 0.1608, "c0": 0.0017}
    assert d["gimbal_deg"]["x"] == {"c1": -7.2364, "c0": 0.5727} == d["gimbal_deg"]["y"]
    assert p.input_delay_s == 0.028
    c = load_constraints()
    assert c.u_lower == [-1.0, -1.0, 0.0, -1.0] and c.u_upper == [1.0, 1.0, 1.0, 1.0]


def test_replace_and_throttle_safe_band():
    p = load_params().replace(**{"inertia_kgm2.xx": 0.03})
    assert p.data["inertia_kgm2"]["xx"] == 0.03
    d = copy.deepcopy(SHIPPED_C)
    d["bounds"]["throttle_safe"] = [0.3, 0.7]
    from energympc.vehicle.parameters import Constraints

    c = Constraints(d)
    assert c.u_lower[2] == 0.3 and c.u_upper[2] == 0.7
    with pytest.raises(InputError, match="unknown key 'nope'"):
        load_params().replace(nope=1.0)


def _set(d, key, value):
    *head, last = key.split(".")
    for h in head:
        d = d[h]
    if value is _DELETE:
        del d[last]
    else:
        d[last] = value


_DELETE = object()

PARAM_CASES = [
    ("mass_kg", _DELETE, "missing key 'mass_kg'"),
    ("battery.capacity_ah", _DELETE, "missing key 'battery.capacity_ah'"),
    ("mass_kg", "heavy", "key 'mass_kg'"),
    ("thrust_n.c2", [1, 2], "key 'thrust_n.c2'"),
    ("mass_kg", math.nan, "key 'mass_kg'"),
    ("inertia_kgm2.zz", math.inf, "key 'inertia_kgm2.zz'"),
    ("mass_kg", -1.04, "key 'mass_kg'"),
    ("mass_kg", 0.0, "key 'mass_kg'"),
    ("inertia_kgm2.xx", -0.0265, "key 'inertia_kgm2.xx'"),
    ("battery.capacity_ah", -2.2, "key 'battery.capacity_ah'"),
    ("battery.initial_soc_pct", 120.0, "key 'battery.initial_soc_pct'"),
    ("battery.initial_soc_pct", -5.0, "key 'battery.initial_soc_pct'"),
    ("battery.cells", 3.5, "key 'battery.cells'"),
    ("massKg", 1.0, "unknown key 'massKg'"),
    ("mass_kgg", 1.0, "did you mean 'mass_kg'"),
    ("battery.capacity_Ah", 2.2, "did you mean 'capacity_ah'"),
]


def _run_cli(capsys, *argv):
    code = main(["simulate", "--duration", "0.1", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("key,value,expect", PARAM_CASES)
def test_bad_parameter_file_exits_2_with_one_line(tmp_path, capsys, key, value, expect):
    d = copy.deepcopy(SHIPPED)
    _set(d, key, value)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(d))
    code, out, err = _run_cli(capsys, "--params", str(path), "--out", str(tmp_path / "out"))
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0] and expect in lines[0]
    assert "Traceback" not in err and out == ""
    assert not (tmp_path / "out").exists()  # nothing written


@pytest.mark.parametrize(
    "text,expect",
    [
        ("mass_kg: [1.04\n", "invalid YAML at line"),
        ("mass_kg: 1.04\n  inertia: : :\n", "invalid YAML"),
        ("- just\n- a list\n", "expected a YAML mapping"),
        ("", "expected a YAML mapping"),
    ],
)
def test_yaml_syntax_errors(tmp_path, capsys, text, expect):
    path = tmp_path / "broken.yaml"
    path.write_text(text)
    code, _, err = _run_cli(capsys, "--params", str(path))
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert str(path) in err and expect in err


def test_missing_file(tmp_path, capsys):
    path = tmp_path / "nope.yaml"
    code, _, err = _run_cli(capsys, "--params", str(path))
    assert code == 2 and f"{path}: file not found" in err
    code, _, err = _run_cli(capsys, "--constraints", str(path))
    assert code == 2 and f"{path}: file not found" in err


@pytest.mark.parametrize(
    "key,value,expect",
    [
        ("bounds.dF", [0.8, 0.2], "key 'bounds.dF'"),
        ("bounds.dR", [-2.0, 1.0], "key 'bounds.dR[0]'"),
        ("bounds.dP", _DELETE, "missing key 'bounds.dP'"),
        ("bounds.dFdif", [-1.0, 1.0], "did you mean 'dFdiff'"),
        ("nmpc.horizon_s", -2.0, "key 'nmpc.horizon_s'"),
    ],
)
def test_bad_constraints_file(tmp_path, capsys, key, value, expect):
    d = copy.deepcopy(SHIPPED_C)
    _set(d, key, value)
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(d))
    code, _, err = _run_cli(capsys, "--constraints", str(path))
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert str(path) in err and expect in err


def test_a_valid_custom_parameter_file_is_used(tmp_path, capsys):
    d = copy.deepcopy(SHIPPED)
    d["battery"]["capacity_ah"] = 4.4  # double capacity: half the SOC drop for the same current
    path = tmp_path / "big_battery.yaml"
    path.write_text(yaml.safe_dump(d))
    import json

    assert main(["simulate", "--duration", "1", "--json"]) == 0
    base = json.loads(capsys.readouterr().out)
    assert main(["simulate", "--duration", "1", "--json", "--params", str(path)]) == 0
    big = json.loads(capsys.readouterr().out)
    # half the SOC drop, to the small difference the bigger pack's smaller sag makes
    assert big["soc_used_pct"] == pytest.approx(base["soc_used_pct"] / 2, rel=1e-3)
    assert big["charge_used_mah"] == pytest.approx(base["charge_used_mah"], rel=1e-3)


def test_shipped_current_curve_is_the_documented_momentum_theory_prior():
    """The synthetic default I(dF) of tvc2.yaml is regenerated from the assumptions stored next
    to it (energympc.battery), and it is a usable curve: positive and increasing on [0, 1]."""
    import numpy as np

    from energympc.vehicle.prior import fit_prior_polynomial, momentum_theory_current_a

    p = load_params()
    b = p.battery
    thrust = p.data["thrust_n"]
    a = fit_prior_polynomial(thrust, p.pack_voltage_nominal_v, b["prior"])
    np.testing.assert_allclose(b["current_a"]["a"], a, rtol=0, atol=6e-5)  # 4 decimals shipped
    dF = np.linspace(0, 1, 101)
    cur = np.polynomial.polynomial.polyval(dF, b["current_a"]["a"])
    assert np.all(cur > 0) and np.all(np.diff(cur) > 0)
    # the cubic follows the momentum-theory curve it stands for
    prior = momentum_theory_current_a(dF, thrust, p.pack_voltage_nominal_v, b["prior"])
    assert np.max(np.abs(cur - prior)) < 0.2
