"""Energy measures of a run and of the battery model, built on :mod:`energympc.vehicle.model`.

Four measures of battery use: SOC drop [%], charge drawn ``integral I dt`` [mAh], energy at the
terminals ``integral V I dt`` [Wh] and internal losses ``integral P_loss dt`` [Wh] (R0 and the RC
resistors, :mod:`energympc.battery.thevenin`). Hovering dominates all of them (a 1 kg vehicle draws
~17 A just to stay up), so each is also given *above hover*: the use minus what hovering from the
same initial state would use over the same time. That is the part a controller can change.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ..solvers.codegen import compile_functions
from ..vehicle.model import (  # fmt: skip
    IDF,
    IDFDIFF,
    IRC,
    ISOC,
    NX,
    get_model,
    hover_state,
    hover_trim,
    param_vector,
    thrust_magnitude,
)
from ..vehicle.parameters import Params

MEASURES = {"charge": "charge_mah", "soc": "soc_used_pct", "energy": "energy_wh",
            "losses": "loss_wh"}  # fmt: skip
MAH_PER_AS = 1.0 / 3.6  # 1 mAh = 3.6 A s


def _inputs(dF, dFdiff) -> np.ndarray:
    dF = np.atleast_1d(np.asarray(dF, float))
    u = np.zeros((4, dF.size))
    u[IDF], u[IDFDIFF] = dF, dFdiff
    return u


def _state(params: Params, soc_pct: float | None) -> np.ndarray:
    x = np.zeros(NX)
    x[9] = 1.0
    x[ISOC] = params.battery["initial_soc_pct"] if soc_pct is None else soc_pct
    return x


@lru_cache(maxsize=32)
def _over_inputs(name: str, n: int) -> ca.Function:
    """The model's (x, u, p) function ``name`` over ``n`` input columns at one state, compiled
    once per shape (:mod:`energympc.solvers.codegen` cache): the bound evaluates these curves on
    grids of a few hundred points many times, which CasADi's virtual machine and a fresh map per
    call made the slowest part of a study's summary."""
    f = getattr(get_model(), name)
    # MX: the map stays one loop over the base function in the C (SX would inline n copies)
    x, u, p = ca.MX.sym("x", NX), ca.MX.sym("u", 4, n), ca.MX.sym("p", f.size1_in(2))
    g = ca.Function(
        f"measures_{name}_{n}",
        [x, u, p],
        [ca.horzcat(*f.map(n)(x, u, p)) if f.n_out() > 1 else f.map(n)(x, u, p)],
    )
    return compile_functions([g], g.name())[g.name()]


def current_at(params: Params, dF, dFdiff=0.0, soc_pct: float | None = None) -> np.ndarray:
    """Pack current [A] of the model at throttle ``dF`` (vector), rested pack at ``soc_pct``
    (default: the parameters' initial SOC)."""
    u = _inputs(dF, dFdiff)
    f = _over_inputs("current", u.shape[1])
    return np.asarray(f(_state(params, soc_pct), u, param_vector(params))).ravel()


def power_at(params: Params, dF, soc_pct: float | None = None, dFdiff=0.0) -> np.ndarray:
    """Electrical power V I [W] at the terminals at throttle ``dF``, rested pack at ``soc_pct``."""
    pv = param_vector(params)
    u = _inputs(dF, dFdiff)
    x = _state(params, soc_pct)
    n = u.shape[1]
    return (
        np.asarray(_over_inputs("voltage", n)(x, u, pv)).ravel()
        * np.asarray(_over_inputs("current", n)(x, u, pv)).ravel()
    )


def thrust_at(params: Params, dF, soc_pct: float | None = None) -> np.ndarray:
    """Thrust magnitude T(dF) [N] (eq. 7, signed: < 0 pushes down) at the effective throttle of
    a rested pack at ``soc_pct``."""
    pv = param_vector(params)
    u = _inputs(dF, 0.0)
    de = np.asarray(_over_inputs("effective", u.shape[1])(_state(params, soc_pct), u, pv))
    return np.asarray(thrust_magnitude(de[:, : u.shape[1]].ravel(), pv), float)


def hover_use(params: Params, duration_s: float, soc_pct: float | None = None,
              dt_s: float = 0.1) -> dict:  # fmt: skip
    """What hovering uses over ``duration_s`` [s] from ``soc_pct`` (default: the initial SOC),
    starting from the RC state of steady hover: charge, SOC, terminal energy and losses, with the
    trim re-computed as the pack sags (the model integrated with RK4 steps of ``dt_s``)."""
    m, pv = get_model(), param_vector(params)
    soc0 = params.battery["initial_soc_pct"] if soc_pct is None else float(soc_pct)
    x = hover_state(pv, soc0)
    n = max(1, int(np.ceil(duration_s / dt_s)))
    h = duration_s / n
    charge_as = energy_j = loss_j = 0.0
    i_first = None
    for _ in range(n):
        u = hover_trim(pv, x)
        i_a, v = float(m.current(x, u, pv)), float(m.voltage(x, u, pv))
        i_first = i_a if i_first is None else i_first
        xn = np.asarray(m.step(x, u, pv, np.zeros(3), h)).ravel()
        i_n = float(m.current(xn, u, pv))
        charge_as += 0.5 * (i_a + i_n) * h
        energy_j += 0.5 * (v * i_a + float(m.voltage(xn, u, pv)) * i_n) * h
        loss_j += 0.5 * (float(m.loss(x, u, pv)) + float(m.loss(xn, u, pv))) * h
        x[ISOC], x[IRC] = xn[ISOC], xn[IRC]  # the vehicle stays put; the pack moves on
    cap_ah = params.battery["capacity_ah"]
    return {
        "hover_current_a": i_first,
        "charge_mah": charge_as * MAH_PER_AS,
        "soc_used_pct": soc0 - float(x[ISOC]),
        "energy_wh": energy_j / 3600.0,
        "loss_wh": loss_j / 3600.0,
        "capacity_ah": cap_ah,
    }


def run_use(metrics: dict, params: Params, duration_s: float, soc_pct: float | None = None) -> dict:
    """Battery use of a simulated run (from ``SimResult.metrics``), total and above hover."""
    hov = hover_use(params, duration_s, soc_pct)
    out = {
        "charge_mah": metrics["charge_used_mah"],
        "soc_used_pct": metrics["soc_used_pct"],
        "energy_wh": metrics["energy_used_wh"],
        "loss_wh": metrics["loss_wh"],
    }
    for k in ("charge_mah", "soc_used_pct", "energy_wh", "loss_wh"):
        out[f"{k}_above_hover"] = out[k] - hov[k]
    out["hover_charge_mah"] = hov["charge_mah"]
    out["hover_energy_wh"] = hov["energy_wh"]
    return out
