"""The C RTI loop (rti.c) through its binding: the shift of the plan, the preparation/feedback
split, the caller-provided workspace, every status code, and the compiled closed loop of the
studies against the Python simulator's loop."""

import ctypes

import numpy as np
import pytest

from energympc.bench.case import benchmark_case
from energympc.control.nmpc import NMPCConfig, NMPCController
from energympc.errors import InputError
from energympc.simulation import simulate
from energympc.simulation.compiled import simulate_compiled
from energympc.vehicle import model as M
from energympc.vehicle.parameters import load_params


@pytest.fixture(scope="module")
def case():
    params = load_params()
    x0, ref = benchmark_case(params)
    return x0, ref, NMPCConfig.from_constraints(), params


def _ctrl(case, **kw):
    return NMPCController(case[2], params=case[3], **kw)


def test_shift_by_one_node_moves_the_plan(case):
    x0, ref, cfg, _ = case
    ctrl = _ctrl(case)
    ctrl.step(0.0, x0, ref)
    S, o = ctrl.solver, ctrl.ocp
    X, U = o.unpack(S.plan.copy())
    h = cfg.h
    S.lib.ems_prepare(S.mem, h)  # one node later: node k of the new plan is old node k + 1
    Xs, Us = o.unpack(S.iterate.copy())
    assert np.allclose(Xs[:-1], X[1:], atol=1e-12) and np.allclose(Xs[-1], X[-1], atol=1e-12)
    assert np.array_equal(Us[:-1], U[1:]) and np.array_equal(Us[-1], U[-1])
    S.lib.ems_prepare(S.mem, 0.25 * h)  # a quarter node: linear interpolation, unit quaternion
    Xq, Uq = o.unpack(S.iterate.copy())
    lin = 0.75 * X[:-1] + 0.25 * X[1:]
    assert np.allclose(Xq[:-1, :9], lin[:, :9], atol=1e-12)
    assert np.allclose(np.linalg.norm(Xq[:, M.IQ], axis=1), 1.0, atol=1e-14)
    assert np.array_equal(Uq, U)  # inputs held until the next node


def test_prepare_feedback_split_is_the_step(case):
    x0, ref, cfg, _ = case
    a, b = _ctrl(case), _ctrl(case)
    a.step(0.0, x0, ref)
    b.step(0.0, x0, ref)
    x1 = x0.copy()
    x1[3] = 0.05
    u_a, info = a.step(0.02, x1, ref)
    S = b.solver
    xref = np.ascontiguousarray(ref.states(0.02 + b.ocp.ref_times(cfg.h)))
    assert S.lib.ems_set_reference(S.mem, xref.ctypes.data) == 0
    assert S.lib.ems_prepare(S.mem, 0.02) == 0  # before the state is known
    xb = np.ascontiguousarray(x1)
    S.lib.ems_set_state(S.mem, xb.ctypes.data)
    assert S.lib.ems_feedback(S.mem) == 0
    assert np.array_equal(S.u0, u_a) and np.array_equal(S.plan, a.solver.plan)
    assert info["prep_ms"] > 0 and info["feedback_ms"] > 0 and info["iterations"] == 1


def test_caller_workspace_gives_the_same_steps(case):
    """ems_init on a caller's buffer (no allocation at all): the same numbers as ems_create."""
    x0, ref, cfg, params = case
    ctrl = _ctrl(case)
    S, lib = ctrl.solver, ctrl.solver.lib
    n = lib.ems_workspace_size()
    buf = np.zeros(n // 8 + 1)
    assert lib.ems_init(buf.ctypes.data, 8) is None  # too small: refused
    m = lib.ems_init(buf.ctypes.data, n)
    assert m
    ctrl.sync_c()
    P = np.ascontiguousarray(S.P.copy())
    lo, hi = (np.ascontiguousarray(v, float) for v in (cfg.u_lower, cfg.u_upper))
    u_h = np.ascontiguousarray(ctrl._hover_u())
    assert lib.ems_set_params(m, P.ctypes.data) == 0
    assert lib.ems_set_input_bounds(m, lo.ctypes.data, hi.ctypes.data) == 0
    assert lib.ems_set_limits(m, cfg.z_max_m, np.inf, -np.inf) == 0
    assert lib.ems_set_initial_input(m, u_h.ctypes.data) == 0
    xr = np.ascontiguousarray(ref.states(ctrl.ocp.ref_times(cfg.h)))
    xc = np.ascontiguousarray(x0)
    for t in (0.0, 0.02, 0.04):
        u, _ = ctrl.step(t, x0, ref)
        assert lib.ems_step_measured(m, t, xc.ctypes.data, xr.ctypes.data) == 0
        u_m = np.ctypeslib.as_array(ctypes.cast(lib.ems_u0(m), ctypes.POINTER(ctypes.c_double)),
                                    (M.NU,))  # fmt: skip
        assert np.array_equal(u, u_m)


def test_status_nonfinite_and_fallback(case):
    x0, ref, cfg, _ = case
    ctrl = _ctrl(case)
    u_hover = ctrl._hover_u()
    bad = x0.copy()
    bad[0] = np.nan
    u, info = ctrl.step(0.0, bad, ref)  # no plan yet: the hover input
    assert info["status"] == "nonfinite" and info["ok"] is False
    assert np.allclose(u, u_hover)
    ctrl.step(0.0, x0, ref)
    plan_u = ctrl.ocp.unpack(ctrl.solver.plan)[1]
    u, info = ctrl.step(0.1, bad, ref)  # 0.1 s = node 1 of the stored plan
    assert info["solver_status"] == "nonfinite"
    assert np.allclose(u, np.clip(plan_u[1], cfg.u_lower, cfg.u_upper))


def test_status_max_iter_of_a_cold_start_is_flown_and_said(case):
    x0, ref, cfg, _ = case
    ctrl = _ctrl(case, rti_init_iterations=1)
    u, info = ctrl.step(0.0, x0, ref)
    assert info["solver_status"] == "max_iter" and info["cold_start"] is True
    assert info["ok"] is True and info["status"] == "ok" and "cold start" in info["note"]
    assert info["iterations"] == 1 and np.all(np.isfinite(u))
    _, info = ctrl.step(0.02, x0, ref)
    assert info["solver_status"] == "ok" and info["cold_start"] is False


def test_a_failed_line_search_says_so_and_flies_the_last_accepted_iterate(case):
    """A step tolerance no step can meet: the cold SQP runs until the merit stalls at the
    rounding level near the optimum, where no halving decreases it: line_search (the old loop
    accepted the last trial silently), flown as the last accepted iterate, and said so."""
    x0, ref, cfg, _ = case
    ctrl = _ctrl(case, tol=1e-300, rti_init_iterations=300)
    u, info = ctrl.step(0.0, x0, ref)
    assert info["solver_status"] == "line_search" and info["qp_status"] == "ok"
    assert info["ok"] is True and "failed line search" in info["note"]
    assert info["iterations"] < 300 and np.all(np.isfinite(u))
    # the iterate flown is the converged one (the default tolerance's), to the SQP's tolerance
    ok = _ctrl(case)
    u_ok, _ = ok.step(0.0, x0, ref)
    assert np.allclose(u, u_ok, atol=1e-5)


def test_a_cold_start_whose_qp_failed_is_never_flown(case):
    """QP max_iter 1 on the cold start: its QP does not settle (qp_max_iter, its own code, not
    the SQP's max_iter), the C says do not fly, the hover input comes out, and Python agrees."""
    x0, ref, cfg, _ = case
    ctrl = _ctrl(case)
    ctrl.sync_c()
    S = ctrl.solver
    assert S.lib.ems_set_qp_options(S.mem, 1, 1e-9, 1e-8) == 0
    u, info = ctrl.step(0.0, x0, ref)
    assert info["solver_status"] == "qp_max_iter" and info["qp_status"] == "qp_max_iter"
    assert S.info.fly == 0 and info["ok"] is False and info["cold_start"] is True
    assert np.allclose(u, ctrl._hover_u()) and S.info.plan_valid == 0


def test_a_plan_older_than_its_age_limit_is_not_the_fallback(case):
    x0, ref, cfg, _ = case
    ctrl = _ctrl(case, max_plan_age_s=0.05)
    _, info = ctrl.step(0.0, x0, ref)
    assert info["ok"]
    bad = x0.copy()
    bad[0] = np.nan
    S = ctrl.solver
    plan_u = ctrl.ocp.unpack(S.plan)[1]
    u, info = ctrl.step(0.04, bad, ref)  # young enough: the plan's input for t
    assert info["ok"] is False and S.info.plan_valid == 1
    assert np.allclose(u, np.clip(plan_u[0], cfg.u_lower, cfg.u_upper))
    u, info = ctrl.step(0.1, bad, ref)  # 0.1 s > 0.05 s: never flown, the initial input
    assert info["ok"] is False and S.info.plan_valid == 0 and info["plan_age_s"] > 0.05
    assert np.allclose(u, ctrl._hover_u())


def test_a_cold_start_in_flight_is_one_step_a_period_and_flies_once_settled(case):
    """The plan lost in flight (older than its age limit): real-time cold starts, each step the
    work of a warm one (one linearisation, one QP), not flown until a step moves the plan's
    positions by at most cold_settle_m; the first step after a reset stays the whole SQP, and
    cold_start "converged" keeps the whole SQP in flight too."""
    x0, ref, cfg, _ = case
    ctrl = _ctrl(case, max_plan_age_s=0.1)
    _, info = ctrl.step(0.0, x0, ref)  # before the flight: the whole cold-start SQP
    assert info["ok"] and info["cold_start"] and info["iterations"] > 1
    u, info = ctrl.step(0.2, x0, ref)  # the plan is 0.2 s old: lost
    assert info["cold_start"] and info["iterations"] == 1
    assert info["solver_status"] == "warming" and info["ok"] is False
    assert np.allclose(u, ctrl._hover_u())  # its iterate is not a plan to fly
    t, statuses = 0.2, []
    while info["solver_status"] == "warming" and t < 1.0:
        x = ctrl.ocp.unpack(ctrl.solver.plan.copy())[0][1]  # the vehicle follows the iterate
        t += cfg.h  # one node later
        u, info = ctrl.step(t, x, ref)
        assert not info["cold_start"] and info["iterations"] == 1
        statuses.append(info["solver_status"])
    assert statuses[-1] == "ok" and info["ok"] and len(statuses) < 10
    assert "predicted_x" in info
    # a step that moves the plan by more than the tolerance keeps it warming
    strict = _ctrl(case, max_plan_age_s=0.1, cold_settle_m=1e-12)
    strict.step(0.0, x0, ref)
    out = [strict.step(0.2 + 0.02 * k, x0, ref)[1]["solver_status"] for k in range(4)]
    assert out == ["warming"] * 4
    ctrl.reset(x0)
    _, info = ctrl.step(0.0, x0, ref)  # after a reset: the whole SQP again
    assert info["ok"] and info["iterations"] > 1
    whole = _ctrl(case, max_plan_age_s=0.1, cold_start="converged")
    whole.step(0.0, x0, ref)
    _, info = whole.step(0.2, x0, ref)
    assert info["cold_start"] and info["iterations"] > 1 and info["ok"]


def test_the_cold_start_options_are_checked():
    with pytest.raises(InputError, match="cold_start"):
        NMPCConfig(cold_start="fast").validate()
    with pytest.raises(InputError, match="cold_settle_m"):
        NMPCConfig(cold_settle_m=0.0).validate()


def test_status_infeasible_and_bad_input(case):
    x0, ref, cfg, _ = case
    # every input fixed (lower = upper) and the ground limit 5 m above the vehicle: the hard
    # z <= z_max of node 1 is out of reach of the (no) free inputs
    ctrl = _ctrl(case)
    ctrl.update_tuning(u_lower=(0, 0, 0.5, 0), u_upper=(0, 0, 0.5, 0), z_max_m=-6.0)
    _, info = ctrl.step(0.0, x0, ref)
    assert info["solver_status"] == "infeasible" and info["ok"] is False
    S = ctrl.solver
    P = np.full(ctrl.ocp.layout.size, np.nan)
    assert S.lib.ems_set_params(S.mem, P.ctypes.data) == 5  # EMS_BAD_INPUT, nothing changed
    assert np.all(np.isfinite(S.P))
    assert S.lib.ems_set_param_block(S.mem, S.P.size - 1, 2, P.ctypes.data) == 5


def test_plan_cost_terms_in_c_are_the_ocp_function(case):
    x0, ref, cfg, _ = case
    ctrl = _ctrl(case)
    _, info = ctrl.step(0.0, x0, ref)
    out = np.zeros(2)
    S = ctrl.solver
    assert S.lib.ems_plan_cost_terms(S.mem, out.ctypes.data) == 0
    assert np.allclose(out, ctrl.plan_cost_terms(info, ref), rtol=1e-12)


def test_compiled_closed_loop_is_the_python_loop_in_wind(case):
    """The studies' compiled loop (plant + controller in C, one call) against the simulator's
    Python loop on the same C controller: gusty wind, mismatched plant, a moving reference."""
    from energympc.simulation import Wind
    from energympc.simulation.manoeuvres import get_manoeuvre

    params = case[3]
    man = get_manoeuvre("relocate_2m")
    plant = params.replace(mass_kg=params.mass_kg * 1.05)
    wind = Wind(3.0, 30.0, 0.5, 1.0)
    kw = dict(x0=man.x0(params), wind=wind, seed=3, plant_params=plant)
    a = simulate(_ctrl(case), man.reference(), 1.5, params, **kw)
    b = simulate_compiled(_ctrl(case), man.reference(), 1.5, params, **kw)
    cols = [c for c in a.df.columns if c != "ground_contact"]
    assert np.max(np.abs(a.df[cols].to_numpy() - b.df[cols].to_numpy())) < 1e-9
    assert list(a.controls["status"]) == list(b.controls["status"])
    assert a.metrics["energy_used_wh"] == pytest.approx(b.metrics["energy_used_wh"], rel=1e-12)
    s_a, s_b = a.steps[10], b.steps[10]
    assert np.max(np.abs(s_a["predicted_x"] - s_b["predicted_x"])) < 1e-9


def test_the_python_line_search_sqp_is_the_c_cold_start(case):
    """The converged mode's Python SQP (EmbeddedSolver.solve, Gauss-Newton: exact=False) from
    the cold guess is rti.c's cold start: the same iterations and the same plan, bit for bit
    (one QP, one merit function: emsqp_penalty; its twin logic is held to the C here)."""
    from energympc.solvers.embedded import EmbeddedSolver

    x0, ref, cfg, _ = case
    c = _ctrl(case)
    _, info = c.step(0.0, x0, ref)
    assert info["cold_start"] and info["iterations"] > 5
    nx = c.ocp.nx
    w = c.ocp.initial_guess(x0[:nx], c._hover_u())
    r = EmbeddedSolver(c.ocp).solve(
        x0[:nx],
        np.array(c.solver.P),
        c.cfg,
        w,
        max_iter=c.rti_init_iterations,
        tol=c.tol,
        exact=False,
    )
    assert r["status"] == "ok" and r["iterations"] == info["iterations"]
    assert np.array_equal(r["w"], c.solver.plan)
