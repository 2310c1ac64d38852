"""Supervisor: same-period fallback, shadow re-arm, bumpless hand-over, safe commands, reserve."""

import numpy as np
import pytest
from conftest import ideal_supply

from energympc.control.pid import CascadedPID
from energympc.control.reference import SetPoint
from energympc.simulation import simulate
from energympc.supervisor import FALLBACK, LANDED, NMPC, Supervisor, SupervisorConfig
from energympc.vehicle.model import ISOC, NX, hover_trim, param_vector
from energympc.vehicle.parameters import load_constraints, load_params

P = ideal_supply()  # not the battery under test here (conftest.ideal_supply)
C = load_constraints()
LO, HI = np.array(C.u_lower), np.array(C.u_upper)
HOVER = SetPoint((0.0, 0.0, -1.0))


class Clock:
    """Deterministic clock: only the primary's scripted solve time advances it."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


class ScriptedNMPC:
    """Test double of the NMPC with its info fields: PID command, a plan converging from the
    state onto the reference, and scripted solve times / statuses / commands per step."""

    name = "nmpc-double"

    def __init__(self, clock, solve_ms=1.0, script=None, N=25, h=0.08):
        self.pid = CascadedPID(P, delay_s=0.0)
        self.clock, self.solve_ms, self.script = clock, solve_ms, script or {}
        self.N, self.h, self.k = N, h, 0
        self.calls = []

    def reset(self, x0, t0=0.0):
        self.pid.reset(x0, t0)
        self.k = 0

    def step(self, t, x, reference):
        u, _ = self.pid.step(t, x, reference)
        tt = t + self.h * np.arange(self.N + 1)
        a = np.exp(-(tt - t) / 0.3)[:, None]
        plan = np.zeros((self.N + 1, NX))
        plan[:, :13] = a * x[:13] + (1 - a) * reference.states(tt)
        plan[:, 9:13] /= np.linalg.norm(plan[:, 9:13], axis=1, keepdims=True)
        plan[:, ISOC] = x[ISOC] - 0.2 * (tt - t)
        info = {"status": "ok", "ok": True, "iterations": 1, "cost": 1.0,
                "predicted_x": plan, "predicted_t": tt}  # fmt: skip
        ms = self.solve_ms
        act = self.script.get(self.k, {})
        ms = act.get("solve_ms", ms)
        if "u" in act:
            u = np.asarray(act["u"], float)
        if "status" in act:
            info.update(status=act["status"], ok=False)
        info["solve_ms"] = ms
        self.clock.now += ms * 1e-3
        self.calls.append((self.k, t))
        self.k += 1
        return u, info


def supervised(script=None, cfg=None, params=P, **kw):
    # step k of the script = control step k (no untimed pre-flight solve shifting the count)
    cfg = cfg or SupervisorConfig(preflight_init=False)
    cfg.preflight_init = False
    clock = Clock()
    nmpc = ScriptedNMPC(clock, script=script, **kw)
    sup = Supervisor(nmpc, CascadedPID(params), params, C, cfg, clock=clock)
    return sup, nmpc


def modes(res):
    return list(res.controls["mode"])


def test_late_solve_is_replaced_in_the_same_period_and_rearms_after_n_healthy_solves():
    cfg = SupervisorConfig(rearm_after=7)
    sup, _ = supervised({20: {"solve_ms": 25.0}}, cfg)
    res = simulate(sup, HOVER, 1.2, P)
    m = modes(res)
    assert m[:20] == [NMPC] * 20
    assert m[20] == FALLBACK  # the late command is never released
    assert m[20:27] == [FALLBACK] * 7 and m[27] == NMPC  # 7 healthy, consistent shadow solves
    ev = sup.events(1.2)
    assert len(ev) == 1 and ev[0]["reason"] == "deadline_miss"
    assert ev[0]["t_s"] == pytest.approx(0.4) and ev[0]["duration_s"] == pytest.approx(0.14)
    assert sup.deadline_misses == 1
    # released at the deadline (plus the fallback's own time), never after the period
    lat = res.controls["latency_s"].to_numpy()
    assert lat[20] == pytest.approx(cfg.deadline_ms * 1e-3, abs=1e-9)
    assert np.all(lat <= cfg.control_period_s + 1e-12)


def test_hand_over_is_bumpless():
    sup, _ = supervised({30: {"status": "diverged"}})
    res = simulate(sup, HOVER, 1.0, P)
    cmd = res.controls[["cmd_dR", "cmd_dP", "cmd_dF", "cmd_dFdiff"]].to_numpy()
    jump = np.abs(cmd[30] - cmd[29])
    typical = np.max(np.abs(np.diff(cmd[20:29], axis=0)), axis=0)
    assert np.all(jump <= typical + 0.02)
    assert sup.events()[0]["reason"] == "solver:diverged"


@pytest.mark.parametrize(
    "bad, reason",
    [([np.nan, 0, 0.5, 0], "nonfinite_command"), ([3.0, -4.0, 1.7, 0.0], "bound_violation")],
)
def test_commands_are_always_finite_and_within_bounds(bad, reason):
    sup, _ = supervised({k: {"u": bad} for k in range(10, 40)})
    res = simulate(sup, HOVER, 1.0, P)
    cmd = res.controls[["cmd_dR", "cmd_dP", "cmd_dF", "cmd_dFdiff"]].to_numpy()
    assert np.all(np.isfinite(cmd)) and np.all(cmd >= LO) and np.all(cmd <= HI)
    assert not res.controls["sanitised"].any()  # the supervisor, not the simulator, kept it safe
    assert sup.events()[0]["reason"] == reason
    assert res.metrics["max_position_error_m"] < 0.1


def test_rearm_needs_consecutive_healthy_solves():
    # failures every 4th step from 10 to 40: the counter restarts, no re-arm until they stop
    script = {k: {"status": "max_iter"} for k in range(10, 41, 4)}
    sup, _ = supervised(script, SupervisorConfig(rearm_after=5))
    res = simulate(sup, HOVER, 1.2, P)
    m = modes(res)
    assert all(x == FALLBACK for x in m[10:43])
    assert m[43] == NMPC
    assert len(sup.events()) == 1


def test_state_estimate_jump_triggers_fallback():
    k_jump = 25

    def measure(t, x):
        x = x.copy()
        if abs(t - k_jump * 0.02) < 1e-9:
            x[6] += 0.3  # a 0.3 m glitch of the position estimate
        return x

    sup, _ = supervised()
    res = simulate(sup, HOVER, 0.8, P, measure=measure)
    assert modes(res)[k_jump] == FALLBACK and modes(res)[k_jump - 1] == NMPC
    assert sup.events()[0]["reason"].startswith("state_jump")


def test_battery_reserve_switches_to_hold_and_land():
    params = P.replace(**{"battery.initial_soc_pct": 31.0})
    cfg = SupervisorConfig(battery_reserve_pct=30.0, land_hold_s=0.5, land_descent_mps=0.5)
    sup, _ = supervised(cfg=cfg, params=params)
    res = simulate(sup, HOVER, 7.0, params)
    notes = sup.notes()
    assert notes and notes[0]["event"] == "battery_reserve_hold_and_land"
    # the double's plan drops 0.2 %/s: 2 s ahead it crosses 30 % when SOC < 30.4 %
    soc_at = res.df["soc_pct"].to_numpy()[int(round(notes[0]["t_s"] * 200))]
    assert soc_at == pytest.approx(30.4, abs=0.05)
    assert res.df["ground_contact"].iloc[-1]  # landed ...
    assert modes(res)[-1] == LANDED  # ... and idled the motors
    assert res.df["dF"].iloc[-1] == pytest.approx(LO[2])
    assert res.metrics["max_ground_impact_mps"] < 0.2  # a landing, not a fall
    assert res.metrics["soc_final_pct"] > 29.0


def test_pid_alone_holds_hover_at_trim():
    # sanity of the fallback the supervisor relies on (and of the trim it idles from)
    u = hover_trim(param_vector(P))
    pid = CascadedPID(P)
    res = simulate(pid, HOVER, 1.0, P)
    assert res.metrics["max_position_error_m"] < 1e-3
    assert res.df[["dR", "dP", "dF", "dFdiff"]].iloc[-1].to_numpy() == pytest.approx(u, abs=1e-3)


def test_preflight_initialisation_is_one_untimed_solve_before_the_first_period():
    clock = Clock()
    # the first call (cold) is slow; with pre-flight initialisation it is not a control period
    nmpc = ScriptedNMPC(clock, script={0: {"solve_ms": 120.0}})
    sup = Supervisor(nmpc, CascadedPID(P), P, C, SupervisorConfig(), clock=clock)
    res = simulate(sup, HOVER, 0.2, P)
    assert modes(res) == [NMPC] * 10 and sup.deadline_misses == 0
    assert [k for k, _ in nmpc.calls[:2]] == [0, 1] and nmpc.calls[0][1] == nmpc.calls[1][1]
    # without it, the same cold solve is a deadline miss handled by the PID
    clock2 = Clock()
    nmpc2 = ScriptedNMPC(clock2, script={0: {"solve_ms": 120.0}})
    cfg = SupervisorConfig(preflight_init=False)
    sup2 = Supervisor(nmpc2, CascadedPID(P), P, C, cfg, clock=clock2)
    res2 = simulate(sup2, HOVER, 0.2, P)
    assert modes(res2)[0] == FALLBACK and sup2.deadline_misses == 1


def test_offset_free_integrator_removes_the_steady_offset_of_wind_and_mass_errors():
    from energympc.simulation import Wind
    from energympc.supervisor.build import build_nmpc, build_supervised
    from energympc.vehicle.mismatch import Mismatch

    nmpc = build_nmpc(P, C)
    plant = Mismatch.scaled(mass=1.2).apply(P)  # 20 % heavier than the NMPC's model
    final = {}
    for k in (0.0, 1.0):
        cfg = SupervisorConfig(integral_gain_per_s=k)
        sup = build_supervised(P, C, nmpc, config=cfg, clock=Clock())
        res = simulate(sup, HOVER, 6.0, P, plant_params=plant, wind=Wind(4.0, 90.0, 0.0))
        final[k] = res.metrics["final_position_error_m"]
        offset = res.steps[-1]["ref_offset_m"]
    assert final[0.0] > 0.08  # the NMPC alone sags and drifts downwind
    assert final[1.0] < 0.02
    assert offset[2] < -0.03 and offset[1] > 0.02  # reference raised and moved upwind


def test_reserve_landing_with_the_real_nmpc_releases_its_terminal_soc_constraint():
    from energympc.supervisor.build import build_nmpc, build_supervised

    params = P.replace(**{"battery.initial_soc_pct": 31.0})
    nmpc = build_nmpc(P, C, soc_reserve_pct=30.0)
    sup = build_supervised(params, C, nmpc, config=SupervisorConfig(battery_reserve_pct=30.0),
                           clock=Clock())  # fmt: skip
    res = simulate(sup, HOVER, 10.0, params)
    assert sup.notes()[0]["event"] == "battery_reserve_hold_and_land"
    assert nmpc.cfg.soc_reserve_pct == -np.inf  # released for the landing ...
    assert modes(res)[-1] == LANDED and res.df["ground_contact"].iloc[-1]
    assert res.metrics["max_tilt_deg"] < 5 and res.metrics["peak_current_a"] < 20  # no fight
    assert not sup.events() or all(e["mode"] != FALLBACK for e in sup.events())
    sup.reset(res.df.iloc[0, 1 : 1 + NX].to_numpy())
    assert nmpc.cfg.soc_reserve_pct == 30.0  # ... and restored for the next run


def test_low_voltage_switches_to_hold_and_land_and_names_the_limit():
    """From 7 % SOC the loaded cell voltage at hover sags towards the cut-off (steep OCV near
    empty, RC voltages building up): the trigger fires while the landing is still possible (the
    prediction includes hovering to the end of a landing) and the pack never reaches 3.3 V."""
    params = load_params().replace(**{"battery.initial_soc_pct": 7.0})  # the real pack
    cfg = SupervisorConfig(land_hold_s=0.5, land_descent_mps=0.5)
    sup, _ = supervised(cfg=cfg, params=params)
    assert sup.v_min_cell_v == pytest.approx(3.3 + 0.05)  # pack cut-off + default margin
    res = simulate(sup, HOVER, 9.0, params)
    notes = [n for n in sup.notes() if n["event"] == "low_voltage_hold_and_land"]
    assert len(notes) == 1 and notes[0]["limit"] == "v_min_cell"
    assert notes[0]["v_cell_predicted_v"] < 3.35
    assert notes[0]["t_s"] > 0.5  # it flew a while: the sag is what triggered it
    v_cell = res.df["voltage_v"].to_numpy() / params.battery["cells"]
    k = int(round(notes[0]["t_s"] * 200))
    assert v_cell[k] > 3.3  # it fired before the measured voltage reached the cut-off
    assert modes(res)[-1] == LANDED and res.df["ground_contact"].iloc[-1]
    assert res.metrics["max_ground_impact_mps"] < 0.2
    assert res.metrics["min_cell_voltage_v"] > 3.3  # never browned out


def test_voltage_trigger_does_not_fire_at_a_healthy_soc_and_can_be_disabled():
    params = load_params().replace(**{"battery.initial_soc_pct": 30.0})  # the real pack
    sup, _ = supervised(params=params)
    res = simulate(sup, SetPoint((1.0, 0.0, -1.0)), 4.0, params)
    assert not sup.notes() and modes(res)[-1] == NMPC
    assert res.metrics["min_cell_voltage_v"] > 3.4
    low = load_params().replace(**{"battery.initial_soc_pct": 6.5})
    off, _ = supervised(cfg=SupervisorConfig(v_min_cell_v=-np.inf), params=low)
    simulate(off, HOVER, 3.0, low)
    assert not off.notes()
