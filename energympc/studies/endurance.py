"""Endurance from the model: hover time and range at the best cruise speed, to the first limit.

A flight ends at the first of two limits: the SOC reserve (``soc_reserve``) or the low-voltage
cut-off of the loaded cell (``v_min_cell``, the pack's ``battery.v_min_cell_v``).

Quasi-static estimate (:func:`hover_endurance`, :func:`cruise_endurance`): the vehicle holds a
steady flight condition, the propulsion command is the exact inverse of the model for the thrust
that condition needs at the present pack state
(:func:`energympc.vehicle.model.propulsion_commands`), and the pack's own states (SOC, RC
voltages) are integrated with the model's RK4 step while the rigid body is held. In steady level
cruise at speed v the drag of the model, D = rho C_d A v^2 / 2, is balanced by tilting the
thrust: T = sqrt((m g)^2 + D^2). The model has no translational lift, so the power only grows
with speed here, and the best range speed is where v / P(v) peaks.

Check (:func:`simulated_hover_endurance`): the full closed loop (PID at 50 Hz, plant at 200 Hz,
input delay) hovering from the same SOC until a limit is crossed.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..vehicle.model import IRC, ISOC, NX, PI, get_model, param_vector, propulsion_commands
from ..vehicle.parameters import Params


def _check(params: Params, soc_pct: float, reserve_pct: float) -> None:
    if not (math.isfinite(soc_pct) and 0 < soc_pct <= 100):
        raise InputError(f"--initial-soc: expected a number in (0, 100] %, got {soc_pct!r}")
    if not (math.isfinite(reserve_pct) and 0 <= reserve_pct < soc_pct):
        raise InputError(
            f"--reserve: expected a number in [0, initial SOC = {soc_pct:g}) %, got {reserve_pct!r}"
        )


def _steady(params: Params, soc_pct: float, thrust_n: float, *, reserve_pct: float,
            dt_s: float = 1.0, t_max_s: float = 4 * 3600.0) -> dict:  # fmt: skip
    """Time [s] until the first limit at a constant thrust demand, from a rested pack."""
    m, pv = get_model(), param_vector(params)
    cells = params.battery["cells"]
    v_min = params.battery["v_min_cell_v"]
    x = np.zeros(NX)
    x[9], x[ISOC] = 1.0, soc_pct
    t = 0.0
    prev = None
    while t < t_max_s:
        dF, dFdiff = propulsion_commands(thrust_n, 0.0, pv, x)
        u = np.array([0.0, 0.0, dF, dFdiff])
        v_cell = float(m.voltage(x, u, pv)) / cells
        margins = {"soc_reserve": x[ISOC] - reserve_pct, "v_min_cell": v_cell - v_min}
        if dF >= 1.0 - 1e-12 and margins["v_min_cell"] > 0:
            # full throttle cannot hold the thrust any more: the pack is too weak (a limit too)
            margins["v_min_cell"] = 0.0
        hit = [k for k, g in margins.items() if g <= 0]
        if hit:
            limit = min(hit, key=lambda k: margins[k])
            if prev is not None:  # interpolate the crossing inside the last step
                g0, g1 = prev[1][limit], margins[limit]
                t = prev[0] + dt_s * g0 / (g0 - g1) if g0 > g1 else t
            return {"time_s": float(t), "limit": limit, "throttle": float(dF)}
        prev = (t, margins)
        xn = np.asarray(m.step(x, u, pv, np.zeros(3), dt_s)).ravel()
        x[ISOC], x[IRC] = xn[ISOC], xn[IRC]  # the pack moves on; the vehicle holds its condition
        t += dt_s
    return {"time_s": t_max_s, "limit": "time", "throttle": float("nan")}


def hover_endurance(params: Params, soc_pct: float, reserve_pct: float = 20.0) -> dict:
    """Quasi-static hover time [s] from ``soc_pct`` to the first limit (module docstring)."""
    _check(params, soc_pct, reserve_pct)
    w = params.mass_kg * params.gravity_mps2
    r = _steady(params, soc_pct, w, reserve_pct=reserve_pct)
    return {"hover_time_s": r["time_s"], "limit": r["limit"]}


def cruise_endurance(params: Params, soc_pct: float, reserve_pct: float = 20.0,
                     speeds_mps=None) -> dict:  # fmt: skip
    """Range [m] at each cruise speed and the best one (module docstring)."""
    _check(params, soc_pct, reserve_pct)
    pv = param_vector(params)
    w = params.mass_kg * params.gravity_mps2
    k_drag = 0.5 * pv[PI["air_density_kgm3"]] * pv[PI["drag_area_m2"]]
    speeds = np.arange(1.0, 30.01, 1.0) if speeds_mps is None else np.asarray(speeds_mps, float)
    rows = []
    for v in speeds:
        T = math.hypot(w, k_drag * v * v)
        r = _steady(params, soc_pct, T, reserve_pct=reserve_pct, dt_s=2.0)
        if r["limit"] == "time" or r["time_s"] <= 0:
            continue
        rows.append({"speed_mps": float(v), "time_s": r["time_s"], "range_m": v * r["time_s"],
                     "limit": r["limit"]})  # fmt: skip
    if not rows:
        raise InputError("endurance: no cruise speed can be held at this SOC")
    best = max(rows, key=lambda r: r["range_m"])
    return {"best_range_m": best["range_m"], "best_speed_mps": best["speed_mps"],
            "cruise": rows}  # fmt: skip


def simulated_hover_endurance(params: Params, soc_pct: float, reserve_pct: float = 20.0,
                              *, horizon_s: float | None = None,
                              battery_estimate: str = "truth") -> dict:  # fmt: skip
    """Hover time [s] of the full closed loop (PID) from ``soc_pct`` until a limit is crossed.
    ``battery_estimate`` (:mod:`energympc.simulation.battery_estimate`): the estimator the
    vehicle flies on; then also the time its estimate reaches the reserve
    (``estimated_reserve_time_s``: when the vehicle would decide to land) and that decision's
    error against the true crossing (``reserve_decision_error_s``)."""
    from ..control.pid import CascadedPID
    from ..control.reference import SetPoint
    from ..simulation import initial_state, simulate
    from ..simulation.battery_estimate import battery_observer
    from ..vehicle.parameters import load_constraints

    _check(params, soc_pct, reserve_pct)
    est = hover_endurance(params, soc_pct, reserve_pct)["hover_time_s"]
    horizon_s = horizon_s or 1.15 * est + 5.0
    x0 = initial_state(params, (0.0, 0.0, -2.0), soc_pct=soc_pct)
    observer = battery_observer(battery_estimate, params.replace(
        **{"battery.initial_soc_pct": float(soc_pct)}))  # fmt: skip
    res = simulate(CascadedPID(params, load_constraints()), SetPoint((0.0, 0.0, -2.0)), horizon_s,
                   params, x0=x0, battery=observer)  # fmt: skip
    out = _first_limit(res, params, reserve_pct)
    if observer is not None:
        rows = np.asarray(observer.rows, float)
        hit = np.nonzero(rows[:, 1] <= reserve_pct)[0]
        t_est = float(rows[hit[0], 0]) if hit.size else float("nan")
        soc_true = res.df["soc_pct"].to_numpy()
        true_hit = np.nonzero(soc_true <= reserve_pct)[0]
        t_true = float(res.df["t_s"].to_numpy()[true_hit[0]]) if true_hit.size else float("nan")
        out.update(
            battery_estimate=battery_estimate,
            estimated_reserve_time_s=t_est,
            reserve_decision_error_s=t_est - t_true,
            soc_estimate_error_max_pct=res.metrics["soc_estimate_error_max_pct"],
        )
    return out


def _first_limit(res, params: Params, reserve_pct: float) -> dict:
    """The first limit the simulated hover crossed (truth), and when."""
    df = res.df
    v_cell = df["voltage_v"].to_numpy() / params.battery["cells"]
    soc = df["soc_pct"].to_numpy()
    t = df["t_s"].to_numpy()
    crossings = {
        "soc_reserve": np.nonzero(soc <= reserve_pct)[0],
        "v_min_cell": np.nonzero(v_cell <= params.battery["v_min_cell_v"])[0],
    }
    first = {k: int(v[0]) for k, v in crossings.items() if v.size}
    if not first:
        return {"simulated_hover_time_s": float("nan"), "limit": "none within the horizon"}
    limit = min(first, key=first.get)
    return {"simulated_hover_time_s": float(t[first[limit]]), "limit": limit,
            "max_position_error_m": res.metrics["max_position_error_m"]}  # fmt: skip


def endurance_summary(params: Params, soc_pct: float, reserve_pct: float = 20.0, *,
                      simulated: bool = True, battery_estimate: str = "ekf") -> dict:  # fmt: skip
    """``energympc endurance``: quasi-static hover time [s] and best-speed range [m] from
    ``soc_pct`` to the first limit, and (``simulated``) the closed-loop hover check with the
    quasi-static time's relative difference to it; ``cruise``: range per speed."""
    out = {"initial_soc_pct": soc_pct, "reserve_pct": reserve_pct,
           "v_min_cell": params.battery["v_min_cell_v"]}  # fmt: skip
    out.update(hover_endurance(params, soc_pct, reserve_pct))
    cruise = cruise_endurance(params, soc_pct, reserve_pct)
    out.update(best_range_m=cruise["best_range_m"], best_speed_mps=cruise["best_speed_mps"])
    if simulated:
        sim = simulated_hover_endurance(params, soc_pct, reserve_pct,
                                        battery_estimate=battery_estimate)  # fmt: skip
        out["simulated_hover_time_s"] = sim["simulated_hover_time_s"]
        out["simulated_limit"] = sim["limit"]
        for k in ("battery_estimate", "estimated_reserve_time_s", "reserve_decision_error_s",
                  "soc_estimate_error_max_pct"):  # fmt: skip
            if k in sim:
                out[k] = sim[k]
        out["hover_time_rel_diff"] = out["hover_time_s"] / sim["simulated_hover_time_s"] - 1.0
    out["cruise"] = cruise["cruise"]
    return out
