"""Input-delay compensation: the prediction is the plant's own future under the inputs sent."""

import numpy as np
import pytest
from conftest import ideal_supply

from energympc.control.delay import DelayCompensated, DelayCompensator, InputHistory
from energympc.control.reference import SetPoint
from energympc.simulation import initial_state, simulate
from energympc.vehicle import quaternion as quat
from energympc.vehicle.model import NX, hover_trim, param_vector

P = ideal_supply()  # not the battery under test here (conftest.ideal_supply)
TRIM = hover_trim(param_vector(P))


class OpenLoop:
    """Sends a fixed pseudo-random sequence around the trim (excites every axis)."""

    name = "open-loop"

    def __init__(self, seed=3):
        self.rng = np.random.default_rng(seed)
        self.sent = []

    def reset(self, x0, t0=0.0):
        self.sent = []

    def step(self, t, x, reference):
        u = TRIM + np.array([0.3, -0.3, 0.08, 0.2]) * self.rng.uniform(-1, 1, 4)
        self.sent.append((t, x.copy(), u))
        return u, {"status": "ok"}


def test_prediction_matches_the_plant_over_the_delay():
    # delay = 6 plant steps so that t + d falls on the logged grid; no wind, nominal plant
    d = 0.03
    ctl = OpenLoop()
    x0 = initial_state(P, (0, 0, -2), quat.from_euler(0.1, -0.2, 0.3))
    res = simulate(ctl, SetPoint((0, 0, -2)), 0.6, P, x0=x0, delay_s=d)
    comp = DelayCompensator(P, delay_s=d)
    comp.reset(TRIM)
    x_log = res.df.iloc[:, 1 : 1 + NX].to_numpy()
    worst = 0.0
    for t, x, u in ctl.sent[:-3]:
        _, x_hat = comp.predict(t, x)
        comp.record(t, u)
        k = int(round((t + d) * 200))
        worst = max(worst, float(np.max(np.abs(x_hat - x_log[k]))))
    assert worst < 1e-6  # the same RK4 model, split at the same switching instants
    # and without compensation the gap is large: the delay matters at this excitation
    t, x, _ = ctl.sent[10]
    assert np.max(np.abs(x - x_log[int(round((t + d) * 200))])) > 1e-3


def test_history_orders_late_commands_and_answers_the_input_in_force():
    h = InputHistory(np.zeros(4))
    h.add(0.05, np.ones(4))
    h.add(0.04, 2 * np.ones(4))  # released late: cannot overtake the earlier command
    assert np.all(h.input_at(0.049) == 0)
    assert np.all(h.input_at(0.05) == 2)
    assert h.switch_times(0.0, 0.1) == [0.05, 0.05]


def test_zero_delay_wrapper_is_transparent():
    class Echo:
        name = "echo"

        def reset(self, x0, t0=0.0):
            pass

        def step(self, t, x, reference):
            return np.r_[x[6:9], t], {"status": "ok"}

    x = initial_state(P)
    wrapped = DelayCompensated(Echo(), P, delay_s=0.0)
    wrapped.reset(x)
    u, info = wrapped.step(0.3, x, SetPoint())
    assert u == pytest.approx(np.r_[x[6:9], 0.3])
    assert info["delay_compensation_s"] == 0.0


def test_compensated_nmpc_is_the_delay_free_loop_shifted_by_the_delay():
    # With an exact model the compensated loop acts at t + d on x(t + d): from time d on it
    # flies exactly the delay-free closed loop started at x(d) (the first d is dead time).
    from energympc.supervisor.build import build_nmpc
    from energympc.vehicle.parameters import load_constraints

    c = load_constraints()
    nmpc = build_nmpc(P, c)
    d = 0.03  # 6 plant steps
    x0 = initial_state(P, (0, 0, -1), quat.from_euler(0.0, np.radians(-30), 0.0))
    ref = SetPoint((0.0, 0.0, -1.0))
    comp = DelayCompensated(nmpc, P, d, (c.u_lower, c.u_upper))
    rc = simulate(comp, ref, 1.0, P, x0=x0, delay_s=d)
    xc = rc.df.iloc[:, 1 : 1 + NX].to_numpy()
    r0 = simulate(nmpc, ref, 1.0 - d, P, x0=xc[6], delay_s=0.0)
    x0_loop = r0.df.iloc[:, 1 : 1 + NX].to_numpy()
    assert np.max(np.abs(xc[6:] - x0_loop)) < 1e-6
    # the uncompensated loop on the same delayed plant is a different trajectory
    ru = simulate(nmpc, ref, 1.0, P, x0=x0, delay_s=d)
    assert np.max(np.abs(ru.df.iloc[6:, 1 : 1 + NX].to_numpy() - x0_loop)) > 1e-2
