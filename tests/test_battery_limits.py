"""The NMPC's battery limits (issue 10, must-show 2): loaded cell voltage >= v_min_cell and pack
current <= i_max as a throttle bound, on an end-of-life pack flown late in its discharge."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from energympc.control.nmpc import NMPCController
from energympc.ocp import NMPCConfig
from energympc.simulation import initial_state, simulate
from energympc.simulation.manoeuvres import get_manoeuvre
from energympc.supervisor.build import nmpc_voltage_limit
from energympc.vehicle import model as M
from energympc.vehicle.ageing import aged_params
from energympc.vehicle.parameters import load_constraints, load_params

ROOT = Path(__file__).resolve().parents[1]
EOL_FILE = ROOT / "studies" / "packs" / "tvc2_end_of_life.yaml"


def _state(params, soc_pct):
    x = initial_state(params)
    x[M.ISOC] = soc_pct
    return x


@pytest.mark.parametrize("soc", [100.0, 60.0, 25.0])
def test_throttle_cap_is_the_exact_inverse_of_the_operating_point(soc):
    P = load_params()
    pv, mod = M.param_vector(P), M.get_model()
    x = _state(P, soc)
    cells = P.battery["cells"]
    d, v, i = (float(a) for a in mod.throttle_cap(x, 0.2, pv, 3.45, 1e9))
    u = np.array([0.0, 0.0, d, 0.2])
    # to the operating point's own accuracy (its 3 Newton steps, ~uV at the heaviest loads)
    assert float(mod.voltage(x, u, pv)) / cells == pytest.approx(3.45, abs=1e-5)
    assert float(mod.current(x, u, pv)) == pytest.approx(i, rel=1e-6)
    # a current limit that binds first: the cap draws exactly i_max, above the voltage limit
    d2, v2, _ = (float(a) for a in mod.throttle_cap(x, 0.2, pv, 3.0, 25.0))
    u2 = np.array([0.0, 0.0, d2, 0.2])
    assert float(mod.current(x, u2, pv)) == pytest.approx(25.0, rel=1e-6)
    assert float(mod.voltage(x, u2, pv)) / cells > 3.0


def test_throttle_cap_falls_with_the_charge_and_goes_negative_below_the_cutoff():
    P = aged_params(load_params())
    pv, mod = M.param_vector(P), M.get_model()
    caps = [float(mod.throttle_cap(_state(P, s), 0.0, pv, 3.3, 1e9)[0]) for s in (80, 40, 20, 10)]
    assert all(a > b for a, b in zip(caps, caps[1:], strict=False))
    # at 2 % SOC the open-circuit voltage is below 3.3 V/cell: no throttle meets the limit
    assert float(mod.throttle_cap(_state(P, 2.0), 0.0, pv, 3.3, 1e9)[0]) < 0


def test_aged_pack_doubles_resistances_and_cuts_capacity():
    P = load_params()
    A = aged_params(P)
    assert A.battery["capacity_ah"] == pytest.approx(0.8 * P.battery["capacity_ah"])
    assert A.battery["r0_ohm"] == pytest.approx(2 * P.battery["r0_ohm"])
    for a, b in zip(A.battery["rc"], P.battery["rc"], strict=True):
        assert a["r_ohm"] == pytest.approx(2 * b["r_ohm"]) and a["tau_s"] == b["tau_s"]


def test_shipped_end_of_life_file_is_the_generated_one():
    sys.path.insert(0, str(ROOT / "studies" / "packs"))
    try:
        from make_packs import end_of_life_text
    finally:
        sys.path.pop(0)
    assert EOL_FILE.read_text() == end_of_life_text()


def _fly(params, v_min):
    C = load_constraints()
    man = get_manoeuvre("relocate_2m")
    cfg = NMPCConfig.from_constraints(C, v_min_cell_v=v_min)
    ctrl = NMPCController(cfg, C, params=params)
    return simulate(ctrl, man.reference(), man.duration_s, params, x0=man.x0(params))


def test_voltage_limit_keeps_an_aged_pack_above_its_cutoff_and_still_reaches_the_target():
    """Tracking-only NMPC alone (no supervisor), relocate_2m from 25 % SOC on the end-of-life
    pack: without the limit the loaded cell voltage falls below the 3.3 V cut-off; with it, it
    stays above and the vehicle still gets there."""
    P = aged_params(load_params()).replace(**{"battery.initial_soc_pct": 25.0})
    free = _fly(P, -math.inf).metrics
    held = _fly(P, nmpc_voltage_limit(P)).metrics
    assert free["min_cell_voltage_v"] < 3.3  # the brown-out the limit is for
    assert held["min_cell_voltage_v"] >= 3.3
    assert held["final_position_error_m"] < 0.05
    assert held["peak_current_a"] < free["peak_current_a"]


def _run_cli(tmp_path, *extra):
    argv = ["run", "--manoeuvre", "relocate_2m", "--initial-soc", "25", "--w-energy", "0",
            "--params", str(EOL_FILE), "--json", "--no-report",
            "--out", str(tmp_path / "run"), *extra]  # fmt: skip
    code = "import sys; from energympc.cli import main; sys.exit(main(sys.argv[1:]))"
    # a fresh process per flight: the supervisor's voltage trigger sits within mV of the plan
    r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                       timeout=900)  # fmt: skip
    assert r.returncode == 0, r.stderr[-500:]
    return json.loads(r.stdout)


def test_run_cli_shows_the_limit_on_the_end_of_life_pack(tmp_path):
    d = _run_cli(tmp_path)  # supervised, the limits on (the default)
    assert d["nmpc_v_min_cell_v"] == pytest.approx(3.355)
    assert d["min_cell_voltage_v"] >= 3.3
    assert d["final_position_error_m"] <= 0.1
    assert not any("low_voltage" in str(e) for e in d["reference_events"])
    # the limits are rows on the predicted states, not a throttle cap: every plan flown
    # predicts a loaded cell voltage >= the limit minus the slack it reported
    assert d["throttle_capped_steps"] == 0 and d["plan_v_cell_shortfall_v"] <= 1e-9
    assert d["plan_v_cell_min_v"] + d["battery_slack_v_max"] >= d["nmpc_v_min_cell_v"] - 1e-9
    # without the limit (the NMPC alone: the supervisor's own hold-and-land would step in)
    off = _run_cli(tmp_path, "--no-battery-limits", "--no-supervisor")
    assert off["nmpc_v_min_cell_v"] is None  # -inf: no limit
    assert off["min_cell_voltage_v"] < 3.3


def test_the_fallback_is_held_to_the_same_limits():
    """The PID knows nothing of the pack: the supervisor caps its throttle with the NMPC's
    battery limits (at full throttle an end-of-life pack at 25 % SOC would sag below them)."""
    from energympc.supervisor.build import build_nmpc, build_supervised

    P = aged_params(load_params()).replace(**{"battery.initial_soc_pct": 25.0})
    C = load_constraints()
    sup = build_supervised(P, C, build_nmpc(P, C))
    x = _state(P, 25.0)
    pv, mod, cells = M.param_vector(P), M.get_model(), P.battery["cells"]
    full = np.array([0.0, 0.0, 1.0, 0.0])
    assert float(mod.voltage(x, full, pv)) / cells < 3.3
    held = sup._within_battery_limits(x, full)
    assert held[2] < 1.0 and np.array_equal(held[[0, 1, 3]], full[[0, 1, 3]])
    limit = sup.primary.cfg.v_min_cell_v
    assert float(mod.voltage(x, held, pv)) / cells == pytest.approx(limit, abs=1e-6)
    light = np.array([0.1, 0.0, 0.4, 0.0])  # within the limits: untouched
    assert np.array_equal(sup._within_battery_limits(x, light), light)
    free = build_supervised(P, C, build_nmpc(P, C, v_min_cell_v=-math.inf))
    assert np.array_equal(free._within_battery_limits(x, full), full)
