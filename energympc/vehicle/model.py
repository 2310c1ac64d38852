"""The one model of the TVC drone: rigid body (report eq. 1-6) plus the battery pack.

Everything here is CasADi-symbolic and defined once. The OCP, the simulator and the tests call the
functions of :func:`get_model` (or build on the symbolic helpers below); no other module writes the
equations of motion again. The pack (Thevenin: SOC and RC voltages) and the voltage-dependent
propulsion live in :mod:`energympc.battery`; this module asks it for the current, the terminal
voltage, the effective throttle and the battery state derivatives.

State  x = [v_w (3) m/s, omega_b (3) rad/s, p_w (3) m, q (4) [qw qx qy qz], soc_pct (1) %,
            v_rc1_v, v_rc2_v (per-cell RC voltages, V)]: NX = 16 for the plant. A model with
            fewer RC states (``get_model(n_rc)``, e.g. the 14-state OCP of the report's benchmark
            case) keeps the first 14 + n_rc entries.
Input  u = [dR, dP, dF, dFdiff] (normalised commands, eq. 2)
Params p = :data:`PARAM_NAMES` (a numeric vector from :func:`param_vector`), so that model mismatch
           (a perturbed plant) needs no rebuild.
Wind   w = wind velocity in NED [m/s] (drag acts on the velocity relative to the air).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from ..battery import layout as battery_layout
from ..battery import propulsion, thevenin
from ..battery.parameters import MAX_RC, BatteryParams
from .layout import (  # noqa: F401 (the model's layout, used through this module too)
    IDF,
    IDFDIFF,
    IDP,
    IDR,
    INPUT_NAMES,
    IP,
    IPD,
    IQ,
    IRC,
    ISOC,
    IV,
    IVD,
    IW,
    NU,
    NW,
    NX,
    NX_BASE,
    STATE_NAMES,
)  # fmt: skip
from .parameters import Params

RIGID_PARAM_NAMES = (
    "mass_kg", "jxx", "jyy", "jzz", "rz_m",
    "thrust_c2", "thrust_c1", "thrust_c0",
    "tz_c2", "tz_c1", "tz_c0",
    "gimbal_x_c1", "gimbal_x_c0", "gimbal_y_c1", "gimbal_y_c0",
    "drag_area_m2", "air_density_kgm3", "gravity_mps2",
)  # fmt: skip
PARAM_NAMES = RIGID_PARAM_NAMES + battery_layout.PARAM_NAMES
NP = len(PARAM_NAMES)
PI = {name: i for i, name in enumerate(PARAM_NAMES)}


def param_vector(params: Params) -> np.ndarray:
    """Numeric parameter vector (ordered as :data:`PARAM_NAMES`) from validated parameters."""
    d = params.data
    values = dict(
        mass_kg=d["mass_kg"],
        jxx=d["inertia_kgm2"]["xx"], jyy=d["inertia_kgm2"]["yy"], jzz=d["inertia_kgm2"]["zz"],
        rz_m=d["gimbal_to_com_m"],
        thrust_c2=d["thrust_n"]["c2"], thrust_c1=d["thrust_n"]["c1"], thrust_c0=d["thrust_n"]["c0"],
        tz_c2=d["diff_torque_nm"]["c2"], tz_c1=d["diff_torque_nm"]["c1"],
        tz_c0=d["diff_torque_nm"]["c0"],
        gimbal_x_c1=d["gimbal_deg"]["x"]["c1"], gimbal_x_c0=d["gimbal_deg"]["x"]["c0"],
        gimbal_y_c1=d["gimbal_deg"]["y"]["c1"], gimbal_y_c0=d["gimbal_deg"]["y"]["c0"],
        drag_area_m2=d["aero"]["drag_area_m2"], air_density_kgm3=d["aero"]["air_density_kgm3"],
        gravity_mps2=d["gravity_mps2"],
    )  # fmt: skip
    values.update(
        battery_layout.values(
            BatteryParams.from_params(params), d["battery"]["current_a"], d["propulsion"]
        )
    )
    return np.array([float(values[n]) for n in PARAM_NAMES])


def battery_symbols(p) -> dict:
    """The named battery/propulsion pieces of parameter vector ``p`` (see battery.layout)."""
    return battery_layout.symbols(p, PI)


# --------------------------------------------------------------------------------------------
# Symbolic building blocks (usable with SX or MX)
def _symbolic(*args) -> bool:
    return any(isinstance(a, ca.SX | ca.MX | ca.DM) for a in args)


def quat_mul(a, b):
    """Hamilton product a o b of quaternions [w, x, y, z] (CasADi or numpy: one definition for
    the OCP, the simulator and the numeric helpers of :mod:`energympc.vehicle.quaternion`)."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    q = (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )
    return ca.vertcat(*q) if _symbolic(a, b) else np.array(q)


def quat_conj(q):
    return (
        ca.vertcat(q[0], -q[1], -q[2], -q[3])
        if _symbolic(q)
        else np.array([q[0], -q[1], -q[2], -q[3]])
    )


def rotation_matrix(q):
    """Body-to-world rotation R(q) for a unit quaternion [qw, qx, qy, qz] (CasADi or numpy)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )
    if _symbolic(q):
        return ca.vertcat(*(ca.horzcat(*r) for r in rows))
    return np.array(rows)


def thrust_magnitude(dF, p):
    """Thrust magnitude T [N] = -(c2 dF^2 + c1 dF + c0) at the bench voltage; eq. 7 is the
    measured F_D (< 0 lifts). At another pack voltage pass the effective throttle
    (:func:`energympc.battery.propulsion.effective_throttle`)."""
    return -(p[PI["thrust_c2"]] * dF**2 + p[PI["thrust_c1"]] * dF + p[PI["thrust_c0"]])


def diff_torque(dFdiff, p):
    """Yaw torque T_z [N m] of the counter-rotating pair, eq. 8 (effective command, as above)."""
    return p[PI["tz_c2"]] * dFdiff**2 + p[PI["tz_c1"]] * dFdiff + p[PI["tz_c0"]]


def gimbal_angles(dR, dP, p):
    """Gimbal angles (theta_x, theta_y) [rad] from servo commands, eq. 12 (both axes)."""
    deg = np.pi / 180.0
    tx = (p[PI["gimbal_x_c1"]] * dR + p[PI["gimbal_x_c0"]]) * deg
    ty = (p[PI["gimbal_y_c1"]] * dP + p[PI["gimbal_y_c0"]]) * deg
    return tx, ty


def thrust_direction(theta_x, theta_y):
    """Gimbal orientation o_F^b in the body frame, eq. 3."""
    return ca.vertcat(
        ca.sin(theta_y) * ca.cos(theta_x), -ca.sin(theta_x), ca.cos(theta_y) * ca.cos(theta_x)
    )


def battery_state(x):
    """(soc_pct, v_rc) of a state vector with 14 + n_rc entries."""
    n = x.numel() if isinstance(x, ca.SX | ca.MX | ca.DM) else len(x)
    return x[ISOC], x[NX_BASE:n]


def operating_point(x, u, p):
    """(V terminal [V], I [A], dF_eff, dFdiff_eff) of the pack and propulsion at (x, u)."""
    soc, v_rc = battery_state(x)
    return propulsion.operating_point(u[IDF], u[IDFDIFF], soc, v_rc, battery_symbols(p))


def voltage_before_last_step(x, u, p):
    """The operating point's voltage iterate before its last Newton step [V] at (x, u)
    (:func:`energympc.battery.propulsion.operating_point`)."""
    soc, v_rc = battery_state(x)
    return propulsion.voltage_before_last_step(u[IDF], u[IDFDIFF], soc, v_rc,
                                              battery_symbols(p))  # fmt: skip


def body_wrench_effective(u, dF_eff, dFdiff_eff, p):
    """Thrust force F^b [N] (eq. 4) and moment M^b [N m] (eq. 5) in the body frame for servo
    commands u[0:2] and effective propulsion commands."""
    tx, ty = gimbal_angles(u[IDR], u[IDP], p)
    o = thrust_direction(tx, ty)
    T = thrust_magnitude(dF_eff, p)
    F = -o * T
    r = ca.vertcat(0, 0, p[PI["rz_m"]])
    M = -o * diff_torque(dFdiff_eff, p) + ca.cross(r, F)
    return F, M


def current_a(x, u, p):
    """Pack current I [A] at (x, u) (positive on discharge)."""
    return operating_point(x, u, p)[1]


def terminal_voltage_v(x, u, p):
    """Pack terminal voltage [V] at (x, u)."""
    return operating_point(x, u, p)[0]


def loss_power_w(x, u, p):
    """Internal losses of the pack [W] at (x, u)."""
    soc, v_rc = battery_state(x)
    return thevenin.loss_power_w(soc, v_rc, current_a(x, u, p), battery_symbols(p))


def dynamics(x, u, p, w, v_before_last=None):
    """x_dot = f(x, u, p, w): eq. 6 with quadratic drag on the air-relative velocity, plus the
    pack (SOC, RC voltages) driven by the current the propulsion draws at the pack voltage.
    ``v_before_last``: see :func:`energympc.battery.propulsion.operating_point`."""
    v, om, q = x[IV], x[IW], x[IQ]
    soc, v_rc = battery_state(x)
    bs = battery_symbols(p)
    _, cur, de, dd = propulsion.operating_point(u[IDF], u[IDFDIFF], soc, v_rc, bs, v_before_last)
    F_b, M_b = body_wrench_effective(u, de, dd, p)
    m = p[PI["mass_kg"]]
    J = ca.diag(ca.vertcat(p[PI["jxx"]], p[PI["jyy"]], p[PI["jzz"]]))
    v_rel = v - w
    speed = ca.sqrt(ca.dot(v_rel, v_rel) + 1e-9)
    F_aero_w = -0.5 * p[PI["air_density_kgm3"]] * p[PI["drag_area_m2"]] * speed * v_rel
    g_w = ca.vertcat(0, 0, p[PI["gravity_mps2"]])
    v_dot = (ca.mtimes(rotation_matrix(q), F_b) + F_aero_w) / m + g_w
    om_dot = ca.solve(J, M_b - ca.cross(om, ca.mtimes(J, om)))
    q_dot = 0.5 * quat_mul(q, ca.vertcat(0, om))
    parts = [v_dot, om_dot, v, q_dot, thevenin.soc_rate_pct_per_s(cur, bs)]
    if v_rc.numel():
        parts.append(thevenin.rc_rates_v_per_s(v_rc, cur, bs))
    return ca.vertcat(*parts)


def rk4(f, x, u, p, w, dt, substeps: int = 1):
    """Explicit RK4 of ``f(x, u, p, w)`` over ``dt`` with ``substeps`` equal steps (u held)."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x, u, p, w)
        k2 = f(x + h / 2 * k1, u, p, w)
        k3 = f(x + h / 2 * k2, u, p, w)
        k4 = f(x + h * k3, u, p, w)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Model:
    """CasADi functions generated from the single symbolic definition above, for a state with
    ``nx = 14 + n_rc`` entries."""

    nx: int
    n_rc: int
    f: ca.Function  # (x, u, p, w) -> x_dot
    step: ca.Function  # (x, u, p, w, dt) -> x_next, one RK4 step
    current: ca.Function  # (x, u, p) -> I [A]
    voltage: ca.Function  # (x, u, p) -> V terminal [V]
    loss: ca.Function  # (x, u, p) -> internal losses [W]
    wrench: ca.Function  # (x, u, p) -> (F_b, M_b)
    effective: ca.Function  # (x, u, p) -> (dF_eff, dFdiff_eff)
    wrench_bench: ca.Function  # (u, p) -> (F_b, M_b) at the bench voltage V_ref (eq. 7-8)
    current_bench: ca.Function  # (u, p) -> I [A] at the bench voltage V_ref (battery.current_a)
    # (x, dFdiff, p, v_min_cell_v, i_max_a) -> (dF_cap, V_cap, I_cap): the battery limits as a
    # throttle bound (energympc.battery.propulsion.throttle_cap)
    throttle_cap: ca.Function


@lru_cache(maxsize=MAX_RC + 1)
def get_model(n_rc: int = MAX_RC) -> Model:
    """The model with ``n_rc`` RC states (default: the plant's full battery state)."""
    if not 0 <= n_rc <= MAX_RC:
        raise ValueError(f"n_rc must be in [0, {MAX_RC}]")
    nx = NX_BASE + n_rc
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", NU)
    p = ca.SX.sym("p", NP)
    w = ca.SX.sym("w", NW)
    dt = ca.SX.sym("dt")
    xdot = dynamics(x, u, p, w)
    f = ca.Function("tvc_f", [x, u, p, w], [xdot], ["x", "u", "p", "w"], ["xdot"])
    step = ca.Function(
        "tvc_rk4", [x, u, p, w, dt], [rk4(f, x, u, p, w, dt)], ["x", "u", "p", "w", "dt"], ["xn"]
    )
    V, cur, de, dd = operating_point(x, u, p)
    F, M = body_wrench_effective(u, de, dd, p)
    soc, v_rc = battery_state(x)
    bs = battery_symbols(p)
    loss = thevenin.loss_power_w(soc, v_rc, cur, bs)
    d_diff, v_min = ca.SX.sym("dFdiff"), ca.SX.sym("v_min_cell_v")
    i_max = ca.SX.sym("i_max_a")
    cap = propulsion.throttle_cap(d_diff, soc, v_rc, bs["cells_series"] * v_min, i_max, bs)
    return Model(
        nx=nx,
        n_rc=n_rc,
        f=f,
        step=step,
        current=ca.Function("tvc_current", [x, u, p], [cur]),
        voltage=ca.Function("tvc_voltage", [x, u, p], [V]),
        loss=ca.Function("tvc_loss", [x, u, p], [loss]),
        wrench=ca.Function("tvc_wrench", [x, u, p], [F, M], ["x", "u", "p"], ["F_b", "M_b"]),
        effective=ca.Function("tvc_effective", [x, u, p], [de, dd]),
        wrench_bench=ca.Function(
            "tvc_wrench_bench",
            [u, p],
            [*body_wrench_effective(u, u[IDF], u[IDFDIFF], p)],
            ["u", "p"],
            ["F_b", "M_b"],
        ),  # fmt: skip
        current_bench=ca.Function(
            "tvc_current_bench",
            [u, p],
            [propulsion.bench_power_w(u[IDF], u[IDFDIFF], battery_symbols(p)) / p[PI["v_ref_v"]]],
        ),  # fmt: skip
        throttle_cap=ca.Function("tvc_throttle_cap", [x, d_diff, p, v_min, i_max], [*cap]),
    )


# --------------------------------------------------------------------------------------------
# Numeric helpers: trim and inverse actuator maps (used by the PID and by tests).
def _real_root_in(c2, c1, c0, lo=-1.0, hi=1.0):
    """Root of c2 s^2 + c1 s + c0 = 0 inside [lo, hi] closest to the linear solution."""
    roots = np.roots([c2, c1, c0]) if abs(c2) > 1e-12 else np.array([-c0 / c1])
    roots = roots[np.isreal(roots)].real
    if roots.size == 0:  # value beyond the parabola's extremum: the vertex is the closest reach
        return float(-c1 / (2 * c2))
    lin = -c0 / c1
    inside = [r for r in roots if lo - 1e-9 <= r <= hi + 1e-9]
    return float(min(inside or roots, key=lambda r: abs(r - lin)))


def _effective_throttle_for_thrust(T_n, pv: np.ndarray) -> float:
    """Effective dF that gives thrust magnitude ``T_n`` [N] (inverse of eq. 7, in [0, 1])."""
    c2, c1, c0 = pv[PI["thrust_c2"]], pv[PI["thrust_c1"]], pv[PI["thrust_c0"]]
    # -(c2 d^2 + c1 d + c0) = T  <=>  c2 d^2 + c1 d + (c0 + T) = 0
    disc = c1 * c1 - 4 * c2 * (c0 + T_n)
    if abs(c2) < 1e-12:
        d = -(c0 + T_n) / c1
    elif disc < 0:
        d = 1.0
    else:
        d = (-c1 - np.sqrt(disc)) / (2 * c2)
    return float(np.clip(d, 0.0, 1.0))


def _effective_diff_for_torque(tz_nm, pv: np.ndarray) -> float:
    c2, c1, c0 = pv[PI["tz_c2"]], pv[PI["tz_c1"]], pv[PI["tz_c0"]] - tz_nm
    return float(np.clip(_real_root_in(c2, c1, c0), -1.0, 1.0))


def propulsion_commands(T_n, tz_nm, pv: np.ndarray, x=None) -> tuple[float, float]:
    """(dF, dFdiff) that give thrust ``T_n`` [N] and yaw torque ``tz_nm`` [N m]: the inverse of
    eq. 7-8 (effective commands), scaled by the pack voltage at battery state ``x`` (exact: the
    electrical power depends on the effective commands only). ``x`` None: at the bench voltage
    V_ref, where eq. 7-8 hold as published. Clipped to the input range."""
    de = _effective_throttle_for_thrust(T_n, pv)
    dd = _effective_diff_for_torque(tz_nm, pv)
    if x is None:
        return de, dd
    soc, v_rc = battery_state(np.asarray(x, float))
    d, ddiff, _, _ = propulsion.pack_state_for_effective(de, dd, soc, v_rc, battery_symbols(pv))
    return float(np.clip(d, 0.0, 1.0)), float(np.clip(ddiff, -1.0, 1.0))


def throttle_for_thrust(T_n, pv: np.ndarray, x=None) -> float:
    """dF that gives thrust magnitude ``T_n`` [N] at battery state ``x`` (no yaw torque)."""
    return propulsion_commands(T_n, 0.0, pv, x)[0]


def servo_for_angles(theta_x_rad, theta_y_rad, pv: np.ndarray) -> tuple[float, float]:
    """(dR, dP) that give gimbal angles [rad] (inverse of eq. 12), not clipped."""
    deg = 180.0 / np.pi
    dR = (theta_x_rad * deg - pv[PI["gimbal_x_c0"]]) / pv[PI["gimbal_x_c1"]]
    dP = (theta_y_rad * deg - pv[PI["gimbal_y_c0"]]) / pv[PI["gimbal_y_c1"]]
    return float(dR), float(dP)


def hover_trim(pv: np.ndarray, x=None) -> np.ndarray:
    """Input u* holding the vehicle still, upright: zero gimbal angle, T = m g, T_z = 0, at the
    battery state of ``x`` (None: at the bench voltage, eq. 7-8 as published)."""
    dR, dP = servo_for_angles(0.0, 0.0, pv)
    dF, dFdiff = propulsion_commands(pv[PI["mass_kg"]] * pv[PI["gravity_mps2"]], 0.0, pv, x)
    return np.array([dR, dP, dF, dFdiff])


def hover_state(params_or_pv, soc_pct: float, position_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Full plant state at rest, upright, at ``soc_pct`` with the RC voltages of steady hover
    (what a pack settles to after a while at the hover current)."""
    pv = param_vector(params_or_pv) if isinstance(params_or_pv, Params) else params_or_pv
    x = np.zeros(NX)
    x[IP], x[9], x[ISOC] = position_m, 1.0, soc_pct
    bs = battery_symbols(pv)
    for _ in range(3):  # RC steady state at the hover current (converges in two passes)
        i_a = float(get_model().current(x, hover_trim(pv, x), pv))
        x[IRC] = [i_a / bs["cells_parallel"] * r for r in bs["rc_r_ohm"]]
    return x


@lru_cache(maxsize=1)
def plant_function() -> ca.Function:
    """``(x, u, p, wind, dt) -> (x_next, current [A], terminal voltage [V], losses [W])``: one
    call per sub-interval (``dt = 0`` gives the outputs at ``x``). Also exported to C
    (:func:`energympc.solvers.library.plant_function`), stepped by
    :class:`energympc.simulation.plant.Plant`."""
    m = get_model()
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    p, w, dt = ca.SX.sym("p", NP), ca.SX.sym("w", NW), ca.SX.sym("dt")
    return ca.Function(
        "plant",
        [x, u, p, w, dt],
        [m.step(x, u, p, w, dt), m.current(x, u, p), m.voltage(x, u, p), m.loss(x, u, p)],
    )
