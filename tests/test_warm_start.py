"""The Python warm start (energympc.control.warm_start, used by the converged SQP and IPOPT) is
the C warm start of rti.c: the same plan shifted to the same times, to 1e-12; and the active set
moves by whole nodes, rounded half to even as the C loop's nearbyint."""

import numpy as np
import pytest

from energympc.bench.case import benchmark_case
from energympc.control.nmpc import NMPCConfig, NMPCController
from energympc.control.warm_start import shift_active, shift_plan
from energympc.vehicle import model as M
from energympc.vehicle.parameters import load_params


@pytest.fixture(scope="module")
def rti():
    params = load_params()
    x0, ref = benchmark_case(params)
    ctrl = NMPCController(NMPCConfig.from_constraints(), params=params)
    _, info = ctrl.step(0.0, x0, ref)
    assert info["ok"]
    x1 = x0.copy()
    x1[3] = 0.05  # a second step: a plan stored at t = 0.02, not at 0
    _, info = ctrl.step(0.02, x1, ref)
    assert info["ok"] and ctrl.solver.info.t_plan == 0.02
    return ctrl


@pytest.mark.parametrize("nodes", [0.0, 0.25, 1.0, 2.7, 13.5, 24.9])
def test_python_shift_is_the_c_shift(rti, nodes):
    S, o, h = rti.solver, rti.ocp, rti.cfg.h
    plan, t_plan = S.plan.copy(), S.info.t_plan
    t = t_plan + nodes * h
    assert S.lib.ems_prepare(S.mem, t) == 0  # the C shift into the iterate
    ours = shift_plan(o, plan, t_plan, t, h)
    np.testing.assert_allclose(ours, S.iterate, rtol=0, atol=1e-12)
    X, _ = o.unpack(ours)
    assert np.allclose(np.linalg.norm(X[:, M.IQ], axis=1), 1.0, atol=1e-14)
    if nodes > 0:  # a shift, not the plan as it was (which would pass trivially)
        assert np.max(np.abs(ours - plan)) > 1e-6


def test_a_plan_older_than_the_age_limit_is_never_shifted_nor_flown(rti):
    """Past cfg.plan_age_limit_s (the horizon by default) the preparation is a cold start: the
    guess is the measured state held (the old shift clamped every node to the plan's last)."""
    S, o, h = rti.solver, rti.ocp, rti.cfg.h
    t_plan = S.info.t_plan
    t = t_plan + rti.cfg.plan_age_limit_s + h
    assert S.lib.ems_prepare(S.mem, t) == 0
    X, _ = o.unpack(S.iterate.copy())
    assert S.info.cold_start == 1 and np.all(X == X[0])


def test_active_set_moves_by_whole_nodes_half_to_even():
    N, h = 5, 0.25  # binary fractions: the half nodes are exact
    act0 = np.arange(N * M.NU, dtype=np.int32)
    lam0 = np.arange(1.0, N + 3)

    def shift_duals(lam, s):  # stands for the C's: called with the whole-node shift
        calls.append(s)

    for elapsed, s in ((0.1, 0), (0.125, 0), (0.375, 2), (0.625, 2), (0.25, 1), (10.0, N)):
        act, lam, calls = act0.copy(), lam0.copy(), []
        shift_active(act, lam, 0.0, elapsed, h, shift_duals)
        a, a0 = act.reshape(N, M.NU), act0.reshape(N, M.NU)
        if s == 0:
            assert np.array_equal(act, act0) and not calls
            continue
        assert np.array_equal(a[: N - s], a0[s:]) and calls == [s]
        tail = a0[-1] if s < N else np.zeros(M.NU)
        assert np.all(a[N - s :] == tail)


def test_the_row_multipliers_shift_by_nodes_in_c(rti):
    """emsqp_shift_duals (riccati.c's emsr_shift_duals): node-wise rows take those s nodes
    later, the last s nodes start at zero, the coupling rows are kept."""
    from energympc.solvers.embedded import CompiledSQP

    o = rti.ocp
    L = CompiledSQP(o)
    n, N, nx = L.lam.size, o.N, o.nx
    lam = np.arange(1.0, n + 1)
    L.shift_duals(lam, 2)
    bounds = lam[: 2 * N * nx].reshape(N, 2 * nx)  # state bounds of nodes 1..N
    ref = np.arange(1.0, n + 1)[: 2 * N * nx].reshape(N, 2 * nx)
    assert np.array_equal(bounds[:-2], ref[2:]) and np.all(bounds[-2:] == 0)
    rows = lam[2 * N * nx : 2 * N * nx + 2 * (N + 1) * 3].reshape(N + 1, 6)
    ref_rows = np.arange(1.0, n + 1)[2 * N * nx : 2 * N * nx + 2 * (N + 1) * 3].reshape(N + 1, 6)
    assert np.array_equal(rows[:-2], ref_rows[2:]) and np.all(rows[-2:] == 0)
    c0 = 2 * N * nx + 2 * (N + 1) * 3
    assert np.array_equal(lam[c0 : c0 + 2], np.arange(1.0, n + 1)[c0 : c0 + 2])
