"""Propulsion coupled to the pack voltage: what the ESC makes of a throttle at a voltage.

The ESC hands the motors a fraction of the pack voltage, so a command d at terminal voltage V acts
like the command

    d_eff = d (V / V_ref)^gamma                                         (gamma = 1: PWM duty)

at the bench's supply voltage V_ref. Thrust and yaw torque are the report's eq. 7-8 evaluated at
d_eff (so eq. 7-8 are the special case V = V_ref), and the electrical power is the bench power at
d_eff, from the current curve I_ref fitted at V_ref (``battery.current_a``):

    P(u, V) = V_ref (a0 + a1 d_eff + a2 d_eff^2 + a3 d_eff^3 + a_diff dFdiff_eff^2)   [W]

The operating point couples the two: the terminal voltage V solves V (E - V) = R0_p P(u, V)
(P = V I with V = E - R0_p I, :mod:`energympc.battery.thevenin`). It starts from the closed-form
root at the no-load fraction (P evaluated at V = E) and takes three Newton steps, explicitly, so
the integrator sees a smooth explicit function (no algebraic loop). The Newton contraction is
quadratic with constant ~1/E: from a start within a volt, three steps leave an error far below
1e-9 V (tested against a root finder). The current is I = P(u, V) / V, so P = V I holds exactly.
"""

from __future__ import annotations

import casadi as ca

from .thevenin import emf_v, r0_pack_ohm

NEWTON_STEPS = 3


def effective_throttle(d, voltage_v, bs):
    """d_eff = d (V / V_ref)^gamma."""
    return d * (voltage_v / bs["v_ref_v"]) ** bs["voltage_exponent"]


def bench_power_w(d_eff, d_diff_eff, bs):
    """Electrical power [W] at the bench voltage for effective commands (module docstring)."""
    i_ref = (bs["cur_a0"] + bs["cur_a1"] * d_eff + bs["cur_a2"] * d_eff**2
             + bs["cur_a3"] * d_eff**3 + bs["cur_a_diff"] * d_diff_eff**2)  # fmt: skip
    return bs["v_ref_v"] * i_ref


def _power_and_slope(dF, dFdiff, V, bs):
    """P(u, V) and dP/dV (d_eff depends on V through (V / V_ref)^gamma)."""
    g = bs["voltage_exponent"]
    de, dd = effective_throttle(dF, V, bs), effective_throttle(dFdiff, V, bs)
    P = bench_power_w(de, dd, bs)
    dP_dde = bs["v_ref_v"] * (bs["cur_a1"] + 2 * bs["cur_a2"] * de + 3 * bs["cur_a3"] * de**2)
    dP_ddd = bs["v_ref_v"] * 2 * bs["cur_a_diff"] * dd
    return P, (dP_dde * de + dP_ddd * dd) * g / V


def _newton_step(V, dF, dFdiff, E, R, bs):
    """One Newton step on g(V) = V (E - V) - R0_p P(u, V) = 0."""
    P, dP = _power_and_slope(dF, dFdiff, V, bs)
    g = V * (E - V) - R * P
    dg = E - 2 * V - R * dP
    # stay on the high-voltage branch (V >= E/2: below it the load would exceed the pack's
    # maximum power)
    return ca.fmin(ca.fmax(V - g / dg, 0.55 * E), E)


def voltage_before_last_step(dF, dFdiff, soc_pct, v_rc, bs):
    """The iterate of :func:`operating_point`'s voltage before its last Newton step [V]."""
    E = emf_v(soc_pct, v_rc, bs)
    R = r0_pack_ohm(soc_pct, bs)
    P0, _ = _power_and_slope(dF, dFdiff, E, bs)
    V = 0.5 * (E + ca.sqrt(ca.fmax(E * E - 4 * R * P0, 0.01 * E * E)))
    for _ in range(NEWTON_STEPS - 1):
        V = _newton_step(V, dF, dFdiff, E, R, bs)
    return V


def operating_point(dF, dFdiff, soc_pct, v_rc, bs, v_before_last=None):
    """(V terminal [V], I [A], d_eff, dFdiff_eff) at throttle ``dF`` and differential ``dFdiff``.

    ``v_before_last``: the iterate before the last Newton step, when the caller has it (the
    same numbers, bit for bit, with :func:`voltage_before_last_step`). Differentiating with
    it held fixed gives the implicit-function derivative dV = -g_z / g_V dz, up to the
    residual of that iterate: what the OCP's linearisation uses (energympc.ocp), at a third
    of the cost of differentiating the whole iteration."""
    V = (voltage_before_last_step(dF, dFdiff, soc_pct, v_rc, bs) if v_before_last is None
         else v_before_last)  # fmt: skip
    V = _newton_step(V, dF, dFdiff, emf_v(soc_pct, v_rc, bs), r0_pack_ohm(soc_pct, bs), bs)
    P, _ = _power_and_slope(dF, dFdiff, V, bs)
    return V, P / V, effective_throttle(dF, V, bs), effective_throttle(dFdiff, V, bs)


def pack_state_for_effective(d_eff, d_diff_eff, soc_pct, v_rc, bs):
    """Exact inverse: (d, dFdiff, V, I) that give the effective commands at this pack state.
    P depends on the effective commands only, so V is the closed-form root of P = V I."""
    P = bench_power_w(d_eff, d_diff_eff, bs)
    E = emf_v(soc_pct, v_rc, bs)
    R = r0_pack_ohm(soc_pct, bs)
    V = 0.5 * (E + ca.sqrt(ca.fmax(E * E - 4 * R * P, 0.01 * E * E)))
    scale = (V / bs["v_ref_v"]) ** bs["voltage_exponent"]
    return d_eff / scale, d_diff_eff / scale, V, P / V


CAP_NEWTON_STEPS = 12


def throttle_cap(d_diff, soc_pct, v_rc, v_min_pack_v, i_max_a, bs):
    """(dF_cap, V_cap [V], I_cap [A]): the largest throttle whose loaded terminal voltage is
    >= ``v_min_pack_v`` and whose pack current is <= ``i_max_a``, at this pack state and
    differential command (the exact inverse of :func:`operating_point`, as
    :func:`pack_state_for_effective`).

    Both limits bound the current: I_cap = min((E - V_min) / R0_p, i_max, E / (2 R0_p)) (the
    last is the pack's maximum-power point), so P_cap = (E - R0_p I_cap) I_cap. The effective
    throttle solves P(d_eff) = P_cap at V_cap = E - R0_p I_cap: Newton on the bench power
    polynomial from d_eff = 2, above the range (for a convex increasing curve the iterates fall
    monotonically onto the root), and d = d_eff (V_ref / V_cap)^gamma. dF_cap < 0 means that no
    throttle meets the limits (the pack is below them at idle)."""
    E = emf_v(soc_pct, v_rc, bs)
    R = r0_pack_ohm(soc_pct, bs)
    i_cap = ca.fmin(ca.fmin((E - v_min_pack_v) / R, i_max_a), 0.5 * E / R)
    v_cap = E - R * i_cap
    p_cap = v_cap * i_cap
    scale = (v_cap / bs["v_ref_v"]) ** bs["voltage_exponent"]
    dd = d_diff * scale
    de = 2.0
    for _ in range(CAP_NEWTON_STEPS):
        f = bench_power_w(de, dd, bs) - p_cap
        df = bs["v_ref_v"] * (bs["cur_a1"] + 2 * bs["cur_a2"] * de + 3 * bs["cur_a3"] * de**2)
        # a slope <= 0 (a curve that is not increasing there) or a root far below the range:
        # step down by a bounded amount, the answer is "no throttle" either way
        de = ca.fmax(de - f / ca.fmax(df, 1e-9), -1.0)
    return de / scale, v_cap, i_cap
