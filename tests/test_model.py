"""The one model (report eq. 1-8, 12, 20 and the pack of energympc.battery): hover equilibrium, the
sign conventions of 2.2.4, free fall, quaternion norm, SOC falling at I/Q, energy bookkeeping,
and a sagging pack giving less thrust at the same throttle."""

import numpy as np
import pytest

from energympc.control.reference import SetPoint
from energympc.simulation import initial_state, simulate
from energympc.vehicle import quaternion as quat
from energympc.vehicle.model import (
    ISOC,
    NX,
    PI,
    get_model,
    hover_trim,
    param_vector,
    servo_for_angles,
    throttle_for_thrust,
)
from energympc.vehicle.parameters import load_params

P = load_params()
PV = param_vector(P)
M = get_model()
W0 = np.zeros(3)


def xdot(x, u, w=W0):
    return np.asarray(M.f(x, u, PV, w)).ravel()


def wrench(u):
    """Wrench at the bench voltage V_ref, where eq. 7-8 hold as published."""
    F, Mb = M.wrench_bench(u, PV)
    return np.asarray(F).ravel(), np.asarray(Mb).ravel()


class Constant:
    """Open-loop controller: the same input at every step."""

    name = "constant"

    def __init__(self, u):
        self.u = np.asarray(u, float)

    def reset(self, x0, t0=0.0):
        pass

    def step(self, t, x, ref):
        return self.u.copy(), {"status": "ok"}


def test_hover_trim_is_an_equilibrium_at_the_reports_throttle():
    # Independently of the model's inverse: the root of T(dF) = m g with eq. 7's coefficients.
    c = P.data["thrust_n"]
    roots = np.roots([c["c2"], c["c1"], c["c0"] + P.mass_kg * P.gravity_mps2])
    dF_star = float(roots[(roots.real > 0) & (roots.real < 1)].real[0])
    assert dF_star == pytest.approx(0.515, abs=1e-3)  # the report's value (issue 2)
    u = hover_trim(PV)  # at the bench voltage
    assert u[2] == pytest.approx(dF_star, abs=1e-9)
    for soc in (100.0, 60.0, 30.0):  # on the pack: the trim follows the pack voltage
        x = initial_state(P, (0.0, 0.0, -1.0), soc_pct=soc)
        d = xdot(x, hover_trim(PV, x))
        np.testing.assert_allclose(d[:ISOC], 0.0, atol=1e-9)  # no motion at all
        assert d[ISOC] < 0.0 and np.all(d[ISOC + 1 :] > 0)  # hovering costs charge, RC charges
    # Zero gimbal angle and zero yaw torque: the servo offsets of eq. 12 and 8 are trimmed out.
    F, Mb = wrench(u)
    np.testing.assert_allclose(F, [0.0, 0.0, -P.mass_kg * P.gravity_mps2], atol=1e-9)
    np.testing.assert_allclose(Mb, 0.0, atol=1e-12)


def test_sign_conventions_of_the_thrust_vectoring_experiment():
    """Report 2.2.4 at constant thrust dF = 0.5: raising dP raises F_N and T_y; raising dR lowers
    F_E and raises T_x (body-frame force on the vehicle and moment about the CoM)."""
    base = np.array([0.0, 0.0, 0.5, 0.0])
    for d in (-0.5, 0.0, 0.5):
        lo, hi = base.copy(), base.copy()
        lo[1], hi[1] = d - 0.1, d + 0.1  # dP
        (F_lo, M_lo), (F_hi, M_hi) = wrench(lo), wrench(hi)
        assert F_hi[0] > F_lo[0] and M_hi[1] > M_lo[1]
        lo, hi = base.copy(), base.copy()
        lo[0], hi[0] = d - 0.1, d + 0.1  # dR
        (F_lo, M_lo), (F_hi, M_hi) = wrench(lo), wrench(hi)
        assert F_hi[1] < F_lo[1] and M_hi[0] > M_lo[0]
    # ... and dP decreases theta_y, dR decreases theta_x (2.2.5): eq. 12 slope is negative.
    assert servo_for_angles(0.0, -0.05, PV)[1] > servo_for_angles(0.0, 0.05, PV)[1]


def test_thrust_polynomial_and_its_inverse():
    for T in (0.5, 5.0, 10.2, 20.0):
        dF = throttle_for_thrust(T, PV)
        F, _ = wrench(np.array([*servo_for_angles(0.0, 0.0, PV), dF, 0.0]))
        assert -F[2] == pytest.approx(T, rel=1e-9)


def test_free_fall_at_g_with_zero_throttle():
    x = initial_state(P, (0.0, 0.0, -10.0))
    u = hover_trim(PV, x)
    u[2] = 0.0  # motors idle; servos and differential thrust at their trim (no torque)
    d = xdot(x, u)
    # eq. 7 at dF = 0 leaves c0 = 1.3 mN of (negative) thrust: 1.3e-3 / 1.04 kg.
    np.testing.assert_allclose(d[0:3], [0.0, 0.0, P.gravity_mps2], atol=2e-3)
    # the yaw trim was computed at hover power: at idle the pack voltage is higher, so the trim's
    # effective differential command (and the eq. 8 offset it cancels) is slightly off
    np.testing.assert_allclose(d[3:6], 0.0, atol=2e-2)


def test_drag_opposes_the_air_relative_velocity():
    x = initial_state(P, (0.0, 0.0, -1.0))
    u = hover_trim(PV, x)
    wind = np.array([3.0, -4.0, 0.0])
    a = xdot(x, u, wind)[0:3]
    # The still vehicle is pushed along the wind, with the quadratic magnitude rho Cd A |w|^2/2.
    mag = 0.5 * PV[PI["air_density_kgm3"]] * PV[PI["drag_area_m2"]] * 25.0 / P.mass_kg
    np.testing.assert_allclose(a, wind / 5.0 * mag, rtol=1e-6, atol=1e-12)


def test_quaternion_norm_kept_over_a_long_tumbling_run():
    # Constant small gimbal offset and yaw torque: the vehicle tumbles while it falls from high.
    u = hover_trim(PV) + np.array([0.05, -0.03, 0.0, 0.02])
    x0 = initial_state(P, (0.0, 0.0, -500.0))
    res = simulate(Constant(u), SetPoint((0.0, 0.0, -500.0)), 8.0, P, x0=x0, delay_s=0.0)
    q = res.df[["qw", "qx", "qy", "qz"]].to_numpy()
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert np.degrees(quat.tilt_rad(q)).max() > 90.0  # it really did rotate a lot
    # The RK4 step alone (no renormalisation) also keeps it to high accuracy over one second.
    x = x0.copy()
    x[3:6] = [0.5, -0.3, 1.0]
    for _ in range(200):
        x = np.asarray(M.step(x, u, PV, W0, 0.005)).ravel()
    assert abs(np.linalg.norm(x[9:13]) - 1.0) < 1e-8


def test_soc_falls_at_exactly_i_over_q_and_bookkeeping_is_consistent():
    u = np.array([*servo_for_angles(0.0, 0.0, PV), 0.6, 0.0])
    T = 10.0
    x0 = initial_state(P, (0.0, 0.0, -1000.0))  # climbs: no ground
    res = simulate(Constant(u), SetPoint((0.0, 0.0, -1000.0)), T, P, x0=x0, delay_s=0.0, u0=u)
    t = res.df["t_s"].to_numpy()
    I_a, V = res.df["current_a"].to_numpy(), res.df["voltage_v"].to_numpy()
    charge_as = float(np.sum(0.5 * (I_a[1:] + I_a[:-1]) * np.diff(t)))
    Q_ah = P.battery["capacity_ah"]
    # conservation of charge: the SOC drop is the integral of the current over Q
    assert res.metrics["soc_used_pct"] == pytest.approx(100 * charge_as / (3600 * Q_ah), rel=1e-6)
    assert res.metrics["charge_used_mah"] == pytest.approx(charge_as / 3.6, rel=1e-6)
    E_wh = res.metrics["energy_used_wh"]
    assert E_wh == pytest.approx(np.sum(0.5 * (V * I_a)[1:] + 0.5 * (V * I_a)[:-1]) * 0.005 / 3600,
                                 rel=1e-3)  # fmt: skip
    # the pack sags under a constant throttle (SOC falls, RC voltages build up): the voltage
    # falls, and with it the effective throttle, so power and current fall too (P ~ d_eff^3)
    assert np.all(np.diff(V) < 0) and np.all(np.diff(I_a) < 0) and np.all(np.diff(V * I_a) < 0)
    assert 0 < res.metrics["loss_wh"] < 0.1 * E_wh
    # the power the ESC draws depends on the effective throttle d V / V_ref only
    de = 0.6 * V / P.propulsion["v_ref_v"]
    a = P.battery["current_a"]["a"]
    p_bench = P.propulsion["v_ref_v"] * sum(c * de**k for k, c in enumerate(a))
    np.testing.assert_allclose(V * I_a, p_bench, rtol=1e-9)


def test_a_sagging_pack_gives_less_thrust_at_the_same_throttle():
    u = np.array([*servo_for_angles(0.0, 0.0, PV), 0.7, 0.0])
    thrust, volt = [], []
    for soc in (100.0, 70.0, 40.0, 15.0):
        x = initial_state(P, soc_pct=soc)
        F, _ = M.wrench(x, u, PV)
        thrust.append(-float(F[2]))
        volt.append(float(M.voltage(x, u, PV)))
    assert np.all(np.diff(volt) < 0) and np.all(np.diff(thrust) < 0)
    # at V = V_ref the thrust is eq. 7's
    x = initial_state(P)
    Fb, _ = wrench(u)
    assert min(thrust) < -Fb[2] < max(thrust)  # V_ref lies inside the pack's range here
    # and the hover throttle rises as the pack empties
    trims = [hover_trim(PV, initial_state(P, soc_pct=s))[2] for s in (100, 50, 20)]
    assert np.all(np.diff(trims) > 0)


def test_model_functions_have_the_documented_shapes():
    x = initial_state(P)
    assert x.shape == (NX,)
    assert np.asarray(M.step(x, hover_trim(PV), PV, W0, 0.01)).shape == (NX, 1)
    assert float(M.current(x, hover_trim(PV), PV)) > 0


def test_the_ocps_default_rk4_interval_is_close_to_a_fine_integration():
    """The OCP's interval (constraints.yaml: horizon / nodes, rk4_substeps) against 64 RK4 steps
    from tumbling states (velocity and body rates ~ N(0, 1), tilt up to 25 deg, any input, SOC
    20-100 %): the prediction error per interval stays far below what the model itself knows."""
    import casadi as ca

    from energympc.ocp import NMPCConfig
    from energympc.vehicle import model as mod
    from energympc.vehicle.parameters import load_constraints

    cfg = NMPCConfig.from_constraints()
    c = load_constraints()
    lo, hi = np.asarray(c.u_lower), np.asarray(c.u_upper)
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", 4)
    f = lambda xx, uu, p, w: mod.dynamics(xx, uu, p, w)  # noqa: E731

    def interval(steps):
        return ca.Function("F", [x, u], [mod.rk4(f, x, u, ca.DM(PV), ca.DM.zeros(3), cfg.h, steps)])

    coarse, fine = interval(cfg.rk4_substeps), interval(64)
    rng = np.random.default_rng(3)
    worst = np.zeros(4)
    for _ in range(100):
        xs = mod.hover_state(PV, rng.uniform(20, 100))
        xs[0:6] = rng.normal(0, 1.0, 6)
        axis = rng.normal(0, 1, 3)
        half = np.radians(rng.uniform(0, 25)) / 2
        xs[9:13] = [np.cos(half), *(np.sin(half) * axis / np.linalg.norm(axis))]
        us = lo + (hi - lo) * rng.uniform(0, 1, 4)
        e = np.abs(np.asarray(coarse(xs, us) - fine(xs, us)).ravel())
        worst = np.maximum(worst, [e[0:3].max(), e[3:6].max(), e[6:9].max(), e[9:13].max()])
    # velocity [m/s], body rates [rad/s], position [m], quaternion
    assert np.all(worst < [1e-4, 1e-4, 1e-5, 3e-5]), worst
