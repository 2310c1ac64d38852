"""The validate phase of :func:`~.battery_fit.fit_battery`: the fitted pack's voltage on the
full-rate log.

The fitting part (the first k samples) is simulated from the fitted initial state; with
``validate_fraction`` the rest is predicted from its current alone, starting from the state
(SOC, V_RC) one zero-order-hold step after the last fitted sample. Errors are RMSE per cell
[mV]: over each part, and over the predicted part split by load (|I| above the rest threshold
or not) and by 10 % band of the model's SOC. A prediction whose SOC leaves 0-100 % or the
band where the fitted OCV is identified is refused as a validation figure (:func:`refusal`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .battery_input import columns
from .battery_map import shift_current

BAND_SLACK_PCT = 2.0  # SOC a prediction may leave the fitted band by (coulomb-count rounding)


@dataclass
class Prediction:
    data: pd.DataFrame  # t_s, current_a, voltage_v, predicted_v, soc_pct, part
    rmse_mv_per_cell: float
    soc_range_pct: tuple[float, float]
    validation_rmse_mv_per_cell: float | None = None
    validation_parts: dict = field(default_factory=dict)
    validation_by_soc: dict = field(default_factory=dict)
    refused: str | None = None  # why the validation figure is not one (None: it is)


def refusal(soc_pred, band_pct: tuple[float, float]) -> str | None:
    """Why a prediction is no validation figure, else None: its SOC leaves 0-100 % (the
    capacity or the initial SOC is wrong: the coulomb count is not the pack's) or the band
    where the fitted OCV is identified (``band_pct``, BAND_SLACK_PCT of slack; beyond it the
    error measures an OCV nobody fitted)."""
    lo, hi = float(np.min(soc_pred)), float(np.max(soc_pred))
    if lo < 0.0 or hi > 100.0 + BAND_SLACK_PCT:
        what = f"{lo:.1f} %" if lo < 0.0 else f"{hi:.1f} %"
        return (
            f"the predicted SOC reaches {what}, outside 0-100 %: the capacity or the initial SOC "
            "is wrong (give --capacity-ah, or check --cells)"
        )
    b_lo, b_hi = band_pct
    if lo < b_lo - BAND_SLACK_PCT or hi > b_hi + BAND_SLACK_PCT:
        return (
            f"the predicted SOC spans {lo:.1f}-{hi:.1f} %, outside the SOC band where the fitted "
            f"OCV is identified ({b_lo:.1f}-{b_hi:.1f} %): the error there is the prior's"
        )
    return None


def predict(
    bp,
    d: pd.DataFrame,
    k_split: int,
    *,
    soc0_pct: float,
    v_rc0,
    delay_s: float,
    rest_current_a: float,
    band_pct: tuple[float, float],
    data_band_pct: tuple[float, float],
    warnings: list[str],
) -> Prediction:
    """The module docstring on the cleaned log ``d``: ``bp`` from (``soc0_pct``, ``v_rc0``),
    the voltage lagging the current by ``delay_s``; the validation figure is refused (with its
    reason, also in ``warnings``) when the predicted SOC leaves ``band_pct`` (the SOC range
    the fitted OCV is defined on) or 0-100 %; leaving ``data_band_pct`` (the SOC the fitting
    part covered) is warned."""
    n_series, n_all = int(bp.n_series), len(d)
    t_a, i_a, v_a = columns(d)
    i_log = i_a
    if delay_s != 0.0:
        i_a = shift_current(t_a, i_a, delay_s)  # the current the voltage responds to
    pred, soc_all = _simulate(bp, t_a, i_a, k_split, soc0_pct, v_rc0)
    rmse = float(np.sqrt(np.mean((pred[:k_split] - v_a[:k_split]) ** 2))) / n_series * 1e3
    out = Prediction(None, rmse, (float(np.nanmin(soc_all)), float(np.nanmax(soc_all))))
    if k_split < n_all:
        err = pred[k_split:] - v_a[k_split:]
        out.validation_rmse_mv_per_cell = float(np.sqrt(np.mean(err**2))) / n_series * 1e3
        # where the prediction misses: under load, or at rest (slow relaxation, OCV shape)
        quiet = np.abs(i_a[k_split:]) <= rest_current_a
        for name, m in (("loaded", ~quiet), ("rest", quiet)):
            if m.any():
                out.validation_parts[name] = _rmse_mv(err[m], n_series)
                out.validation_parts[f"n_{name}"] = int(m.sum())
        out.validation_by_soc = _by_soc_band(err, soc_all[k_split:], n_series)
        out.refused = refusal(soc_all[k_split:], band_pct)
        if out.refused:
            warnings.append(f"validation refused: {out.refused}")
        elif soc_all[k_split:].min() < data_band_pct[0] - BAND_SLACK_PCT:
            warnings.append(
                f"the predicted part reaches {soc_all[k_split:].min():.1f} % SOC, below the "
                f"band the fit saw ({data_band_pct[0]:.1f} %): the OCV there is the prior "
                "curve's shape (mapped or offset)"
            )
    out.data = pd.DataFrame(
        {
            "t_s": t_a,
            "current_a": i_log,
            "voltage_v": v_a,
            "predicted_v": pred,
            "soc_pct": soc_all,
            "part": np.where(np.arange(n_all) < k_split, "fit", "validate"),
        }
    )
    return out


def _simulate(bp, t, i, k_split: int, soc0_pct: float, v_rc0):
    """(voltage [V], SOC [%]) of ``bp`` over the log: the fitting part from the initial state,
    the rest from the state at the split."""
    from ..battery import simulate_current_profile

    n_all, n_rc = len(t), len(bp.rc)
    sim_fit = simulate_current_profile(bp, t[:k_split], i[:k_split], soc0_pct=soc0_pct, v_rc0=v_rc0)
    pred = np.full(n_all, np.nan)
    pred[:k_split] = sim_fit["voltage_v"].to_numpy()
    soc_all = np.full(n_all, np.nan)
    soc_all[:k_split] = sim_fit["soc_pct"].to_numpy()
    if k_split < n_all:
        # the state at the split: one more zero-order-hold step from the last fitted sample
        step = simulate_current_profile(
            bp,
            t[k_split - 1 : k_split + 1],
            i[k_split - 1 : k_split + 1],
            soc0_pct=float(sim_fit["soc_pct"].iloc[-1]),
            v_rc0=np.array([sim_fit[f"v_rc{j + 1}_v"].iloc[-1] for j in range(n_rc)]),
        )
        soc_k = float(step["soc_pct"].iloc[-1])
        vrc_k = np.array([step[f"v_rc{j + 1}_v"].iloc[-1] for j in range(n_rc)])
        sim_val = simulate_current_profile(
            bp, t[k_split:], i[k_split:], soc0_pct=soc_k, v_rc0=vrc_k
        )
        pred[k_split:] = sim_val["voltage_v"].to_numpy()
        soc_all[k_split:] = sim_val["soc_pct"].to_numpy()
    return pred, soc_all


def _rmse_mv(err, n_series: int) -> float:
    return float(np.sqrt(np.mean(err**2))) / n_series * 1e3


def _by_soc_band(err, soc_v, n_series: int) -> dict:
    """{"lo-hi": [RMSE per cell [mV], samples]} over 10 % SOC bands."""
    out = {}
    for b0 in np.arange(10.0 * math.floor(soc_v.min() / 10.0), soc_v.max(), 10.0):
        m = (soc_v >= b0) & (soc_v < b0 + 10.0)
        if m.any():
            out[f"{b0:.0f}-{b0 + 10:.0f}"] = [_rmse_mv(err[m], n_series), int(m.sum())]
    return out
