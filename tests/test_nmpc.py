"""NMPC controller: closed loop recovery with the embedded RTI, failure handling, codegen cache."""

import numpy as np
import pytest

from energympc.bench.case import benchmark_case, recovery_time_s
from energympc.control.nmpc import NMPCConfig, NMPCController
from energympc.simulation import simulate
from energympc.solvers import codegen
from energympc.vehicle.model import NX
from energympc.vehicle.parameters import load_params


@pytest.fixture(scope="module")
def case():
    x0, ref = benchmark_case()
    return x0, ref, NMPCConfig.from_constraints(), load_params()


def test_rti_closed_loop_recovers_and_ends_within_5cm(case):
    x0, ref, cfg, params = case
    ctrl = NMPCController(cfg, solver="embedded", mode="rti", params=params)
    res = simulate(ctrl, ref, 2.5, params, x0=x0)
    m = res.metrics
    assert m["controller_failures"] == 0
    assert m["final_position_error_m"] < 0.05
    assert recovery_time_s(res.df) < 1.5
    steps = res.steps
    assert steps[5]["predicted_x"].shape == (26, NX) and steps[5]["iterations"] == 1
    assert steps[5]["predicted_t"][0] == pytest.approx(res.controls["t_s"][5])


def test_nan_state_returns_finite_clipped_input(case):
    x0, ref, cfg, params = case
    ctrl = NMPCController(cfg, solver="embedded", mode="rti", params=params)
    u_ok, _ = ctrl.step(0.0, x0, ref)
    bad = x0.copy()
    bad[3] = np.nan
    u, info = ctrl.step(0.02, bad, ref)
    assert info["status"] == "nonfinite" and info["ok"] is False
    assert np.all(np.isfinite(u))
    assert np.all(u >= np.array(cfg.u_lower)) and np.all(u <= np.array(cfg.u_upper))
    # the shifted previous plan, not a made-up input
    assert np.allclose(u, np.clip(ctrl._plan[1][ctrl.ocp.iu(0)], cfg.u_lower, cfg.u_upper))
    del u_ok


def test_forced_qp_failure_returns_previous_plan(case):
    """A QP that cannot be factorised (negative Levenberg term in the C loop's QP options): the
    C status reaches the caller unchanged and the previous plan's input is flown."""
    x0, ref, cfg, params = case
    ctrl = NMPCController(cfg, solver="embedded", mode="rti", params=params)
    ctrl.step(0.0, x0, ref)
    plan_u = ctrl._plan[1][ctrl.ocp.iu(0)].copy()
    lib, mem = ctrl.solver.lib, ctrl.solver.mem
    assert lib.ems_set_qp_options(mem, 100, 1e-9, -1e3) == 0  # stage KKT matrices not PD
    u, info = ctrl.step(0.02, x0, ref)
    assert info["ok"] is False and info["status"] == "factorization"
    assert info["solver_status"] == "factorization"
    assert np.all(np.isfinite(u)) and np.allclose(u, np.clip(plan_u, cfg.u_lower, cfg.u_upper))
    ctrl.update_tuning()  # pushes the config (and its QP options) into the C loop again
    _, info = ctrl.step(0.04, x0, ref)  # recovers on the next step
    assert info["ok"] is True


def test_ipopt_controller_same_interface(case):
    x0, ref, cfg, params = case
    ctrl = NMPCController(cfg.replace(nodes=10), solver="ipopt", params=params)
    u, info = ctrl.step(0.0, x0, ref)
    assert info["status"] == "ok" and info["iterations"] > 0 and np.all(np.isfinite(u))
    assert info["predicted_x"].shape == (11, NX) and ctrl.solver_name == "ipopt-warm/ms"


def test_registry_signature(case):
    x0, ref, cfg, params = case
    from energympc.vehicle.parameters import load_constraints

    ctrl = NMPCController(params, load_constraints(), control_rate_hz=50.0)
    assert ctrl.solver_name == "sqp-rti/riccati-pdas"


def test_codegen_cache_and_fallback(tmp_path, monkeypatch):
    import casadi as ca

    x = ca.SX.sym("x", 2)
    f = ca.Function("ems_test_sq", [x], [ca.sumsqr(x)])
    monkeypatch.setenv("ENERGYMPC_CACHE", str(tmp_path))
    g = codegen.compile_functions([f], "ems_test_sq")["ems_test_sq"]
    assert float(g([3, 4])) == 25.0
    libs = list(tmp_path.glob("ems_test_sq_*.so"))
    assert len(libs) == 1
    codegen.compile_functions([f], "ems_test_sq")  # cached: no new build
    assert list(tmp_path.glob("ems_test_sq_*.so")) == libs
    monkeypatch.setenv("CC", "/nonexistent/cc")
    monkeypatch.setattr(codegen.shutil, "which", lambda _: None)
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        h = codegen.compile_shared("int x;", "ems_nocc")
    assert h is None


def test_export_c_writes_sources(tmp_path):
    from energympc.solvers.embedded import export_c

    paths = export_c(tmp_path, NMPCConfig.from_constraints(nodes=5))
    names = sorted(p.name for p in paths)
    assert names == ["ems_lin.c", "ems_lin.h", "energympc_nmpc.c"]
    assert "ems_feedback" in (tmp_path / "energympc_nmpc.c").read_text()
