"""Energy measures of a run and of the battery model, built on :mod:`energympc.model`.

Three measures of battery use (issue 5): SOC drop [%], charge drawn ``integral I dt`` [mAh] and
electrical energy ``integral V I dt`` [Wh]. Hovering dominates all three (a 1 kg vehicle draws
~17 A just to stay up), so each is also given *above hover*: the use minus what the hover trim
would draw over the same time. That is the part a controller can actually change.
"""

from __future__ import annotations

import numpy as np

from .model import ISOC, NX, get_model, hover_trim, param_vector, thrust_magnitude
from .parameters import Params

MEASURES = {"charge": "charge_mah", "soc": "soc_used_pct", "energy": "energy_wh"}
MAH_PER_AS = 1.0 / 3.6  # 1 mAh = 3.6 A s


def _x_at_soc(soc_pct: float) -> np.ndarray:
    x = np.zeros(NX)
    x[9] = 1.0
    x[ISOC] = soc_pct
    return x


def current_at(params: Params, dF, dFdiff=0.0) -> np.ndarray:
    """Pack current [A] of the model at throttle ``dF`` (vector), from ``model.current``."""
    m, pv = get_model(), param_vector(params)
    dF = np.atleast_1d(np.asarray(dF, float))
    u = np.zeros((4, dF.size))
    u[2], u[3] = dF, dFdiff
    return np.asarray(m.current(_x_at_soc(100.0), u, pv)).ravel()


def power_at(params: Params, dF, soc_pct: float, dFdiff=0.0) -> np.ndarray:
    """Electrical power V I [W] at throttle ``dF`` and state of charge ``soc_pct``."""
    m, pv = get_model(), param_vector(params)
    dF = np.atleast_1d(np.asarray(dF, float))
    u = np.zeros((4, dF.size))
    u[2], u[3] = dF, dFdiff
    x = _x_at_soc(soc_pct)
    v = np.asarray(m.voltage(x, u, pv)).ravel()
    return v * np.asarray(m.current(x, u, pv)).ravel()


def thrust_at(params: Params, dF) -> np.ndarray:
    """Thrust magnitude T(dF) [N] (eq. 7, from the model)."""
    return np.asarray(thrust_magnitude(np.asarray(dF, float), param_vector(params)), float)


def hover_use(params: Params, duration_s: float) -> dict:
    """What the hover trim draws over ``duration_s`` [s]: charge, SOC and energy."""
    pv = param_vector(params)
    u = hover_trim(pv)
    i_a = float(current_at(params, u[2], u[3])[0])
    soc0 = params.battery["initial_soc_pct"]
    cap_ah = params.battery["capacity_ah"]
    charge_mah = i_a * duration_s * MAH_PER_AS
    soc_used = charge_mah / (cap_ah * 1000.0) * 100.0
    # energy at the mean SOC of the interval (V is affine in SOC, I constant: exact)
    p_w = float(power_at(params, u[2], soc0 - soc_used / 2, u[3])[0])
    return {
        "hover_current_a": i_a,
        "charge_mah": charge_mah,
        "soc_used_pct": soc_used,
        "energy_wh": p_w * duration_s / 3600.0,
    }


def run_use(metrics: dict, params: Params, duration_s: float) -> dict:
    """Battery use of a simulated run (from ``SimResult.metrics``), total and above hover."""
    hov = hover_use(params, duration_s)
    out = {
        "charge_mah": metrics["charge_used_mah"],
        "soc_used_pct": metrics["soc_used_pct"],
        "energy_wh": metrics["energy_used_wh"],
    }
    for k in ("charge_mah", "soc_used_pct", "energy_wh"):
        out[f"{k}_above_hover"] = out[k] - hov[k]
    out["hover_charge_mah"] = hov["charge_mah"]
    return out
