"""Cascaded PID: the issue-2 targets (hover 1 cm / 10 s, 5 m/s wind 0.3 m, 2 m relocation settles
within 5 cm), robustness to the report's model mismatch, the actuator inversion against the model,
anti-windup and the bumpless hand-over used by the supervisor."""

import numpy as np
import pytest
from conftest import ideal_supply

from energympc.control.pid import CascadedPID, PIDGains
from energympc.control.reference import SetPoint
from energympc.simulation import Wind, initial_state, simulate
from energympc.vehicle import quaternion as quat
from energympc.vehicle.mismatch import Mismatch
from energympc.vehicle.model import get_model
from energympc.vehicle.parameters import load_constraints

P = ideal_supply()  # not the battery under test here (conftest.ideal_supply)
C = load_constraints()
HOVER = SetPoint((0.0, 0.0, -1.0))
LO, HI = np.array(C.u_lower), np.array(C.u_upper)


def pos_err(res):
    d = res.df
    return np.linalg.norm(
        d[["pn_m", "pe_m", "pd_m"]].to_numpy() - d[["ref_pn_m", "ref_pe_m", "ref_pd_m"]].to_numpy(),
        axis=1,
    )


def test_hover_within_1cm_for_10s_without_wind():
    res = simulate(CascadedPID(P), HOVER, 10.0, P)
    assert res.metrics["finite"] and not res.metrics["ground_contact"]
    assert pos_err(res).max() < 0.01
    # It is a true equilibrium of the closed loop, not a slow drift that stays inside 1 cm.
    assert res.metrics["final_attitude_error_deg"] < 0.1


@pytest.mark.parametrize("gust", [0.0, 1.0])
def test_hover_in_5mps_wind_from_45deg_within_30cm(gust):
    res = simulate(CascadedPID(P), HOVER, 10.0, P, wind=Wind(5.0, 45.0, gust_std_mps=gust), seed=3)
    err = pos_err(res)
    assert err.max() < 0.3
    # The integrators take the mean drag out: the last seconds are close to the reference.
    assert err[res.df["t_s"] > 7.0].mean() < 0.1


def test_relocation_2m_settles_within_5cm():
    res = simulate(CascadedPID(P), SetPoint((2.0, 0.0, -1.0)), 6.0, P, x0=initial_state(P))
    err = pos_err(res)
    t = res.df["t_s"].to_numpy()
    assert err[0] == pytest.approx(2.0)
    settle = res.metrics["settling_time_s"]
    assert np.isfinite(settle) and settle < 4.0
    assert err[t >= settle].max() <= 0.05
    # Little overshoot beyond the target along the relocation axis.
    assert res.df["pn_m"].max() < 2.1
    assert res.metrics["max_tilt_deg"] <= PIDGains().tilt_max_deg + 2.0


def test_pitch_recovery_and_yaw_turn():
    x0 = initial_state(P, q=quat.from_euler(0.0, np.radians(-30.0), 0.0))
    res = simulate(CascadedPID(P), HOVER, 4.0, P, x0=x0)
    assert res.metrics["final_attitude_error_deg"] < 1.0
    assert res.metrics["final_position_error_m"] < 0.05
    assert not res.metrics["ground_contact"]
    yaw = SetPoint((0.0, 0.0, -1.0), np.radians(90.0))
    res = simulate(CascadedPID(P), yaw, 4.0, P)
    assert res.metrics["final_attitude_error_deg"] < 1.0
    assert res.metrics["max_position_error_m"] < 0.05


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_survives_the_reports_model_mismatch(seed):
    """Mass +-20 %, inertia +-30 %, thrust / diff-torque / gimbal coefficients +-10 % (4.1.2)."""
    plant = Mismatch.random(np.random.default_rng(seed)).apply(P)
    res = simulate(CascadedPID(P), HOVER, 8.0, P, plant_params=plant, wind=Wind(5.0, 45.0, 1.0),
                   seed=seed)  # fmt: skip
    assert res.metrics["finite"] and not res.metrics["ground_contact"]
    assert pos_err(res).max() < 0.3
    assert res.metrics["final_position_error_m"] < 0.05
    res = simulate(CascadedPID(P), SetPoint((2.0, 0.0, -1.0)), 6.0, P, x0=initial_state(P),
                   plant_params=plant)  # fmt: skip
    assert res.metrics["final_position_error_m"] < 0.05


def test_extreme_mass_mismatch_thrust_integrator_compensates():
    plant = Mismatch.scaled(mass=1.2).apply(P)
    res = simulate(CascadedPID(P), HOVER, 8.0, P, plant_params=plant)
    assert res.metrics["final_position_error_m"] < 0.02
    # The steady throttle is the heavier vehicle's trim, found by the integrator.
    T_needed = 1.2 * P.mass_kg * P.gravity_mps2
    from energympc.vehicle.model import param_vector, throttle_for_thrust

    assert res.df["dF"].iloc[-1] == pytest.approx(throttle_for_thrust(T_needed, param_vector(P)),
                                                  abs=2e-3)  # fmt: skip


def test_actuator_inversion_matches_the_model_wrench():
    """invert_wrench is the exact inverse of the model's eq. 3-5, 7, 8, 12 inside the limits."""
    pid = CascadedPID(P)
    wrench = get_model().wrench_bench  # the PID inverts at the bench voltage here (ideal supply)
    rng = np.random.default_rng(0)
    for _ in range(20):
        T = rng.uniform(4.0, 16.0)
        # Inside the reach: the gimbal gives |M_xy| up to r_z T sin(6.7 deg) (eq. 12 at |d| = 1).
        m_xy = 0.6 * P.data["gimbal_to_com_m"] * T * np.sin(np.radians(6.7))
        M = rng.uniform(-1, 1, 3) * np.array([m_xy, m_xy, 0.07])
        u, T_mag, tz, cxcy = pid.invert_wrench(T, M)
        assert np.all(np.abs(u[[0, 1, 3]]) <= 1.0) and 0.0 <= u[2] <= 1.0
        F_b, M_b = (np.asarray(a).ravel() for a in wrench(u, pid.pv))
        np.testing.assert_allclose(M_b, M, atol=1e-9)
        assert -F_b[2] == pytest.approx(T, abs=1e-9)  # thrust along the body axis


def test_outputs_bounded_and_integrators_clamped_under_impossible_demand():
    pid = CascadedPID(P)
    far = SetPoint((500.0, -300.0, -200.0), np.radians(170.0))
    res = simulate(pid, far, 3.0, P)
    cmd = res.controls[[f"cmd_{n}" for n in ("dR", "dP", "dF", "dFdiff")]].to_numpy()
    assert np.all(cmd >= LO - 1e-12) and np.all(cmd <= HI + 1e-12)
    g = pid.gains
    assert np.all(np.abs(pid._s.i_v[:2]) <= g.i_max_xy_mps2 + 1e-12)
    assert abs(pid._s.i_v[2]) <= g.i_max_z_mps2 + 1e-12
    assert np.all(np.abs(pid._s.i_w) <= g.iw_max_radps2 + 1e-12)
    # Far from the reference (speed-limited) the position integrators do not wind up at all
    # (to rounding).
    np.testing.assert_allclose(pid._s.i_v, 0.0, atol=1e-9)
    assert res.metrics["max_tilt_deg"] <= g.tilt_max_deg + 5.0


def test_delay_predictor_damps_the_attitude_loop():
    """What the 28 ms predictor buys on a relocation: a better damped attitude loop (less
    attitude error, tilt limit respected) and earlier settling."""
    ref, x0 = SetPoint((2.0, 0.0, -1.0)), initial_state(P)
    on = simulate(CascadedPID(P), ref, 6.0, P, x0=x0).metrics
    off = simulate(CascadedPID(P, predict_delay=False), ref, 6.0, P, x0=x0).metrics
    assert on["attitude_rms_deg"] < 0.8 * off["attitude_rms_deg"]
    assert on["settling_time_s"] < off["settling_time_s"]
    assert on["max_tilt_deg"] <= PIDGains().tilt_max_deg + 1.0 < off["max_tilt_deg"]


class HandOver:
    """Runs ``first`` until ``t_switch``, then hands over to ``second`` (bumpless or by reset)."""

    name = "handover-test"

    def __init__(self, first, second, t_switch, bumpless):
        self.first, self.second, self.t_switch, self.bumpless = first, second, t_switch, bumpless
        self.u_last = None

    def reset(self, x0, t0=0.0):
        self.first.reset(x0, t0)
        self.switched = False

    def step(self, t, x, ref):
        if t < self.t_switch - 1e-9:
            u, info = self.first.step(t, x, ref)
        else:
            if not self.switched:
                if self.bumpless:
                    self.second.handover(self.u_last, x, t, ref)
                else:
                    self.second.reset(x, t)
                self.switched = True
            u, info = self.second.step(t, x, ref)
        self.u_last = np.asarray(u, float)
        return u, info


def test_bumpless_handover_keeps_the_thrust_and_the_altitude():
    """Under a +20 % mass error the first controller's integrator holds the trim; a hand-over
    takes it over (no throttle jump, no altitude sag), a plain reset does not."""
    plant = Mismatch.scaled(mass=1.2).apply(P)

    def run(bumpless):
        first = CascadedPID(P, gains=PIDGains(kp_xy=1.0, kv_xy=2.5))  # a different controller
        ctl = HandOver(first, CascadedPID(P), 3.0, bumpless)
        res = simulate(ctl, HOVER, 5.0, P, plant_params=plant)
        c = res.controls
        k = int(np.searchsorted(c["t_s"].to_numpy(), 3.0 - 1e-9))
        jump = np.abs(c.iloc[k][["cmd_dR", "cmd_dP", "cmd_dF", "cmd_dFdiff"]].to_numpy(float)
                      - c.iloc[k - 1][["cmd_dR", "cmd_dP", "cmd_dF", "cmd_dFdiff"]]
                      .to_numpy(float))  # fmt: skip
        after = res.df[res.df["t_s"] >= 3.0]
        below = (after["pd_m"] - after["ref_pd_m"]).to_numpy()
        return jump, float(below.max() - below[0])  # extra altitude loss after the switch

    jump_b, sag_b = run(True)
    jump_r, sag_r = run(False)
    assert jump_b.max() < 2e-3
    assert sag_b < 0.005
    assert jump_r[2] > 0.02 and sag_r > 0.1  # what the hand-over avoids
