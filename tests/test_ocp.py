"""OCP and embedded SQP: the report's 3.3 sanity check (embedded converged == IPOPT), Radau close,
exact QP solves, energy hooks (weight lowers energy use, epsilon constraint holds)."""

import numpy as np
import pytest

from energympc.bench.case import benchmark_case
from energympc.control.nmpc import NMPCController
from energympc.errors import InputError
from energympc.ocp import MultipleShootingOCP, NMPCConfig, RadauOCP
from energympc.simulation.cost import stage_cost_numeric
from energympc.solvers.ipopt import IpoptSolver
from energympc.vehicle import model as M
from energympc.vehicle.parameters import load_params


@pytest.fixture(scope="module")
def case():
    x0, ref = benchmark_case()
    return x0, ref, NMPCConfig.from_constraints(), load_params()


@pytest.fixture(scope="module")
def converged(case):
    x0, ref, cfg, params = case
    ctrl = NMPCController(cfg, solver="embedded", mode="converged", params=params, tol=1e-10,
                          max_iter=300)  # fmt: skip
    u, info = ctrl.step(0.0, x0, ref)
    return ctrl, u, info


def test_config_from_constraints_matches_report_case(case):
    cfg = case[2]
    # the report's 25 segments over H = 2 s; the RK4 substeps are ours (constraints.yaml)
    assert cfg.nodes == 25 and cfg.horizon_s == 2.0 and cfg.rk4_substeps == 2
    assert cfg.Q == (1, 1, 1, 1, 1, 1, 10, 10, 10, 10, 10, 10, 10) and cfg.mayer_factor == 10
    with pytest.raises(InputError, match="R"):
        cfg.replace(R=(1, 1, -1, 1))
    with pytest.raises(InputError, match="unknown key"):
        cfg.replace(nodez=3)


def test_stage_cost_matches_report_equations(case):
    """l = e'Qe + du'R du with q_err = q_ref o conj(q) - 1 (eq. 17-19): zero at the reference."""
    x0, ref, cfg, _ = case
    xr = ref.states([0.0])
    x = np.concatenate([xr[0], [100.0], np.zeros(M.NX - 14)])  # full SOC, rested pack
    l, lnc = stage_cost_numeric(x, np.array(cfg.u_s), xr, cfg)
    assert l[0] == pytest.approx(0.0) and lnc[0] == pytest.approx(0.0)
    l, lnc = stage_cost_numeric(x0, np.array(cfg.u_s), xr, cfg)
    # only attitude is off: q_err = conj(q) - 1 for q_ref = 1; pitch -30 deg
    q = x0[9:13]
    expected = 10 * ((q[0] - 1) ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    assert lnc[0] == pytest.approx(expected)


def test_embedded_converged_equals_ipopt(case, converged):
    """Report 3.3 on the battery-coupled OCP. This OCP has several stationary points close in
    cost since the pack voltage couples throttle and thrust: from the same hover guess the
    solvers end at different ones (measured: embedded 5.503, IPOPT 5.528 and, in another run,
    5.605), and IPOPT started at the embedded point moves on to 5.488 (an SQP can stop at a
    stationary point that IPOPT's inertia correction leaves). The check: all of them within 3 %
    in cost, and the first controls within 0.1 of each other."""
    x0, ref, cfg, params = case
    ctrl, u, info = converged
    assert info["status"] == "ok"
    o = ctrl.ocp
    P = ctrl.parameters(0.0, ref)
    ip = IpoptSolver(o)
    for guess in (o.pack_w(info["predicted_x"], info["predicted_u"]),
                  o.initial_guess(x0, M.hover_trim(ctrl.pv, x0))):  # fmt: skip
        r = ip.solve(x0, P, cfg, guess)
        assert r["ok"]
        _, U = o.unpack(r["w"])
        assert abs(r["cost"] - info["cost"]) / info["cost"] < 0.03
        assert np.max(np.abs(U[0] - u)) < 0.1
    # physically sensible: pitch back up (dP saturated), more than hover throttle
    assert u[1] > 0.9 and u[2] > M.hover_trim(ctrl.pv, x0)[2]


def test_radau_close_to_multiple_shooting(case, converged):
    x0, ref, cfg, params = case
    _, _, info = converged
    rc = cfg.replace(transcription="radau", nodes=6, radau_degree=4)
    ro = RadauOCP(rc)
    pv = M.param_vector(params)
    P = ro.layout.pack(rc, pv, ref.states(ro.ref_times(rc.h)), rc.h)
    r = IpoptSolver(ro).solve(x0, P, rc, ro.initial_guess(x0, M.hover_trim(pv)))
    assert r["ok"]
    X, U = ro.unpack(r["w"])
    Xe = info["predicted_x"]
    t_ms, t_r = np.arange(26) * cfg.h, np.arange(7) * rc.h
    pos = np.column_stack([np.interp(t_r, t_ms, Xe[:, i]) for i in range(6, 9)])
    # coarser input grid (6 x 0.33 s): close, not equal (measured: 0.18 m, du0 0.34)
    assert np.max(np.abs(X[:, 6:9] - pos)) < 0.3
    assert np.max(np.abs(X[-1, 6:9] - Xe[-1, 6:9])) < 0.1


def test_qp_step_is_exact_newton_for_linear_quadratic_limit(case):
    """Two RTI steps from the converged solution do not move it (it is a fixed point)."""
    x0, ref, cfg, params = case
    ctrl = NMPCController(cfg, solver="embedded", mode="converged", params=params, tol=1e-10)
    ctrl.step(0.0, x0, ref)
    w = ctrl._plan[1]
    P = ctrl.parameters(0.0, ref)
    r = ctrl.solver.solve(x0, P, cfg, w, ctrl._act, ctrl._lam, max_iter=1)
    assert r["ok"] and r["step"] < 1e-6


def test_energy_weight_lowers_predicted_energy(case):
    x0, ref, cfg, params = case
    used = []
    for w in (0.0, 0.5):
        c = cfg.replace(w_track=1 - w, w_energy=w, energy_measure="charge_mah")
        ctrl = NMPCController(c, solver="embedded", mode="converged", params=params)
        _, info = ctrl.step(0.0, x0, ref)
        assert info["status"] == "ok"
        _, E = ctrl.solver.evaluate(ctrl.parameters(0.0, ref), ctrl._plan[1])
        used.append(E)
    assert used[1] < used[0] - 0.1  # mAh over the 2 s horizon


def test_epsilon_constraint_respected(case):
    x0, ref, cfg, params = case
    cfg = cfg.replace(energy_measure="charge_mah")  # the cap below is in mAh (default: Wh)
    ctrl = NMPCController(cfg, solver="embedded", mode="converged", params=params)
    ctrl.step(0.0, x0, ref)
    _, free = ctrl.solver.evaluate(ctrl.parameters(0.0, ref), ctrl._plan[1])
    eps = free - 1.0  # 1 mAh less than the unconstrained plan: feasible (hover needs less)
    ctrl.update_tuning(energy_eps=eps)
    ctrl.reset(None)
    _, info = ctrl.step(0.0, x0, ref)
    assert info["status"] == "ok"
    _, E = ctrl.solver.evaluate(ctrl.parameters(0.0, ref), ctrl._plan[1])
    assert E <= eps + 1e-6
    # same for IPOPT on the same NLP
    o = ctrl.ocp
    r = IpoptSolver(o).solve(x0, ctrl.parameters(0.0, ref), ctrl.cfg,
                             o.initial_guess(x0, M.hover_trim(ctrl.pv)))  # fmt: skip
    assert r["ok"]
    _, E_ip = ctrl.solver.evaluate(ctrl.parameters(0.0, ref), r["w"][: o.nw])
    assert E_ip <= eps + 1e-5


def test_runtime_parameters_need_no_rebuild(case):
    x0, ref, cfg, params = case
    ctrl = NMPCController(cfg, solver="embedded", mode="rti", params=params)
    solver = ctrl.solver
    ctrl.update_tuning(horizon_s=1.5, R=(2, 2, 2, 2), w_energy=0.1, u_upper=(1, 1, 0.9, 1))
    assert ctrl.solver is solver
    u, info = ctrl.step(0.0, x0, ref)
    assert info["status"] == "ok" and u[2] <= 0.9 + 1e-12
    ip = NMPCController(cfg.replace(nodes=5), solver="ipopt", params=params)  # rebuild check
    nlp = ip.solver.nlp
    ip.update_tuning(mayer_factor=5.0)
    assert ip.solver.nlp is nlp
    ip.update_tuning(nodes=6)
    assert ip.solver.nlp is not nlp and ip.ocp.N == 6


def test_multiple_shooting_layout_roundtrip(case):
    cfg = case[2]
    o = MultipleShootingOCP(cfg.replace(nodes=5))
    X, U = (
        np.random.default_rng(0).normal(size=(6, M.NX)),
        np.random.default_rng(1).normal(size=(5, 4)),
    )
    X2, U2 = o.unpack(o.pack_w(X, U))
    assert np.array_equal(X, X2) and np.array_equal(U, U2)
    assert np.array_equal(o.pack_w(X, U)[o.iu(2)], U[2])


def test_soft_reserve_constraint(case):
    """SOC reserve at the end of the horizon holds when feasible; inactive at -inf."""
    x0, ref, cfg, params = case
    ctrl = NMPCController(cfg, solver="embedded", mode="converged", params=params)
    ctrl.step(0.0, x0, ref)
    soc_free = ctrl._plan[1][ctrl.ocp.ix(ctrl.ocp.N)][13]
    reserve = soc_free + 0.02  # % above what the unconstrained plan ends with
    ctrl.update_tuning(soc_reserve_pct=reserve)
    ctrl.reset(None)
    _, info = ctrl.step(0.0, x0, ref)
    assert info["status"] == "ok"
    assert ctrl._plan[1][ctrl.ocp.ix(ctrl.ocp.N)][13] >= reserve - 1e-6
    ctrl.update_tuning(soc_reserve_pct=-np.inf)
    ctrl.reset(None)
    ctrl.step(0.0, x0, ref)
    assert ctrl._plan[1][ctrl.ocp.ix(ctrl.ocp.N)][13] == pytest.approx(soc_free, abs=1e-6)


def test_interval_linearisation_is_the_derivative_of_the_model(case):
    """The OCP's interval Jacobians (substeps chained, the pack voltage's Newton iteration
    differentiated by the implicit-function theorem) equal CasADi's derivative of the model's
    own RK4 x 4 interval through every Newton step, at random states under load, to the
    residual of the iteration (1e-8 relative); the values bit for bit; and both match central
    differences."""
    import casadi as ca

    _, _, cfg, params = case
    ocp = MultipleShootingOCP(cfg)
    s = ocp.layout.sym(P := ca.SX.sym("P", ocp.layout.size))
    dyn = ocp._dynamics_linearization(P, s)
    x, u = ca.SX.sym("x", ocp.nx), ca.SX.sym("u", M.NU)
    xn = M.rk4(M.dynamics, x, u, s["p"], s["wind"], s["h"], ocp.substeps)
    ref = ca.Function("ref", [x, u, P], [xn, ca.jacobian(xn, x), ca.jacobian(xn, u)])
    rng = np.random.default_rng(3)
    x0, _ = benchmark_case(params)
    pv = M.param_vector(params)
    u_h = M.hover_trim(pv)
    for _ in range(4):
        xi = x0.copy()
        xi[:6] += 0.5 * rng.standard_normal(6)
        xi[M.ISOC] = rng.uniform(20, 100)
        xi[M.NX_BASE :] = rng.uniform(0.0, 0.05, M.NX - M.NX_BASE)
        ui = np.clip(u_h + 0.2 * rng.standard_normal(4), cfg.u_lower, cfg.u_upper)
        Pv = ocp.layout.pack(cfg, pv, np.tile(x0[:13], (ocp.N + 1, 1)), cfg.h)
        got = [np.array(o) for o in dyn(xi, ui, Pv)]
        want = [np.array(o) for o in ref(xi, ui, Pv)]
        assert np.array_equal(got[0], want[0])
        for g, w in zip(got[1:], want[1:], strict=True):
            assert np.max(np.abs(g - w)) <= 1e-8 * max(1.0, np.max(np.abs(w)))
        e = 1e-6  # central differences of the value, one input direction
        du = np.zeros(4)
        du[2] = e
        fd = (np.array(dyn(xi, ui + du, Pv)[0]) - np.array(dyn(xi, ui - du, Pv)[0])) / (2 * e)
        assert np.max(np.abs(fd.ravel() - got[2][:, 2])) < 1e-6
