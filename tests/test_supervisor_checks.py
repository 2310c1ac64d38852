"""The supervisor's checks alone, on crafted estimates, infos and plans (no controller): estimate
jumps and dead reckoning, the primary step's faults, plan consistency, battery predictions."""

import math

import numpy as np
import pytest

from energympc.supervisor import SupervisorConfig
from energympc.supervisor.checks import BatteryCheck, EstimateCheck, PlanCheck, PrimaryCheck
from energympc.vehicle import quaternion as quat
from energympc.vehicle.model import ISOC, NX, get_model, hover_trim, param_vector
from energympc.vehicle.parameters import load_constraints, load_params

CFG = SupervisorConfig()
C = load_constraints()
LO, HI = np.asarray(C.u_lower, float), np.asarray(C.u_upper, float)


def state(p=(0.0, 0.0, -1.0), v=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0), soc=80.0):
    x = np.zeros(NX)
    x[0:3], x[6:9], x[9:13], x[ISOC] = v, p, quat.from_euler(*rpy), soc
    return x


def constant_velocity(t0, x0, t1):
    """Stand-in for the model's prediction: straight flight at the estimate's velocity."""
    x = x0.copy()
    x[6:9] += x0[0:3] * (t1 - t0)
    return x


# --------------------------------------------------------------------------------------------
def test_estimate_consistent_with_the_prediction_passes_and_jumps_are_faults():
    v = np.array([1.0, 0.0, 0.0])
    cases = [
        (state(p=(0.02, 0.0, -1.0), v=v), []),  # where the prediction says
        (state(p=(0.02 + 0.04, 0.0, -1.0), v=v), []),  # 4 cm off: within 5 cm
        (state(p=(0.02 + 0.3, 0.0, -1.0), v=v), ["state_jump"]),  # a 0.3 m glitch
        (state(p=(0.02, 0.0, -1.0), v=(2.5, 0.0, 0.0)), ["state_jump"]),  # 1.5 m/s off
        (state(p=(0.02, 0.0, -1.0), v=v, rpy=(math.radians(5), 0, 0)), []),
        (state(p=(0.02, 0.0, -1.0), v=v, rpy=(0, math.radians(10), 0)), ["state_jump"]),
    ]
    for x_meas, expected in cases:
        est = EstimateCheck(CFG, constant_velocity)
        est.reset(0.0, state(v=v))
        x, faults = est.check(0.02, x_meas)
        assert faults == expected
        assert x is not None and np.array_equal(x, x_meas)  # a finite estimate is flown as is


def test_non_finite_estimate_is_dead_reckoned_and_the_next_one_is_not_jump_checked():
    v = np.array([0.5, 0.0, 0.0])
    est = EstimateCheck(CFG, constant_velocity)
    est.reset(0.0, state(v=v))
    bad = np.full(NX, np.nan)
    x, faults = est.check(0.1, bad)
    assert faults == ["nonfinite_state"]
    assert x[6:9] == pytest.approx([0.05, 0.0, -1.0])  # propagated from the last finite one
    est.accept(0.1, x, faults)
    # the first finite estimate after the gap is accepted whatever it says (nothing to check
    # it against: the last finite estimate is older than one period) ...
    far = state(p=(3.0, 0.0, -1.0), v=v)
    assert est.check(0.12, far)[1] == []
    est.accept(0.12, far, [])
    # ... and the checks resume from it
    assert est.check(0.14, state(p=(3.01, 0.0, -1.0), v=v))[1] == []
    assert est.check(0.14, state(p=(3.5, 0.0, -1.0), v=v))[1] == ["state_jump"]


def test_without_any_finite_estimate_the_hover_state_is_assumed():
    est = EstimateCheck(CFG, constant_velocity)
    est.reset(0.0, np.full(NX, np.nan))
    x, faults = est.check(0.0, np.ones(3))  # wrong shape counts as non-finite
    assert faults == ["nonfinite_state"]
    assert x[9] == 1.0 and np.count_nonzero(x) == 1


# --------------------------------------------------------------------------------------------
def plan(n=26, h=0.08, z=-1.0, tilt_deg=0.0, t0=0.0):
    x = np.tile(state(p=(0.0, 0.0, z), rpy=(math.radians(tilt_deg), 0, 0)), (n, 1))
    return t0 + h * np.arange(n), x


@pytest.mark.parametrize(
    "u, info, elapsed_ms, expected",
    [
        ([0, 0, 0.5, 0], {"status": "ok"}, 1.0, []),
        ([0, 0, 0.5, 0], {"status": "ok"}, 16.5, ["deadline_miss"]),
        ([0, 0, 0.5, 0], {"status": "max_iter", "ok": False}, 1.0, ["solver:max_iter"]),
        ([0, 0, 0.5, 0], {"status": "ok", "ok": False}, 1.0, ["solver:ok"]),
        ([np.nan, 0, 0.5, 0], {}, 1.0, ["nonfinite_command"]),
        ([0, 0, 0.5], {}, 1.0, ["nonfinite_command"]),  # wrong length
        ([0, 0, 1.0 + 1e-7, 0], {}, 1.0, []),  # within the bound tolerance
        ([0, 0, 1.01, 0], {}, 1.0, ["bound_violation"]),
        ([0, 0, 0.5, 0], {"predicted_x": np.full((3, NX), np.nan)}, 1.0, ["nonfinite_plan"]),
        ([0, 0, 0.5, 0], {"predicted_x": plan(z=0.2)[1]}, 1.0, ["plan_out_of_envelope"]),
        ([0, 0, 0.5, 0], {"predicted_x": plan(tilt_deg=85)[1]}, 1.0, ["plan_out_of_envelope"]),
        ([0, 0, 0.5, 0], {"predicted_x": plan(tilt_deg=60)[1]}, 1.0, []),
        ([9, 9, 9, 9], {"status": "x"}, 99.0, ["deadline_miss", "solver:x", "bound_violation"]),
    ],
)
def test_primary_step_faults(u, info, elapsed_ms, expected):
    check = PrimaryCheck(CFG, LO, HI, C.z_max_m)
    assert CFG.deadline_ms == pytest.approx(16.0)
    assert check(u, info, elapsed_ms) == expected


def test_successive_plans_of_one_trajectory_are_consistent_and_a_jumped_one_is_not():
    def info(t0, shift=0.0):
        tt = t0 + 0.08 * np.arange(26)
        x = np.tile(state(), (26, 1))
        x[:, 6] = np.sin(tt) + shift  # the same trajectory sampled from t0
        return {"predicted_t": tt, "predicted_x": x}

    pc = PlanCheck(CFG.plan_consistency_m)
    assert pc.consistent({}) is True  # no plan: nothing to compare
    assert pc.consistent(info(0.0)) is False  # a first plan proves nothing
    pc.remember(info(0.0))
    assert pc.consistent(info(0.02))
    assert not pc.consistent(info(0.02, shift=0.2))  # 0.2 m off where they overlap
    assert not pc.consistent(info(5.0))  # no overlap
    bad = info(0.02)
    bad["predicted_x"][3, 7] = np.nan
    pc.remember(bad)  # a non-finite plan is not kept
    assert pc.prev[0][0] == 0.0
    pc.reset()
    assert pc.prev is None


# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def battery():
    params = load_params()
    pv = param_vector(params)
    u_trim = np.clip(hover_trim(pv), LO, HI)
    return BatteryCheck(params, CFG, u_trim, pv), params, u_trim, pv


def test_soc_prediction_is_the_lower_of_the_plan_and_hovering_a_horizon(battery):
    b, params, _, _ = battery
    # report eq. 20 at the hover current: a 2.2 Ah pack drains some 0.1..0.5 %/s hovering
    assert 0.1 < b.hover_soc_rate < 0.5
    x = state(soc=60.0)
    tt, px = plan(n=26, h=0.08)  # a 2 s plan
    px[:, ISOC] = np.linspace(60.0, 50.0, 26)  # an aggressive plan: 10 % in 2 s
    assert b.soc_pct(x, {"predicted_t": tt, "predicted_x": px}) == pytest.approx(50.0)
    px[:, ISOC] = 60.0  # a plan that claims no drain is not believed
    hover_2s = 60.0 - 2.0 * b.hover_soc_rate
    assert b.soc_pct(x, {"predicted_t": tt, "predicted_x": px}) == pytest.approx(hover_2s)
    px[-1, ISOC] = np.nan
    assert b.soc_pct(x, {"predicted_t": tt, "predicted_x": px}) == pytest.approx(hover_2s)
    assert b.soc_pct(x, {}) == pytest.approx(hover_2s)  # no plan: 2 s assumed


def test_cell_voltage_prediction_falls_with_soc_load_and_horizon(battery):
    b, params, u_trim, pv = battery
    assert b.v_min_cell_v == pytest.approx(params.battery["v_min_cell_v"] + 0.05)
    v = {soc: b.cell_voltage_v(state(soc=soc), {}, u_trim) for soc in (80.0, 40.0, 20.0, 7.0)}
    assert v[80.0] > v[40.0] > v[20.0] > v[7.0]  # the OCV falls, the sag grows
    x = state(soc=40.0)
    now = float(get_model().voltage(x, u_trim, pv)) / b.cells
    assert 3.0 < v[40.0] < now  # hovering to the end of a landing drains the pack further
    tt, px = plan(n=26, h=0.08)
    px[:, ISOC] = 40.0
    pu = np.tile(u_trim, (25, 1))
    v_plan = b.cell_voltage_v(x, {"predicted_t": tt, "predicted_x": px, "predicted_u": pu}, u_trim)
    assert v_plan < v[40.0]  # the landing starts a horizon later
    pu[5:10, 2] = HI[2]  # full throttle for 0.4 s of the plan: the loaded voltage sags
    v_peak = b.cell_voltage_v(x, {"predicted_t": tt, "predicted_x": px, "predicted_u": pu}, u_trim)
    assert v_peak < v_plan - 0.05
    assert b.cell_voltage_v(np.full(NX, np.nan), {}, u_trim) == math.inf  # nothing to predict


def test_landing_voltage_prediction_converges_at_every_soc_and_landing_length(battery):
    """The landing prediction (RK4 steps of <= 20 s, the commands re-trimmed at every stage)
    against the same ODE in 128 steps: within 10 mV of the pack over landings of 2 to 160 s,
    down to SOC 3 % and with charged RC branches (trimming once a step was 0.5 V off there)."""
    import casadi as ca

    from energympc.supervisor.checks import _landing_parts, landing_voltage_function
    from energympc.vehicle.model import NP, rk4

    b, _, u_trim, pv = battery
    rates, trimmed = _landing_parts()
    x, p, T = ca.SX.sym("x", NX), ca.SX.sym("p", NP), ca.SX.sym("T")
    us, de = u_trim[:2], b.d_eff_hover
    fine = rk4(lambda xs, _u, ps, _w: rates(xs, ps, us, de), x, None, p, None, T, 128)
    fine = ca.Function("landing_fine", [x, p, T], [trimmed(fine, p, de)])
    f = landing_voltage_function()
    worst = 0.0
    for soc in (100.0, 60.0, 20.0, 8.0, 3.0):
        for v_rc in (0.0, 0.4):
            xs = state(p=(0.0, 0.0, -3.0), soc=soc)
            xs[14:] = v_rc / (NX - 14)
            v0 = float(trimmed(xs, pv, de))  # hovering now
            for t_land in (2.0, 8.0, 20.0, 40.0, 41.0, 80.0, 160.0):
                v = float(f(xs, pv, us, de, t_land))
                worst = max(worst, abs(v - float(fine(xs, pv, t_land))))
                if v_rc == 0.0:  # from rest: the RC branches charge, the SOC falls
                    assert v < v0
    assert worst < 0.010
