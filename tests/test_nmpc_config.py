"""The NMPC's configuration is checked when it is set (issue 17): sizes that allocate and the
horizon have named limits (a constraints file beyond them ends ``energympc run`` in one line and
exit 2), a bad tuning raises at once naming the key, bad solver options at construction; and
``w_energy`` means the normalised weight in the API as in the CLI."""

import math

import numpy as np
import pytest

from energympc.bench.case import benchmark_case
from energympc.cli import main
from energympc.control.nmpc import NMPCController
from energympc.control.tuning import normalised_tuning
from energympc.errors import InputError
from energympc.ocp import NMPCConfig
from energympc.ocp.config import MAX_NODES, MAX_RK4_STEP_S, MAX_RK4_SUBSTEPS
from energympc.vehicle.parameters import DATA, load_params


@pytest.fixture(scope="module")
def case():
    params = load_params()
    x0, ref = benchmark_case(params)
    return x0, ref, params


@pytest.mark.parametrize(
    "line, new, key, form",
    [
        ("nodes: 25", "nodes: 100000", "nmpc.nodes", f"an integer in [2, {MAX_NODES}]"),
        ("rk4_substeps: 2", "rk4_substeps: 1000000", "nmpc.rk4_substeps",
         f"an integer in [1, {MAX_RK4_SUBSTEPS}]"),
        ("horizon_s: 2.0", "horizon_s: 1.0e+6", "nmpc.horizon_s",
         f"at most nodes * rk4_substeps * {MAX_RK4_STEP_S:g} s = 50 s"),
    ],
)  # fmt: skip
def test_run_with_a_constraints_file_beyond_the_limits_exits_2(tmp_path, capsys, line, new, key,
                                                                form):  # fmt: skip
    text = (DATA / "constraints.yaml").read_text()
    assert line in text
    f = tmp_path / "c.yaml"
    f.write_text(text.replace(line, new, 1))
    out = tmp_path / "out"
    argv = ["run", "--constraints", str(f), "--duration", "0.1", "--no-report", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert f"{f}: key '{key}': expected {form}" in err
    assert not out.exists()


def test_limits_are_the_edges_of_what_is_accepted():
    cfg = NMPCConfig()
    S = cfg.rk4_substeps
    cfg.replace(nodes=MAX_NODES, horizon_s=MAX_NODES * S * MAX_RK4_STEP_S)  # the edge: accepted
    with pytest.raises(InputError, match="key 'nodes': expected an integer in"):
        cfg.replace(nodes=MAX_NODES + 1)
    with pytest.raises(InputError, match="key 'horizon_s'"):
        cfg.replace(horizon_s=25 * S * MAX_RK4_STEP_S * 1.001)
    cfg.replace(rk4_substeps=MAX_RK4_SUBSTEPS)
    with pytest.raises(InputError, match="key 'rk4_substeps'"):
        cfg.replace(rk4_substeps=MAX_RK4_SUBSTEPS + 1)
    # Radau: the step is the interval over the collocation degree
    cfg.replace(transcription="radau", radau_degree=4, horizon_s=25 * 4 * MAX_RK4_STEP_S)
    with pytest.raises(InputError, match="nodes \\* radau_degree"):
        cfg.replace(transcription="radau", radau_degree=2, horizon_s=25 * 4 * MAX_RK4_STEP_S)


@pytest.mark.parametrize(
    "changes, key",
    [
        ({"w_energy": "0.3"}, "w_energy"),
        ({"Q": "abc"}, "Q"),
        ({"horizon_s": "2"}, "horizon_s"),
        ({"mayer_factor": None}, "mayer_factor"),
        ({"energy_eps": "1"}, "energy_eps"),
        ({"nodes": True}, "nodes"),
        ({"u_s": (0.0, 0.0, 1e300, 0.0)}, "u_s"),
        ({"track_scale": 0.0}, "track_scale"),
        ({"horizon_s": 1e6}, "horizon_s"),
    ],
)  # fmt: skip
def test_a_bad_tuning_raises_when_it_is_set(case, changes, key):
    x0, ref, params = case
    ctrl = NMPCController(NMPCConfig.from_constraints(), params=params)
    before = ctrl.cfg
    with pytest.raises(InputError, match=f"NMPCConfig: key '{key}': expected "):
        ctrl.update_tuning(**changes)
    assert ctrl.cfg is before  # the tuning in use stays, and flies
    _, info = ctrl.step(0.0, x0, ref)
    assert info["ok"] and info["status"] == "ok"


@pytest.mark.parametrize(
    "options, name",
    [({"tol": 0.0}, "tol"), ({"tol": math.nan}, "tol"), ({"max_iter": 0}, "max_iter"),
     ({"rti_init_iterations": 0}, "rti_init_iterations"),
     ({"rti_init_iterations": 2.5}, "rti_init_iterations")],
)  # fmt: skip
def test_bad_solver_options_raise_when_the_controller_is_made(case, options, name):
    with pytest.raises(InputError, match=f"NMPC: option '{name}': expected "):
        NMPCController(NMPCConfig.from_constraints(), params=case[2], **options)


def test_w_energy_is_the_normalised_weight_in_the_api_as_in_the_cli(case):
    x0, ref, params = case
    cfg = NMPCConfig.from_constraints(w_energy=0.3)
    assert cfg.w_energy == 0.3 and cfg.w_track == pytest.approx(0.7)
    assert cfg.scales_pending == ("track_scale", "energy_scale")
    ctrl = NMPCController(cfg, params=params)
    _, info = ctrl.step(0.0, x0, ref)  # takes the scales of this first OCP, then flies w = 0.3
    assert info["ok"] and not ctrl.cfg.scales_pending
    by_hand = normalised_tuning(
        NMPCController(NMPCConfig.from_constraints(), params=params), params, ref, x0, 0.3, "energy"
    )  # the CLI's --w-energy 0.3
    for k in ("w_track", "w_energy", "track_scale", "energy_scale", "energy_measure"):
        assert getattr(ctrl.cfg, k) == by_hand[k], k
    # a reset: the next run's first OCP gives them again
    ctrl.reset(x0)
    assert ctrl.cfg.scales_pending == ("track_scale", "energy_scale")
    ctrl.step(0.0, x0, ref)
    assert ctrl.cfg.track_scale == by_hand["track_scale"]
    # the same through the controller's options (the registry's form)
    opt = NMPCController(NMPCConfig.from_constraints(), params=params, w_energy=0.3)
    assert opt.cfg.scales_pending == ("track_scale", "energy_scale")
    # raw scales, for those who want them: as given, nothing taken
    raw = NMPCConfig.from_constraints(w_energy=0.3, track_scale=1.0, energy_scale=1.0)
    assert not raw.scales_pending and raw.track_scale == raw.energy_scale == 1.0
    assert NMPCConfig.from_constraints().w_energy == 0.0  # no weight: the report's tracking OCP


def test_w_energy_out_of_range_and_pending_scales_are_refused(case):
    with pytest.raises(InputError, match="key 'w_energy': expected a weight in \\[0, 1\\)"):
        NMPCConfig.from_constraints(w_energy=1.0)
    with pytest.raises(InputError, match="key 'w_track': follows 'w_energy'"):
        NMPCConfig.from_constraints(w_energy=0.3, w_track=1.0)
    cfg = NMPCConfig.from_constraints(w_energy=0.3)
    ctrl = NMPCController(NMPCConfig.from_constraints(), params=case[2])
    with pytest.raises(InputError, match="taken by NMPCController at its first step"):
        ctrl.ocp.layout.pack(cfg, ctrl.pv, np.zeros((ctrl.ocp.layout.n_ref, 13)), cfg.h)
