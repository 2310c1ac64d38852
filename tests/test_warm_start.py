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


@pytest.mark.parametrize("nodes", [0.0, 0.25, 1.0, 2.7, 13.5, 24.9, 40.0])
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


def test_active_set_moves_by_whole_nodes_half_to_even():
    N, h = 5, 0.25  # binary fractions: the half nodes are exact
    act0 = np.arange(N * M.NU, dtype=np.int32)
    lam0 = np.arange(1.0, N + 3)  # N ground multipliers, then energy and reserve
    for elapsed, s in ((0.1, 0), (0.125, 0), (0.375, 2), (0.625, 2), (0.25, 1), (10.0, N)):
        act, lam = act0.copy(), lam0.copy()
        shift_active(act, lam, 0.0, elapsed, h)
        a, a0 = act.reshape(N, M.NU), act0.reshape(N, M.NU)
        if s == 0:
            assert np.array_equal(act, act0) and np.array_equal(lam, lam0)
            continue
        assert np.array_equal(a[: N - s], a0[s:]) and np.array_equal(lam[: N - s], lam0[s:N])
        tail = a0[-1] if s < N else np.zeros(M.NU)
        assert np.all(a[N - s :] == tail) and np.all(lam[N - s : N] == 0.0)
        assert np.array_equal(lam[N:], lam0[N:])  # energy and reserve multipliers kept
