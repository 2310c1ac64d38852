"""The one model of the TVC drone: rigid body (report eq. 1-6) plus battery SOC (eq. 20).

Everything here is CasADi-symbolic and defined once. The OCP, the simulator and the tests call the
functions of :func:`get_model` (or build on the symbolic helpers below); no other module writes the
equations of motion again.

State  x = [v_w (3) m/s, omega_b (3) rad/s, p_w (3) m, q (4) [qw qx qy qz], soc_pct (1) %]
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

from .parameters import Params

NX, NU, NW = 14, 4, 3
IV, IW, IP, IQ, ISOC = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 13), 13
STATE_NAMES = (
    "vn_mps", "ve_mps", "vd_mps", "wx_radps", "wy_radps", "wz_radps",
    "pn_m", "pe_m", "pd_m", "qw", "qx", "qy", "qz", "soc_pct",
)  # fmt: skip
INPUT_NAMES = ("dR", "dP", "dF", "dFdiff")

PARAM_NAMES = (
    "mass_kg", "jxx", "jyy", "jzz", "rz_m",
    "thrust_c2", "thrust_c1", "thrust_c0",
    "tz_c2", "tz_c1", "tz_c0",
    "gimbal_x_c1", "gimbal_x_c0", "gimbal_y_c1", "gimbal_y_c0",
    "drag_area_m2", "air_density_kgm3", "gravity_mps2",
    "capacity_ah", "cells", "cell_v_full", "cell_v_empty", "r_int_ohm",
    "cur_a0", "cur_a1", "cur_a2", "cur_a3", "cur_a_diff",
)  # fmt: skip
NP = len(PARAM_NAMES)
PI = {name: i for i, name in enumerate(PARAM_NAMES)}


def param_vector(params: Params) -> np.ndarray:
    """Numeric parameter vector (ordered as :data:`PARAM_NAMES`) from validated parameters."""
    d = params.data
    b = d["battery"]
    a = list(b["current_a"]["a"]) + [0.0] * (4 - len(b["current_a"]["a"]))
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
        capacity_ah=b["capacity_ah"], cells=b["cells"],
        cell_v_full=b["cell_voltage_full_v"], cell_v_empty=b["cell_voltage_empty_v"],
        r_int_ohm=b["internal_resistance_ohm"],
        cur_a0=a[0], cur_a1=a[1], cur_a2=a[2], cur_a3=a[3], cur_a_diff=b["current_a"]["a_diff"],
    )  # fmt: skip
    return np.array([float(values[n]) for n in PARAM_NAMES])


# --------------------------------------------------------------------------------------------
# Symbolic building blocks (usable with SX or MX)
def _symbolic(*args) -> bool:
    return any(isinstance(a, ca.SX | ca.MX | ca.DM) for a in args)


def quat_mul(a, b):
    """Hamilton product a o b of quaternions [w, x, y, z] (CasADi or numpy: one definition for
    the OCP, the simulator and the numeric helpers of :mod:`energympc.quaternion`)."""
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
    """Thrust magnitude T [N] = -(c2 dF^2 + c1 dF + c0); eq. 7 is the measured F_D (< 0 lifts)."""
    return -(p[PI["thrust_c2"]] * dF**2 + p[PI["thrust_c1"]] * dF + p[PI["thrust_c0"]])


def diff_torque(dFdiff, p):
    """Yaw torque T_z [N m] of the counter-rotating pair, eq. 8."""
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


def body_wrench(u, p):
    """Thrust force F^b [N] (eq. 4) and moment M^b [N m] (eq. 5) in the body frame."""
    tx, ty = gimbal_angles(u[0], u[1], p)
    o = thrust_direction(tx, ty)
    T = thrust_magnitude(u[2], p)
    F = -o * T
    r = ca.vertcat(0, 0, p[PI["rz_m"]])
    M = -o * diff_torque(u[3], p) + ca.cross(r, F)
    return F, M


def current_a(u, p):
    """Pack current I [A] = a0 + a1 dF + a2 dF^2 + a3 dF^3 + a_diff dFdiff^2 (report 6.1)."""
    dF = u[2]
    return (
        p[PI["cur_a0"]]
        + p[PI["cur_a1"]] * dF
        + p[PI["cur_a2"]] * dF**2
        + p[PI["cur_a3"]] * dF**3
        + p[PI["cur_a_diff"]] * u[3] ** 2
    )


def open_circuit_voltage_v(soc_pct, p):
    """Pack open-circuit voltage [V], linear in SOC between the empty and full cell voltages."""
    cell = p[PI["cell_v_empty"]] + (p[PI["cell_v_full"]] - p[PI["cell_v_empty"]]) * soc_pct / 100
    return p[PI["cells"]] * cell


def terminal_voltage_v(x, u, p):
    """Pack terminal voltage [V] = OCV(SOC) - R_int I."""
    return open_circuit_voltage_v(x[ISOC], p) - p[PI["r_int_ohm"]] * current_a(u, p)


def soc_rate_pct_per_s(u, p):
    """d SOC/dt [%/s] = -100 I / (3600 Q_Ah)  (eq. 20 differentiated)."""
    return -100.0 * current_a(u, p) / (3600.0 * p[PI["capacity_ah"]])


def dynamics(x, u, p, w):
    """x_dot = f(x, u, p, w): eq. 6 with quadratic drag on the air-relative velocity, plus SOC."""
    v, om, q = x[IV], x[IW], x[IQ]
    F_b, M_b = body_wrench(u, p)
    m = p[PI["mass_kg"]]
    J = ca.diag(ca.vertcat(p[PI["jxx"]], p[PI["jyy"]], p[PI["jzz"]]))
    v_rel = v - w
    speed = ca.sqrt(ca.dot(v_rel, v_rel) + 1e-9)
    F_aero_w = -0.5 * p[PI["air_density_kgm3"]] * p[PI["drag_area_m2"]] * speed * v_rel
    g_w = ca.vertcat(0, 0, p[PI["gravity_mps2"]])
    v_dot = (ca.mtimes(rotation_matrix(q), F_b) + F_aero_w) / m + g_w
    om_dot = ca.solve(J, M_b - ca.cross(om, ca.mtimes(J, om)))
    q_dot = 0.5 * quat_mul(q, ca.vertcat(0, om))
    return ca.vertcat(v_dot, om_dot, v, q_dot, soc_rate_pct_per_s(u, p))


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
    """CasADi functions generated from the single symbolic definition above."""

    f: ca.Function  # (x, u, p, w) -> x_dot
    step: ca.Function  # (x, u, p, w, dt) -> x_next, one RK4 step
    current: ca.Function  # (x, u, p) -> I [A]
    voltage: ca.Function  # (x, u, p) -> V terminal [V]
    wrench: ca.Function  # (u, p) -> (F_b, M_b)


@lru_cache(maxsize=1)
def get_model() -> Model:
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    p = ca.SX.sym("p", NP)
    w = ca.SX.sym("w", NW)
    dt = ca.SX.sym("dt")
    xdot = dynamics(x, u, p, w)
    f = ca.Function("tvc_f", [x, u, p, w], [xdot], ["x", "u", "p", "w"], ["xdot"])
    step = ca.Function(
        "tvc_rk4", [x, u, p, w, dt], [rk4(f, x, u, p, w, dt)], ["x", "u", "p", "w", "dt"], ["xn"]
    )
    F, M = body_wrench(u, p)
    return Model(
        f=f,
        step=step,
        current=ca.Function("tvc_current", [x, u, p], [current_a(u, p)]),
        voltage=ca.Function("tvc_voltage", [x, u, p], [terminal_voltage_v(x, u, p)]),
        wrench=ca.Function("tvc_wrench", [u, p], [F, M], ["u", "p"], ["F_b", "M_b"]),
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


def throttle_for_thrust(T_n, pv: np.ndarray) -> float:
    """dF that gives thrust magnitude ``T_n`` [N] (inverse of eq. 7, clipped to [0, 1])."""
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


def diff_for_torque(tz_nm, pv: np.ndarray) -> float:
    """dFdiff that gives yaw torque ``tz_nm`` [N m] (inverse of eq. 8, clipped to [-1, 1])."""
    c2, c1, c0 = pv[PI["tz_c2"]], pv[PI["tz_c1"]], pv[PI["tz_c0"]] - tz_nm
    return float(np.clip(_real_root_in(c2, c1, c0), -1.0, 1.0))


def servo_for_angles(theta_x_rad, theta_y_rad, pv: np.ndarray) -> tuple[float, float]:
    """(dR, dP) that give gimbal angles [rad] (inverse of eq. 12), not clipped."""
    deg = 180.0 / np.pi
    dR = (theta_x_rad * deg - pv[PI["gimbal_x_c0"]]) / pv[PI["gimbal_x_c1"]]
    dP = (theta_y_rad * deg - pv[PI["gimbal_y_c0"]]) / pv[PI["gimbal_y_c1"]]
    return float(dR), float(dP)


def hover_trim(pv: np.ndarray) -> np.ndarray:
    """Input u* holding the vehicle still, upright: zero gimbal angle, T = m g, T_z = 0."""
    dR, dP = servo_for_angles(0.0, 0.0, pv)
    dF = throttle_for_thrust(pv[PI["mass_kg"]] * pv[PI["gravity_mps2"]], pv)
    return np.array([dR, dP, dF, diff_for_torque(0.0, pv)])
