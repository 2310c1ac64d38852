"""A lower bound on the battery any controller can use for a manoeuvre (convex relaxation, SOCP).

Relaxation of the full 14-state problem (report 6.1, issue 5), solved with cvxpy:

* translational point mass only, exact zero-order-hold discretisation at the control period h:
  ``v+ = v + h a``, ``p+ = p + h v + h^2/2 a``, ``a = (F + D0 + d)/m + g e_z`` (NED);
  the attitude and the gimbal are dropped, so the world thrust vector ``F`` is free in a tilt cone
  ``-e_z' F >= cos(theta_max) Gamma`` (the attitude loop can point it anywhere there);
* drag: the still-vehicle drag of the mean wind ``D0`` exactly, plus a free force ``|d| <= delta``
  that covers every drag variation at speeds ``|v| <= v_cap`` and gusts up to 3 sigma
  (``|f(u) - f(w)| <= (|u| + |w|) |u - w|`` for ``f(u) = k |u| u``); its vertical component is
  capped tighter, ``|d_z| <= delta_z = k V_air (vz_cap + sigma_z)``: the mean wind is horizontal,
  so the vertical drag is ``-k |v_rel| v_rel,z`` and needs a vertical air speed (flights with
  ``|v_z| <= vz_cap``, vertical gusts up to sigma);
* thrust magnitude limits of eq. 7, ``T(0) <= Gamma <= T(1)``, made convex by lossless
  convexification (Acikmese & Ploen 2007): ``|F| <= Gamma`` replaces ``|F| = Gamma``; with a
  nondecreasing cost of Gamma the optimum has ``|F| = Gamma``, so nothing is lost;
* the cost, current (charge) or electrical power (energy), as a convex nondecreasing
  *under-estimator* of the model's curve of thrust: the lower convex envelope of the
  nondecreasing lower envelope, as a max of affine functions, shifted down by its largest excess
  over a 10x finer grid, so that it lies below the true curve everywhere on [T(0), T(1)].
  Power uses the terminal voltage at the lowest SOC reachable in the manoeuvre (V grows with SOC);
* start at the manoeuvre's initial position and velocity; end within the manoeuvre's tolerance of
  the target with speed <= ``end_speed_mps``, above the ground (``z <= 0``).

Every flight of the real model in that class maps to a feasible point of the relaxation with a
cost no larger than its true use (Jensen's inequality on each control period, as the cost is convex
in F), so the optimum is a lower bound for every run that reaches the target without touching the
ground, tilting the thrust beyond ``theta_max`` or exceeding ``v_cap``. As the model's current
depends on thrust alone, the bound is close to the hover draw times the duration: by Jensen, any
manoeuvre that starts and ends at rest needs an average thrust of m g. The gap above hover is what
a controller spends on the manoeuvre itself.

Why it can sit (a little) below the hover energy on a manoeuvre that starts and ends at rest at
the same height: the vertical momentum balance ``m (v_z,N - v_z,0) = sum h (F_z + d_z + m g)``
holds in the relaxation as in the model, so the average upward thrust is the weight less the
average upward drag and less ``m v_z,N / T``. The relaxation may take ``delta_z`` of upward drag
at every node and end with ``end_speed`` of vertical speed; a real flight can also be held up by
drag (a fast descent and a slow climb give a net upward drag impulse), so a valid bound cannot rule
that out. With both allowances zero (no drag, exactly at rest at the end) the bound is the hover
energy less the under-estimator's gap at ``m g`` (Jensen). :func:`solve_bound` reports this
``weight_relief_n`` and whether the bound reaches the hover energy, with the reason when it does
not (``hover_floor``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..vehicle.model import IP, IV, PI, param_vector
from ..vehicle.parameters import Params, load_params
from .measures import MAH_PER_AS, current_at, hover_use, power_at, thrust_at


@dataclass
class Underestimator:
    """``f(T) >= max_j (slope_j T + offset_j)`` on the thrust grid it was fitted on [N]."""

    slope: np.ndarray
    offset: np.ndarray
    max_gap: float  # largest (f - estimate) on the check grid: how tight it is

    def __call__(self, t_n):
        t = np.atleast_1d(np.asarray(t_n, float))
        return np.max(self.slope[None, :] * t[:, None] + self.offset[None, :], axis=1)


def convex_underestimator(t_n: np.ndarray, f: np.ndarray, pieces: int = 48) -> Underestimator:
    """Convex nondecreasing minorant of samples ``f(t_n)`` (``t_n`` increasing, fine grid)."""
    t_n, f = np.asarray(t_n, float), np.asarray(f, float)
    mono = np.minimum.accumulate(f[::-1])[::-1]  # min over T' >= T: nondecreasing, <= f
    # lower convex hull (monotone chain)
    hull: list[int] = []
    for i in range(t_n.size):
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            da, db = t_n[b] - t_n[a], mono[b] - mono[a]
            cross = da * (mono[i] - mono[a]) - db * (t_n[i] - t_n[a])
            if cross <= 0:
                hull.pop()
            else:
                break
        hull.append(i)
    h = np.array(hull)
    slope = np.diff(mono[h]) / np.diff(t_n[h])
    offset = mono[h[:-1]] - slope * t_n[h[:-1]]
    slope = np.maximum(slope, 0.0)  # nondecreasing (guards round-off on flat parts)
    if slope.size > pieces:  # a subset of the supporting lines is still a minorant
        keep = np.unique(np.linspace(0, slope.size - 1, pieces).round().astype(int))
        slope, offset = slope[keep], offset[keep]
    return Underestimator(slope, offset, 0.0)


def curve_underestimator(params: Params, measure: str, soc_pct: float, n: int = 2001):
    """Under-estimator of current [A] (``measure="charge"``) or power [W] (``"energy"``) vs T."""
    d_f = np.linspace(0.0, 1.0, n)
    fine = np.linspace(0.0, 1.0, 10 * (n - 1) + 1)
    a_diff = params.battery["current_a"]["a_diff"]
    dd = 0.0 if a_diff >= 0 else 1.0  # the yaw differential term can only lower I if a_diff < 0

    def curve(x):
        if measure == "charge":
            return current_at(params, x, dd)
        return power_at(params, x, soc_pct, dd)

    # thrust and the curve at the same pack state: both are functions of the effective throttle,
    # which depends on the pack voltage (pairing the thrust at one SOC with the power at another
    # would shift the curve; the power of a thrust is the same at every SOC, the current is
    # lowest at the initial SOC, rested pack)
    soc_t = None if measure == "charge" else soc_pct
    t, tf = thrust_at(params, d_f, soc_t), thrust_at(params, fine, soc_t)
    if np.any(np.diff(t) <= 0):
        raise InputError("parameters: key 'thrust_n': T(dF) must increase on [0, 1] for the bound")
    est = convex_underestimator(t, curve(d_f))
    excess = est(tf) - curve(fine)
    shift = max(0.0, float(np.max(excess))) + 1e-9
    est.offset = est.offset - shift
    est.max_gap = float(np.max(curve(fine) - est(tf)))
    return est


@dataclass
class BoundProblem:
    """Start/target [m, NED], initial velocity [m/s], duration [s], tolerance [m], mean wind."""

    start_m: tuple
    target_m: tuple
    duration_s: float
    tolerance_m: float = 0.05
    start_velocity_mps: tuple = (0.0, 0.0, 0.0)
    wind_mps: tuple = (0.0, 0.0, 0.0)
    gust_std_mps: float = 0.0


#: largest number of nodes of the convex program (1000 s at 20 ms; cvxpy builds several
#: variables and constraints per node)
MAX_NODES = 50_000


def solve_bound(
    problem: BoundProblem,
    params: Params | None = None,
    *,
    dt_s: float = 0.02,
    tilt_max_deg: float = 60.0,
    v_cap_mps: float = 4.0,
    end_speed_mps: float = 0.2,
    vz_cap_mps: float = 1.0,
    end_vz_mps: float = 0.05,
) -> dict:
    """Solve the charge and the energy relaxations; dict of bounds, hover use and diagnostics:
    ``charge_mah`` [mAh], ``energy_wh`` [Wh], ``soc_used_pct`` [%], ``hover_charge_mah``,
    ``hover_energy_wh``, the same ``*_above_hover``, ``nodes`` and ``dt_s`` [s] of the grid.
    ``tilt_max_deg`` [deg] bounds the thrust tilt, ``v_cap_mps`` [m/s] the speed (the drag
    allowance), ``end_speed_mps`` [m/s] the speed at the target.

    Example::

        params = load_params()
        b = solve_bound(problem_for_manoeuvre(get_manoeuvre("relocate_2m"), params), params)
        b["charge_mah"], b["hover_charge_mah"]   # no controller uses less than the first
    """
    params = params or load_params()
    pv = param_vector(params)
    m, g = pv[PI["mass_kg"]], pv[PI["gravity_mps2"]]
    k_drag = 0.5 * pv[PI["air_density_kgm3"]] * pv[PI["drag_area_m2"]]
    T = float(problem.duration_s)
    n = _node_count(T, dt_s)
    h = T / n
    d0, delta, delta_z, vz_cap_mps = _drag_allowances(problem, k_drag, v_cap_mps, vz_cap_mps)
    cap_ah = params.battery["capacity_ah"]
    soc0 = params.battery["initial_soc_pct"]
    i_max = float(current_at(params, 1.0, 0.0)[0])
    soc_lo = soc0 - 100.0 * i_max * T / (3600.0 * cap_ah)  # lowest SOC reachable in T
    caps = {"tilt_max_deg": tilt_max_deg, "v_cap_mps": v_cap_mps, "vz_cap_mps": vz_cap_mps,
            "end_speed_mps": end_speed_mps, "end_vz_mps": end_vz_mps}  # fmt: skip
    rx = _Relaxation(problem, params, n, h, m, g, (d0, delta, delta_z), caps)
    out = {"nodes": n, "dt_s": h, **caps, "drag_allowance_n": float(delta),
           "vertical_drag_allowance_n": float(delta_z), "initial_soc_pct": float(soc0)}  # fmt: skip
    for measure, key in (("charge", "charge_mah"), ("energy", "energy_wh")):
        out.update(rx.solve(measure, key, curve_underestimator(params, measure, soc_lo), T))
    out["soc_used_pct"] = out["charge_mah"] / (cap_ah * 1000.0) * 100.0
    hov = hover_use(params, T)
    out["hover_charge_mah"] = hov["charge_mah"]
    out["hover_energy_wh"] = hov["energy_wh"]
    out["charge_mah_above_hover"] = out["charge_mah"] - hov["charge_mah"]
    out["energy_wh_above_hover"] = out["energy_wh"] - hov["energy_wh"]
    est = curve_underestimator(params, "energy", soc_lo)
    out["hover_floor"] = hover_floor(problem, m * g, m, float(delta_z),
                                     min(end_vz_mps, end_speed_mps),
                                     T * float(est(m * g)[0] - power_at_thrust(params, m * g))
                                     / 3600.0, out["energy_wh"], hov["energy_wh"])  # fmt: skip
    return out


def _node_count(T: float, dt_s: float) -> int:
    """Nodes of the grid: ``round(T / dt_s)``, at least 1; checked against :data:`MAX_NODES`."""
    if not (math.isfinite(T) and T > 0):
        raise InputError(f"bound: duration expected a positive number of seconds, got {T}")
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise InputError(f"bound: dt_s expected a positive number of seconds, got {dt_s}")
    if T / dt_s > MAX_NODES:  # a convex program of this size would not fit in memory
        raise InputError(
            f"bound: {T:g} s at {dt_s * 1e3:g} ms per node is {T / dt_s:.3g} nodes; the limit is "
            f"{MAX_NODES} ({MAX_NODES * dt_s:g} s)"
        )
    return max(1, int(round(T / dt_s)))


def _drag_allowances(problem: BoundProblem, k_drag: float, v_cap_mps: float,
                     vz_cap_mps: float) -> tuple:  # fmt: skip
    """(D0 [N], delta [N], delta_z [N], vz_cap [m/s]): the mean wind's still-vehicle drag and
    the free force covering every drag variation of the class (module docstring)."""
    w = np.asarray(problem.wind_mps, float)
    d0 = k_drag * np.linalg.norm(w) * w
    r = v_cap_mps + 3.0 * problem.gust_std_mps * math.sqrt(1 + 1 + 1 / 9)
    delta = k_drag * (2 * np.linalg.norm(w) + r) * r
    if not (math.isfinite(vz_cap_mps) and vz_cap_mps > 0):
        raise InputError(f"bound: vz_cap expected a positive speed, got {vz_cap_mps}")
    vz_cap_mps = min(vz_cap_mps, v_cap_mps)
    if abs(w[2]) > 1e-12:  # the vertical cap relies on a horizontal mean wind
        delta_z = delta
    else:
        sig_z = problem.gust_std_mps  # vertical gusts: 1/3 of the horizontal std, 3 sigma
        delta_z = min(delta, k_drag * (np.linalg.norm(w) + r) * (vz_cap_mps + sig_z))
    return d0, delta, delta_z, vz_cap_mps


class _Relaxation:
    """The point-mass relaxation's variables and constraints (module docstring), shared by the
    charge and the energy programs; ``solve`` adds one cost's under-estimator and solves."""

    def __init__(self, problem: BoundProblem, params: Params, n: int, h: float, m: float,
                 g: float, drag: tuple, caps: dict):  # fmt: skip
        """``n`` nodes of ``h`` [s], mass ``m`` [kg], gravity ``g`` [m/s^2] along +z (NED),
        ``drag`` = (D0 [N], delta [N], delta_z [N]) of :func:`_drag_allowances`, ``caps`` the
        tilt [deg] and speed [m/s] limits of :func:`solve_bound`."""
        import cvxpy as cp

        d0, delta, delta_z = drag
        self.h = h
        p = cp.Variable((n + 1, 3))
        v = cp.Variable((n + 1, 3))
        self.F = F = cp.Variable((n, 3))
        self.gam = gam = cp.Variable(n)
        dist = cp.Variable((n, 3))
        self.cost = cp.Variable(n)
        a = (F + dist + d0[None, :]) / m + np.array([0.0, 0.0, g])[None, :]
        cos_tilt = math.cos(math.radians(caps["tilt_max_deg"]))
        target = np.asarray(problem.target_m, float)
        end_speed = caps["end_speed_mps"]
        self.base = [
            p[0] == np.asarray(problem.start_m, float),
            v[0] == np.asarray(problem.start_velocity_mps, float),
            v[1:] == v[:-1] + h * a,
            p[1:] == p[:-1] + h * v[:-1] + 0.5 * h * h * a,
            cp.norm(F, 2, axis=1) <= gam,
            gam >= thrust_at(params, 0.0).item(),
            gam <= thrust_at(params, 1.0).item(),
            cp.norm(dist, 2, axis=1) <= delta,
            cp.abs(dist[:, 2]) <= delta_z,
            cp.norm(v, 2, axis=1) <= caps["v_cap_mps"],
            cp.abs(v[:, 2]) <= caps["vz_cap_mps"],
            p[:, 2] <= 0.0,
            cp.norm(p[n] - target) <= problem.tolerance_m,
            cp.norm(v[n]) <= end_speed,
            cp.abs(v[n, 2]) <= min(caps["end_vz_mps"], end_speed),
        ]
        self.tilt = -F[:, 2] >= cos_tilt * gam

    def solve(self, measure: str, key: str, est: Underestimator, T: float) -> dict:
        """min h sum(cost) s.t. cost >= est(Gamma) per node; the bound in ``key``'s unit and
        its diagnostics (curve gap, lossless-convexification gap, whether the tilt is active)."""
        import cvxpy as cp

        cost, gam, h = self.cost, self.gam, self.h
        pieces = [cost >= est.slope[j] * gam + est.offset[j] for j in range(est.slope.size)]
        prob = cp.Problem(cp.Minimize(h * cp.sum(cost)), self.base + [self.tilt] + pieces)
        prob.solve(solver=cp.CLARABEL)
        if prob.status not in ("optimal", "optimal_inaccurate"):
            raise InputError(
                f"bound: relaxation {prob.status} (target unreachable in {T:g} s within the "
                "thrust and tilt limits?)"
            )
        val = float(prob.value)
        scale = MAH_PER_AS if measure == "charge" else 1.0 / 3600.0
        lost = float(np.max(np.asarray(gam.value) - np.linalg.norm(self.F.value, axis=1)))
        return {
            key: val * scale,
            f"{key}_curve_gap": est.max_gap,
            f"{key}_lossless_gap_n": lost,
            f"{key}_tilt_active": bool(np.max(np.abs(self.tilt.dual_value)) > 1e-6),
            f"{key}_status": prob.status,
        }


def power_at_thrust(params: Params, t_n: float) -> float:
    """Electrical power [W] of the model at thrust ``t_n`` [N] (rested pack, initial SOC)."""
    d = np.linspace(0.0, 1.0, 20001)
    return float(np.interp(t_n, thrust_at(params, d), power_at(params, d)))


def hover_floor(problem: BoundProblem, weight_n, mass_kg, delta_z_n, end_speed_mps,
                est_gap_wh, bound_wh, hover_wh) -> dict:  # fmt: skip
    """Does the bound reach the hover energy, and if not, why (see the module docstring)."""
    T = float(problem.duration_s)
    at_rest = (np.linalg.norm(problem.start_velocity_mps) == 0
               and abs(problem.target_m[2] - problem.start_m[2]) <= 1e-9)  # fmt: skip
    relief = delta_z_n + mass_kg * end_speed_mps / T
    gap = max(-est_gap_wh, 0.0)
    out = {
        # up to the under-estimator's own gap at m g (the price of a valid piecewise-linear
        # minorant; Jensen gives T est(m g) <= T P(m g))
        "at_least_hover": bool(bound_wh >= hover_wh - gap * (1 + 1e-6) - 1e-12),
        "bound_minus_hover_wh": float(bound_wh - hover_wh),
        "starts_and_ends_at_rest_same_height": bool(at_rest),
        "weight_n": float(weight_n),
        "weight_relief_n": float(relief),
        "weight_relief_drag_n": float(delta_z_n),
        "weight_relief_final_speed_n": float(mass_kg * end_speed_mps / T),
        "underestimator_gap_at_hover_wh": float(-est_gap_wh),
    }
    if out["at_least_hover"]:
        out["reason"] = None
    elif at_rest and relief == 0:
        out["reason"] = "below hover by more than the under-estimator's gap (solver tolerance?)"
    elif not at_rest:
        out["reason"] = ("the manoeuvre does not start at rest and end at the start's height: "
                         "the average thrust need not equal the weight")  # fmt: skip
    else:
        out["reason"] = (
            f"the relaxation may carry {relief:.3f} N of the {weight_n:.2f} N weight without "
            f"thrust: upward drag up to {delta_z_n:.3f} N (the class's vertical speeds; real "
            f"drag can lift too, a fast descent and a slow climb, so a valid bound keeps it) and "
            f"a final vertical speed up to {end_speed_mps:g} m/s over {T:g} s "
            f"({mass_kg * end_speed_mps / T:.3f} N); plus {-est_gap_wh:.2e} Wh of the "
            "under-estimator's gap at hover"
        )
    return out


def problem_for_manoeuvre(man, params: Params) -> BoundProblem:
    """Translational start and target [m, NED], duration [s] and wind [m/s] of a manoeuvre
    (``energympc.simulation.manoeuvres``), as a :class:`BoundProblem` for :func:`solve_bound`.

    Example::

        b = solve_bound(problem_for_manoeuvre(get_manoeuvre("relocate_2m"), params), params)
    """
    x0 = np.asarray(man.x0(params), float)
    ref = man.reference()
    target = ref.position(man.duration_s)
    wind = man.wind_model()
    wv = (0.0, 0.0, 0.0) if wind is None else tuple(wind.mean_velocity_mps)
    gust = 0.0 if wind is None else float(wind.gust_std_mps)
    return BoundProblem(
        start_m=tuple(x0[IP]), target_m=tuple(target), duration_s=float(man.duration_s),
        tolerance_m=float(man.tolerance_m), start_velocity_mps=tuple(x0[IV]),
        wind_mps=wv, gust_std_mps=gust,
    )  # fmt: skip
