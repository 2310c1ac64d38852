"""The Thevenin pack against PyBaMM (issue 9, "It must show" 1), and its own physics.

The PyBaMM tests create PyBaMM's venv under the user cache on the first run (one `pip install`,
bounded by pybamm_env.INSTALL_TIMEOUT_S) and reuse it afterwards.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from energympc.battery import BatteryParams, ocv_cell_v, simulate_current_profile
from energympc.cli import main
from energympc.validation import pybamm_env
from energympc.validation import pybamm_reference as pr


# ------------------------------------------------------------------------------------------------
# energympc's own pack: conservation of charge, relaxation to the OCV (no PyBaMM needed)
def _random_zoh_profile(seed=3, n=400):
    rng = np.random.default_rng(seed)
    dt = rng.uniform(0.01, 2.0, n)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    i = rng.uniform(-5.0, 60.0, n + 1)  # some charging too
    return t, i


def test_charge_is_conserved():
    """Integral of I dt equals the SOC drop times the pack capacity (ZOH current)."""
    bp = BatteryParams.default().replace(n_parallel=2, capacity_ah=4.4)
    t, i = _random_zoh_profile()
    df = simulate_current_profile(bp, t, i, soc0_pct=95.0)
    charge_c = np.cumsum(i[:-1] * np.diff(t))
    soc_drop_c = (95.0 - df["soc_pct"].to_numpy()[1:]) / 100.0 * bp.capacity_ah * 3600.0
    assert np.allclose(soc_drop_c, charge_c, rtol=1e-10, atol=1e-8)
    assert charge_c[-1] > 1000.0  # a real discharge, not a trivially small one


def test_relaxes_to_ocv_with_the_rc_time_constants():
    """After a 60 A pulse, each RC voltage decays as exp(-t / tau_i) and the terminal voltage
    approaches n_s OCV(SOC) (the SOC no longer moves at rest)."""
    bp = BatteryParams.default()
    (r1, tau1), (r2, tau2) = bp.rc
    t_rest = np.linspace(0.0, 25.0 * tau2, 400)
    t = np.concatenate([[0.0], 30.0 + t_rest])
    i = np.concatenate([[60.0], np.zeros(t_rest.size)])
    df = simulate_current_profile(bp, t, i, soc0_pct=80.0)
    rest = df.iloc[1:]
    for k, (r, tau) in enumerate(bp.rc, start=1):
        v = rest[f"v_rc{k}_v"].to_numpy()
        v0 = (60.0 / bp.n_parallel) * r * (1.0 - math.exp(-30.0 / tau))  # after the pulse
        assert v[0] == pytest.approx(v0, rel=1e-9)
        assert np.allclose(v, v0 * np.exp(-t_rest / tau), rtol=1e-8, atol=1e-15)
    soc = rest["soc_pct"].to_numpy()
    assert np.ptp(soc) == 0.0 and soc[0] < 80.0
    ocv_pack = bp.n_series * float(ocv_cell_v(soc[0], bp))
    sag = ocv_pack - rest["voltage_v"].to_numpy()
    assert sag[0] > 1e-3  # the RC voltages hold the pack below its OCV just after the pulse
    assert abs(sag[-1]) < 1e-9
    assert np.all(np.diff(sag) <= 1e-15)  # monotone recovery


def test_pybamm_request_maps_the_pack_to_one_cell():
    """C_i = tau_i / R_i, current / n_p, capacity / n_p, OCV from energympc's own curve."""
    bp = BatteryParams.default().replace(n_parallel=3, capacity_ah=6.6)
    prof = pr.CurrentProfile("x", np.array([0.0, 1.0, 3.0]), np.array([30.0, 60.0, 0.0]), "test")
    case = pr.cell_case(bp, prof)
    assert case["capacity_ah"] == pytest.approx(2.2)
    assert case["current_a"] == pytest.approx([10.0, 20.0, 0.0])
    for (r, c, v0), (r_bp, tau) in zip(case["rc"], bp.rc, strict=True):
        assert r == r_bp and r * c == pytest.approx(tau) and v0 == 0.0
    soc = np.asarray(case["ocv_soc"]) * 100.0
    assert np.allclose(case["ocv_v"], ocv_cell_v(soc, bp))
    assert case["ramp_s"] == pytest.approx(1e-6)


# ------------------------------------------------------------------------------------------------
# Against PyBaMM
@pytest.fixture(scope="module")
def reference():
    """Both simulated profiles and PyBaMM's answer: the default pack on both profiles, and a
    1-RC pack with an R0(SOC) table on the relocation (one PyBaMM run)."""
    from energympc.vehicle.parameters import load_params

    profiles = pr.make_profiles(load_params(), pr.PROFILES)
    bp = BatteryParams.default()
    variant = bp.replace(
        rc=bp.rc[:1], r0_soc_pct=(0.0, 50.0, 100.0), r0_table_ohm=(0.012, 0.007, 0.006)
    )
    packs = [pr.pack_for_profile(bp, p)[0] for p in profiles] + [variant]
    runs = profiles + [profiles[0]]
    python, _ = pybamm_env.ensure_venv()
    answer = pr.run_pybamm([pr.cell_case(b, p) for b, p in zip(packs, runs, strict=True)], python)
    return list(zip(packs, runs, answer["cases"], strict=True)), answer


def test_profiles_are_what_they_claim(reference):
    (_, reloc, _), (pack, hover, _), _ = reference[0]
    assert reloc.t_s[-1] == pytest.approx(5.0) and np.all(np.diff(reloc.t_s) > 0)
    assert np.ptp(reloc.current_a) > 2.0  # the manoeuvre moves the current by amperes
    assert hover.t_s[-1] == pytest.approx(600.0)
    hover_a = hover.info["hover_current_a"]
    at_hover = np.isclose(hover.current_a[:-1], hover_a)
    assert np.sum(np.diff(hover.t_s)[at_hover]) / 600.0 == pytest.approx(
        0.9, abs=0.01
    )  # mostly hover
    assert hover.current_a.max() > hover_a + 2.0  # ...with bursts
    # the 10-minute profile needs more charge than the default 2.2 Ah: a larger pack of the cells
    assert pack.n_parallel >= 2 and pack.capacity_cell_ah == BatteryParams.default().capacity_ah


def test_matches_pybamm_on_both_profiles(reference):
    cases, answer = reference
    assert answer["pybamm_version"] == pybamm_env.PYBAMM_REQUIREMENT.split("==")[1]
    for bp, prof, ref in cases:
        d = pr.compare(bp, prof, ref)
        assert d["max_voltage_diff_mv"] <= pr.TARGET_VOLTAGE_MV, (prof.name, d)
        assert d["max_soc_diff_pct"] <= pr.TARGET_SOC_PCT, (prof.name, d)
        assert d["soc_range_pct"][1] - d["soc_range_pct"][0] > 0.5  # the SOC really moved
        assert d["max_sag_v"] > 100 * pr.TARGET_VOLTAGE_MV / 1e3  # R0 and RC really act


def test_the_comparison_detects_small_errors(reference):
    """Negative controls: energympc's side with R0 1 % high, or the capacity 5 % low, must leave
    the target (so agreement above is not the harness comparing a model with itself)."""
    (bp, reloc, ref), (bp_h, hover, ref_h), _ = reference[0]
    d = pr.compare(bp.replace(r0_ohm=bp.r0_ohm * 1.01), reloc, ref)
    assert d["max_voltage_diff_mv"] > pr.TARGET_VOLTAGE_MV
    d = pr.compare(bp_h.replace(capacity_ah=bp_h.capacity_ah * 0.95), hover, ref_h)
    assert d["max_soc_diff_pct"] > pr.TARGET_SOC_PCT


def test_cli_json(capsys, reference):
    rc = main(["validate-battery", "--against", "pybamm", "--profile", "relocation", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert out["max_voltage_diff_mv"] <= 2.0 and out["max_soc_diff_pct"] <= 0.05
    assert set(out["profiles"]) == {"relocation"}
    assert out["pybamm_version"] == reference[1]["pybamm_version"]
    assert out["venv"] == str(pybamm_env.venv_path()) and out["venv_created"] is False


# ------------------------------------------------------------------------------------------------
# Bad input and a venv that cannot be built
def test_cli_bad_input(tmp_path, capsys):
    assert (
        main(["validate-battery", "--against", "pybamm", "--params", str(tmp_path / "no.yaml")])
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert "no.yaml" in err and len(err.splitlines()) == 1
    with pytest.raises(SystemExit) as e:
        main(["validate-battery", "--against", "pybamm", "--profile", "ten-minutes"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["validate-battery", "--against", "matlab"])
    assert e.value.code == 2


def test_failed_build_leaves_no_half_venv(tmp_path, monkeypatch):
    """A build that fails (here: no interpreter to base the venv on) raises one line and leaves
    neither the venv nor its temporary build folder behind; a killed build's folder is removed."""
    monkeypatch.setenv("ENERGYMPC_CACHE", str(tmp_path))
    monkeypatch.setattr(pybamm_env, "_base_python", lambda: str(tmp_path / "no-python"))
    killed = tmp_path / f".{pybamm_env.venv_path().name}.build-killed"  # a SIGKILLed build
    (killed / "lib").mkdir(parents=True)
    with pytest.raises(pybamm_env.PyBaMMUnavailable, match="python -m venv") as e:
        pybamm_env.ensure_venv()
    assert "\n" not in str(e.value)
    assert not pybamm_env.venv_path().exists()
    assert [p.name for p in tmp_path.iterdir() if "build" in p.name] == []


def test_install_steps_show_progress_and_time_out(capsys):
    """The first-use build says what it installs on stderr, one line a package (pip's "(from
    ...)" chain cut), and a silent step is stopped at its time limit with one line."""
    import sys

    script = "print('Collecting pybamm (from x)\\nnoise\\nSuccessfully installed a-1 b-2')"
    out = pybamm_env._run([sys.executable, "-c", script], 60.0, "pip", echo=pybamm_env._pip_step)
    err = capsys.readouterr().err.splitlines()
    assert err == ["energympc: PyBaMM venv:   Collecting pybamm",
                   "energympc: PyBaMM venv:   installed 2 packages"]  # fmt: skip
    assert out.splitlines()[1] == "noise"  # the output itself is kept
    with pytest.raises(pybamm_env.PyBaMMUnavailable, match="did not finish within 0.5 s") as e:
        pybamm_env._run([sys.executable, "-c", "import time; time.sleep(60)"], 0.5, "sleeper")
    assert "\n" not in str(e.value)
