"""The battery check's decisions in C (ems_battery.c through energympc.solvers.battery_c) on
hand-computed cases: the trigger and hover drain of the configuration, the SOC one horizon ahead,
the lowest finite cell voltage, which limit starts hold-and-land (reserve crossing, voltage
crossing, no plan, non-finite entries), and the fallback's throttle held to the model's cap late
in a discharge."""

from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest

from energympc.solvers import battery_c
from energympc.supervisor import SupervisorConfig
from energympc.supervisor.checks import BatteryCheck
from energympc.vehicle import model as M
from energympc.vehicle.ageing import aged_params
from energympc.vehicle.parameters import load_constraints, load_params

NAN, INF = math.nan, math.inf


class Battery:
    """An ems_battery of 4 cells, 2 Ah, 18 A hover (0.25 %/s), cut-off 3.3 V + 0.05 V."""

    def __init__(self, v_min=None, reserve=None, p=None):
        self.lib = battery_c.functions()
        self.mem, self.ptr = battery_c.new()
        self.p = np.zeros(M.NP) if p is None else np.ascontiguousarray(p, float)
        self.lib.ems_battery_init(self.ptr, self.p.ctypes.data, 4, 2.0, 18.0, 3.3, 0.05,
                                  v_min is not None, v_min or 0.0, reserve is not None,
                                  reserve or 0.0)  # fmt: skip
        self.out = (ctypes.c_double * 2)(-1.0, -1.0)

    def soc(self, now, plan=NAN, has_times=True, horizon=2.0):
        return self.lib.ems_battery_soc_pct(self.ptr, now, plan, has_times, horizon)

    def cell_v(self, v):
        v = np.ascontiguousarray(v, float)
        return self.lib.ems_battery_cell_voltage_v(self.ptr, v.ctypes.data, v.size)

    def limits(self, now, plan=NAN, v_cell=NAN, landing=False, has_times=True, horizon=2.0):
        code = self.lib.ems_battery_limits(self.ptr, landing, now, plan, has_times, horizon,
                                           v_cell, ctypes.addressof(self.out))  # fmt: skip
        return code, self.out[0], self.out[1]


def test_trigger_and_hover_drain_of_the_configuration():
    b = Battery()
    assert b.lib.ems_battery_binding_v_min_cell_v(b.ptr) == 3.3 + 0.05  # cut-off + margin
    assert b.lib.ems_battery_binding_hover_soc_rate(b.ptr) == 100.0 * 18.0 / (3600.0 * 2.0)
    assert b.lib.ems_battery_binding_hover_soc_rate(b.ptr) == 0.25
    assert Battery(v_min=3.5).lib.ems_battery_binding_v_min_cell_v(Battery(v_min=3.5).ptr) == 3.5
    off = Battery(v_min=-INF)
    assert off.lib.ems_battery_binding_v_min_cell_v(off.ptr) == -INF


def test_soc_one_horizon_ahead_is_the_lower_of_the_plan_and_hovering():
    b = Battery()
    assert b.soc(60.0, 50.0, True, 2.0) == 50.0  # the plan drains more than hovering: 59.5
    assert b.soc(60.0, 59.9, True, 2.0) == 59.5  # a plan that claims (almost) no drain
    assert b.soc(60.0, 59.9, True, 0.8) == 60.0 - 0.25 * 0.8
    for broken in (NAN, INF, -INF):  # no plan, or a non-finite last SOC: the SOC now
        assert b.soc(60.0, broken, True, 2.0) == 59.5
        assert b.soc(60.0, broken, True, 0.0) == 60.0
    assert b.soc(60.0, 59.9, False, 123.0) == 59.5  # no plan times: 2 s, the horizon unread


def test_lowest_cell_voltage_ignores_non_finite_entries():
    b = Battery()
    assert b.cell_v([15.2, 14.0, 14.8]) == 14.0 / 4
    assert b.cell_v([NAN, 15.2, -INF, 14.4, INF, NAN]) == 14.4 / 4
    assert b.cell_v([13.6]) == 3.4
    assert b.cell_v([NAN, INF, -INF]) == INF  # nothing to predict from
    assert b.cell_v(np.zeros(0)) == INF


def test_reserve_crossing_starts_hold_and_land_with_the_predicted_soc():
    b = Battery(reserve=30.0)
    # hovering 2 s from 30.4 %: 29.9 % < 30 %
    code, soc, _ = b.limits(30.4, plan=30.2)
    assert code == battery_c.SOC_RESERVE and soc == 30.4 - 0.25 * 2.0
    code, soc, _ = b.limits(31.0, plan=29.0)  # the plan's last node crosses it
    assert code == battery_c.SOC_RESERVE and soc == 29.0
    # exactly at the reserve is not below it; the voltage is read next (not known: asked for)
    assert b.limits(30.5, plan=30.5)[0] == battery_c.NEEDS_VOLTAGE
    assert b.limits(30.5, plan=30.5, v_cell=3.9)[0] == battery_c.NONE
    # no plan: the SOC now, hovering 2 s
    assert b.limits(30.4, has_times=False, horizon=0.0)[:2] == (battery_c.SOC_RESERVE, 29.9)
    # a landing runs: nothing is decided
    assert b.limits(10.0, plan=5.0, v_cell=2.0, landing=True)[0] == battery_c.NONE
    # the reserve wins when both cross (the voltage is not needed)
    assert b.limits(20.0, plan=19.0)[:2] == (battery_c.SOC_RESERVE, 19.0)


def test_voltage_crossing_starts_hold_and_land_with_the_soc_now():
    b = Battery()  # no reserve: the SOC is not looked at
    assert b.limits(8.0, plan=1.0)[0] == battery_c.NEEDS_VOLTAGE
    code, soc, v = b.limits(8.0, plan=NAN, v_cell=3.34)
    assert code == battery_c.V_MIN_CELL and soc == 8.0 and v == 3.34
    assert b.limits(8.0, v_cell=3.3 + 0.05)[0] == battery_c.NONE  # at the trigger: "<"
    assert b.limits(8.0, v_cell=INF)[0] == battery_c.NONE  # nothing predicted: no trigger
    v_cell = b.cell_v([NAN, 13.2, INF])  # non-finite entries ignored: 3.3 V a cell
    assert b.limits(8.0, v_cell=v_cell)[:3] == (battery_c.V_MIN_CELL, 8.0, 3.3)
    # the trigger off (-inf): never asks for the voltage
    off = Battery(v_min=-INF, reserve=30.0)
    assert off.limits(40.0, plan=35.0)[0] == battery_c.NONE
    assert off.limits(30.1)[:2] == (battery_c.SOC_RESERVE, 29.6)


def test_one_call_check_takes_the_lowest_finite_voltage_of_the_plan():
    b = Battery(reserve=30.0)
    out = (ctypes.c_double * 3)(-1.0, -1.0, -1.0)

    def check(now, plan, v, landing=False):
        v = np.ascontiguousarray(v, float)
        code = b.lib.ems_battery_check(b.ptr, landing, now, plan, True, 2.0, v.ctypes.data,
                                       v.size, ctypes.addressof(out))  # fmt: skip
        return code, out[0], out[1], out[2]

    # a plan node's non-finite voltage is left out: 13.2 V, 3.3 V a cell, below 3.35 V
    assert check(50.0, 49.0, [15.0, 14.6, NAN, 13.2, INF]) == (battery_c.V_MIN_CELL, 50.0, 3.3,
                                                               3.3)  # fmt: skip
    code, _, _, v_cell = check(50.0, 49.0, [15.0, 14.6, 14.0])
    assert code == battery_c.NONE and v_cell == 3.5  # the lowest, decided on: above
    assert check(30.2, 30.1, [15.0, 13.0])[:2] == (battery_c.SOC_RESERVE, 29.7)  # SOC first
    assert check(50.0, NAN, [NAN, NAN])[0::3] == (battery_c.NONE, INF)  # nothing predicted
    assert check(20.0, 10.0, [12.0], landing=True)[0] == battery_c.NONE  # a landing runs


@pytest.fixture(scope="module")
def late():
    """An end-of-life pack's supervisor battery check, the lowest throttle of the constraints."""
    P = aged_params(load_params())
    lo = np.asarray(load_constraints().u_lower, float)
    u_trim = np.clip(M.hover_trim(M.param_vector(P)), lo, np.asarray(load_constraints().u_upper))
    return BatteryCheck(P, SupervisorConfig(), u_trim, M.param_vector(P), lo[M.IDF]), P, lo


def test_fallback_throttle_held_to_the_models_cap_late_in_a_discharge(late):
    b, P, lo = late
    pv, mod, cells = M.param_vector(P), M.get_model(), P.battery["cells"]
    full = np.array([0.05, -0.02, 1.0, 0.1])
    caps = []
    for soc in (40.0, 25.0, 15.0, 10.0):
        x = np.zeros(M.NX)
        x[M.IQ.start], x[M.ISOC], x[M.IRC] = 1.0, soc, 0.02
        held = b.within_limits(x, full, 3.355, 60.0)
        cap = float(mod.throttle_cap(x, full[M.IDFDIFF], pv, 3.355, 60.0)[0])
        assert held[M.IDF] == cap < 1.0  # the model's cap, bit for bit
        assert np.array_equal(held[[0, 1, 3]], full[[0, 1, 3]])
        assert float(mod.voltage(x, held, pv)) / cells == pytest.approx(3.355, abs=1e-6)
        caps.append(cap)
    assert all(a > b for a, b in zip(caps, caps[1:], strict=False))  # the cap falls
    x = np.zeros(M.NX)
    x[M.IQ.start], x[M.ISOC] = 1.0, 2.0  # below the limit at idle: the lowest throttle
    assert float(mod.throttle_cap(x, 0.1, pv, 3.355, 60.0)[0]) < lo[M.IDF]
    assert b.within_limits(x, full, 3.355, 60.0)[M.IDF] == lo[M.IDF]
    # a current limit alone (the voltage's off: -1e3 V)
    x[M.ISOC] = 25.0
    cap = float(mod.throttle_cap(x, 0.1, pv, -1e3, 20.0)[0])
    assert b.within_limits(x, full, -INF, 20.0)[M.IDF] == cap


def test_fallback_throttle_untouched_without_limits_or_finite_numbers(late):
    b, _, _ = late
    x = np.zeros(M.NX)
    x[M.IQ.start], x[M.ISOC] = 1.0, 25.0
    full, light = np.array([0.0, 0.0, 1.0, 0.0]), np.array([0.1, 0.0, 0.4, 0.0])
    assert b.within_limits(x, full, -INF, INF) is full  # no limit
    assert np.array_equal(b.within_limits(x, light, 3.355, 60.0), light)  # below the cap
    bad = full.copy()
    bad[0] = NAN
    assert b.within_limits(x, bad, 3.355, 60.0) is bad  # the supervisor holds the last one
    xb = x.copy()
    xb[M.IP.start] = INF
    assert b.within_limits(xb, full, 3.355, 60.0) is full
    assert b.within_limits(x, full[:3], 3.355, 60.0).shape == (3,)  # not a command: as it is


def test_plan_numbers_decide_as_the_general_path():
    """StepKernels.plan's one call (ems_battery_check on the post call's voltages) and
    BatteryCheck.limit on the general path's voltages start the same landings, with the same
    numbers, on seeded random plans around the reserve and the trigger (the general path's
    voltages computed only when the decision needs them)."""
    from energympc.control.delay import DelayCompensator
    from energympc.supervisor.kernels import StepKernels

    P = load_params()
    pv, C = M.param_vector(P), load_constraints()
    lo, hi = np.asarray(C.u_lower, float), np.asarray(C.u_upper, float)
    trim = np.clip(M.hover_trim(pv), lo, hi)
    cfg = SupervisorConfig(battery_reserve_pct=30.0, v_min_cell_v=3.75)
    b = BatteryCheck(P, cfg, trim, pv, lo[M.IDF])
    comp = DelayCompensator(P)
    comp.reset(trim)
    k = StepKernels(cfg, comp, b, lo, hi)
    rng = np.random.default_rng(5)
    seen, asked = set(), []
    for i in range(40):
        x = np.zeros(M.NX)
        x[M.IQ.start], x[M.IP.stop - 1] = 1.0, -2.0
        x[M.ISOC] = rng.uniform(29.0, 60.0)
        px = np.tile(x, (26, 1))
        px[:, M.ISOC] = np.linspace(x[M.ISOC], x[M.ISOC] - rng.uniform(0.0, 2.0), 26)
        pu = np.tile(trim, (25, 1))
        pu[:, M.IDF] = rng.uniform(0.3, 1.0)
        if i % 5 == 0:
            px[3, M.ISOC + 1] = np.nan  # a non-finite plan node: its voltage left out
        info = {"predicted_x": px, "predicted_t": 0.08 * np.arange(26), "predicted_u": pu}
        landing = i % 7 == 0
        nums = k.plan(x, info, trim, trim, landing)

        def v_cell(x=x, info=info):
            asked.append(1)
            return b.cell_voltage_v(x, info, trim)

        ref = b.limit(landing, x, info, v_cell)
        assert nums.limit == ref[0]
        if ref[0] != battery_c.NONE:
            assert nums.soc_predicted_pct == ref[1]
        if ref[0] == battery_c.V_MIN_CELL:
            assert nums.v_cell_min_v == pytest.approx(ref[2], abs=1e-10)  # (other compiled code)
        seen.add(ref[0])
    assert seen == {battery_c.NONE, battery_c.SOC_RESERVE, battery_c.V_MIN_CELL}
    assert 0 < len(asked) < 40  # not asked during a landing or after a reserve crossing
