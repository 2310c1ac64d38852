"""Thevenin pack fit from a pulse test, a discharge test or a flight log (issue 9).

The model is the battery package's (:func:`energympc.battery.simulate_current_profile`): per
cell R0, one or two RC pairs (R_i, tau_i) and the OCV(SOC) table; the pack is n_s x n_p cells,

    V = n_s (OCV(SOC) - sum V_RC,i) - I R0_pack,   R0_pack = n_s R0 / n_p.

The fit never evaluates those equations itself: every predicted voltage comes from
``simulate_current_profile`` with candidate parameters. :func:`fit_battery` runs its phases,
one module each:

1. read (:mod:`.battery_input`): finite, time-ordered samples, current positive on discharge;
   the charge checked against the log's own counter; the fitting / predicted split; binning of
   logs longer than ``MAX_POINTS``.
2. prefit (:mod:`.battery_prefit`): the initial SOC from the first rest (|I| below
   ``rest_current_a`` for at least ``MIN_REST_S``; a rest after a load still carries RC
   relaxation: warned) through the prior OCV curve, then coulomb counting; the OCV-correction
   layout over the SOC band (at most one knot per ~15 % SOC, a single offset over a narrow
   band); R0 = -dV/dI at current steps, which seeds the non-linear fit.
3. fit: ``method="knots"`` (:mod:`.battery_knots`, the default): bounded non-linear least
   squares on log R0, log R_i, log tau_i and the OCV correction, 95 % intervals from the
   Jacobian. ``method="map"`` (:mod:`.battery_map`, CLI ``--method map``): the prior OCV mapped
   affinely (offset, slope) with a penalised correction, and the initial SOC, capacity, initial
   RC voltages and a current-to-voltage delay fitted with priors, on a time-weighted soft_l1
   loss.
4. validate (:mod:`.battery_validate`): the fitted pack on the full-rate log; with
   ``validate_fraction`` F the fit sees the first 1 - F of the log only and the rest is
   predicted from its current, starting from the fitted state (SOC, V_RC) at the split.
5. report (:mod:`.battery_report`): text, JSON, plot and parameter-file keys.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..errors import InputError
from .battery_input import (
    COARSE_POINTS,
    MAX_POINTS,
    bin_log,
    charge_check,
    clean_log,
    columns,
    split_index,
)
from .battery_knots import KnotsModel, fit_knots
from .battery_map import (
    NO_REST_SOC0_STARTS_PCT,
    SIGMA_SOC0_NO_REST_PCT,
    SIGMA_SOC0_PCT,
    fit_map,
    map_intervals,
    map_ocv_note,
    map_warnings,
)
from .battery_prefit import R_BOUNDS_OHM, TAU_BOUNDS_S, Prefit, prefit
from .battery_validate import Prediction, predict

CAPACITY_SIGMA = 0.1  # MAP fit: log-normal prior on the capacity around the given one
CAPACITY_SIGMA_FREE = 0.5  # ... with --fit-capacity
METHODS = ("map", "knots")
SOC0_FROM_FULL = True  # MAP: initial-SOC prior mean from the prior curve shifted to v_max_cell_v


@dataclass
class BatteryFit:
    r0_ohm: float
    rc: list[tuple[float, float]]
    ocv_soc_pct: np.ndarray
    ocv_cell_v: np.ndarray
    rmse_mv_per_cell: float
    soc_range_pct: tuple[float, float]
    soc0_pct: float
    n_series: int
    n_parallel: int
    capacity_ah: float
    ocv_correction: str
    intervals_95: dict
    warnings: list[str]
    source: str
    params: object  # the fitted BatteryParams
    data: pd.DataFrame  # t_s, current_a, voltage_v, predicted_v, part ('fit' | 'validate')
    validation_rmse_mv_per_cell: float | None = None
    validation_parts: dict = field(default_factory=dict)
    validate_fraction: float | None = None
    r0_prefit_ohm: float | None = None
    n_samples: int = 0
    capacity_fitted: bool = False
    notes: list[str] = field(default_factory=list)
    method: str = "knots"
    delay_s: float = 0.0  # fitted lag of the voltage behind the current channel (map)
    validation_by_soc: dict = field(default_factory=dict)
    validation_refused: str | None = None  # the reason the prediction is no validation figure
    from_log: dict = field(default_factory=dict)  # option -> {value, source} taken from the log
    log_params: dict = field(default_factory=dict)  # every battery setting the log carries
    model_choice: dict = field(default_factory=dict)  # how the default chose --rc / --method

    def as_dict(self) -> dict:
        d = {
            "r0_ohm": self.r0_ohm,
            "rc": [{"r_ohm": r, "tau_s": tau} for r, tau in self.rc],
            "ocv": {
                "soc_pct": [float(x) for x in self.ocv_soc_pct],
                "cell_v": [float(x) for x in self.ocv_cell_v],
            },
            "rmse_mv_per_cell": self.rmse_mv_per_cell,
        }
        if self.validate_fraction is not None:
            # a refused prediction is no figure (battery_validate.refusal): null, with the reason
            d["validation"] = "refused" if self.validation_refused else "accepted"
            d["validation_refused"] = self.validation_refused  # the reason, or None
            d["validation_rmse_mv_per_cell"] = (
                None if self.validation_refused else self.validation_rmse_mv_per_cell
            )
        d.update(
            {
                "soc_range_pct": list(self.soc_range_pct),
                "warnings": list(self.warnings),
                "source": self.source,
                "n_series": self.n_series,
                "n_parallel": self.n_parallel,
                "capacity_ah": self.capacity_ah,
                "capacity_fitted": self.capacity_fitted,
                "soc0_pct": self.soc0_pct,
                "ocv_correction": self.ocv_correction,
                "r0_prefit_ohm": self.r0_prefit_ohm,
                "intervals_95": self.intervals_95,
                "n_samples": self.n_samples,
            }
        )
        if self.validate_fraction is not None:
            d["validate_fraction"] = self.validate_fraction
            # RMSE of the predicted part split by |I| <= the rest threshold [mV per cell]
            d["validation_rmse_mv_per_cell_by_load"] = self.validation_parts
            # ... and by 10 % SOC band of the model's SOC ("lo-hi": RMSE, samples)
            d["validation_rmse_mv_per_cell_by_soc"] = self.validation_by_soc
            # the model's SOC over each part: how far the prediction extrapolates the fit
            d["validation_soc_pct"] = {
                part: [float(x.min()), float(x.max())]
                for part, x in self.data.groupby("part")["soc_pct"]
            }
        d["method"] = self.method
        d["delay_s"] = self.delay_s
        d["from_log"] = dict(self.from_log)
        d["log_params"] = dict(self.log_params)
        if self.model_choice:
            d["model_choice"] = dict(self.model_choice)
        return d


@dataclass
class _Fitted:
    """What the fit phase hands to the validate phase and the report."""

    params: object  # BatteryParams
    soc0_pct: float
    v_rc0: np.ndarray | None  # initial RC voltages [V per cell]; None: at rest
    delay_s: float
    intervals_95: dict
    ocv_correction: str
    capacity_fitted: bool


def fit_battery(
    df: pd.DataFrame,
    *,
    n_series: int,
    n_parallel: int = 1,
    capacity_ah: float | None = None,
    n_rc: int = 1,
    validate_fraction: float | None = None,
    prior=None,
    source: str | None = None,
    rest_current_a: float | None = None,
    max_points: int = MAX_POINTS,
    fit_capacity: bool = False,
    method: str = "knots",
    fit_delay: bool = True,
) -> BatteryFit:
    """Fit the Thevenin pack of the module docstring to a log, phase by phase (see there)."""
    from ..battery import BatteryParams

    src = source or str(df.attrs.get("source", "log"))
    _check_options(n_series, n_parallel, method, n_rc, validate_fraction)
    prior = prior if prior is not None else BatteryParams.default()
    warnings: list[str] = []
    capacity_ah = _capacity(capacity_ah, prior, warnings)
    _check_prior_ocv(prior, src)
    # 1. read
    warnings += [str(w) for w in df.attrs.get("warnings", [])]  # the reader's (skipped, assumed)
    d, w = clean_log(df, src)
    warnings += w
    warnings += charge_check(df)
    k_split = split_index(len(d), validate_fraction, src)
    fit_part = d.iloc[:k_split].reset_index(drop=True)
    # 2. prefit
    pre = prefit(
        fit_part,
        prior,
        n_series=n_series,
        n_parallel=n_parallel,
        capacity_ah=capacity_ah,
        rest_current_a=rest_current_a,
        fit_capacity=fit_capacity,
        source=src,
        warnings=warnings,
        allow_no_rest=method == "map",  # the MAP fit estimates SOC0 (a rest only seeds it)
    )
    work = bin_log(fit_part, max_points)
    if len(work) < len(fit_part):
        warnings.append(f"{len(fit_part)} samples binned to {len(work)} for the fit")
    # 3. fit
    shape = dict(
        n_series=n_series,
        n_parallel=n_parallel,
        n_rc=n_rc,
        capacity_ah=capacity_ah,
        fit_capacity=fit_capacity,
        warnings=warnings,
    )
    if method == "map":
        fitted = _fit_by_map(prior, work, d, pre, fit_delay=fit_delay, **shape)
    else:
        fitted = _fit_by_knots(prior, work, d, pre, **shape)
    # 4. validate
    pr = predict(
        fitted.params,
        d,
        k_split,
        soc0_pct=fitted.soc0_pct,
        v_rc0=fitted.v_rc0,
        delay_s=fitted.delay_s,
        rest_current_a=pre.rest_current_a,
        # both OCV models keep the prior's shape outside the data (flat correction / affine
        # map): the fitted OCV is defined over the prior table, which a prediction may not leave
        band_pct=(float(prior.ocv_soc_pct[0]), float(prior.ocv_soc_pct[-1])),
        data_band_pct=pre.soc_band_pct,
        warnings=warnings,
    )
    # 5. report
    return _result(
        prior,
        fitted,
        pre,
        pr,
        d,
        src=src,
        n_series=n_series,
        n_parallel=n_parallel,
        validate_fraction=validate_fraction,
        method=method,
        warnings=warnings,
    )


def _result(
    prior,
    fitted: _Fitted,
    pre: Prefit,
    pr: Prediction,
    d,
    *,
    src,
    n_series,
    n_parallel,
    validate_fraction,
    method,
    warnings,
) -> BatteryFit:
    """The :class:`BatteryFit` of the phases' results."""
    bp = fitted.params
    return BatteryFit(
        r0_ohm=float(bp.r0_ohm),
        rc=[(float(r), float(tau)) for r, tau in bp.rc],
        ocv_soc_pct=np.asarray(prior.ocv_soc_pct, float),
        ocv_cell_v=np.asarray(bp.ocv_cell_v, float),
        rmse_mv_per_cell=pr.rmse_mv_per_cell,
        soc_range_pct=pr.soc_range_pct,
        soc0_pct=float(fitted.soc0_pct),
        n_series=int(n_series),
        n_parallel=int(n_parallel),
        capacity_ah=float(bp.capacity_ah) / n_parallel,  # per cell string
        ocv_correction=fitted.ocv_correction,
        intervals_95=fitted.intervals_95,
        warnings=warnings,
        source=src,
        params=bp,
        data=pr.data,
        validation_rmse_mv_per_cell=pr.validation_rmse_mv_per_cell,
        validation_parts=pr.validation_parts,
        validate_fraction=validate_fraction,
        r0_prefit_ohm=pre.r0_prefit_ohm,
        n_samples=len(d),
        capacity_fitted=bool(fitted.capacity_fitted),
        method=method,
        delay_s=float(fitted.delay_s),
        validation_by_soc=pr.validation_by_soc,
        validation_refused=pr.refused,
        notes=[f"R0 pre-fit from {pre.n_steps} current steps"]
        if pre.r0_prefit_ohm is not None
        else [],
    )


def _check_options(n_series, n_parallel, method, n_rc, validate_fraction) -> None:
    if int(n_series) < 1:
        raise InputError(f"--cells: expected a positive integer, got {n_series}")
    if int(n_parallel) < 1:
        raise InputError(f"--parallel: expected a positive integer, got {n_parallel}")
    if method not in METHODS:
        raise InputError(f"--method: expected one of {', '.join(METHODS)}, got {method!r}")
    if n_rc not in (1, 2):
        raise InputError(f"--rc: expected 1 or 2, got {n_rc}")
    if validate_fraction is not None and not (0.0 < validate_fraction < 1.0):
        raise InputError(f"--validate-fraction: expected 0 < F < 1, got {validate_fraction}")


def _capacity(capacity_ah, prior, warnings: list[str]) -> float:
    """The capacity of one cell string [Ah]: the given one, else the prior's (warned)."""
    if capacity_ah is None:
        capacity_ah = float(prior.capacity_ah)
        warnings.append(
            f"capacity not given: assumed {capacity_ah:g} Ah per cell string (the prior's); "
            "give --capacity-ah for the SOC scale"
        )
    if not (math.isfinite(capacity_ah) and capacity_ah > 0):
        raise InputError(f"--capacity-ah: expected a capacity > 0 Ah, got {capacity_ah:g}")
    return capacity_ah


def _check_prior_ocv(prior, src: str) -> None:
    soc_tab = np.asarray(prior.ocv_soc_pct, float)
    v_prior = np.asarray(prior.ocv_cell_v, float)
    if np.any(np.diff(soc_tab) <= 0) or np.any(np.diff(v_prior) <= 0):
        raise InputError(
            f"{src}: key 'battery.ocv': expected a strictly increasing OCV table "
            "(soc_pct and cell_v)"
        )


def _fit_by_knots(
    prior, work, d, pre: Prefit, *, n_series, n_parallel, n_rc, capacity_ah, fit_capacity, warnings
) -> _Fitted:
    """Phase 3, ``method="knots"``: the initial state is the prefit's."""
    model = KnotsModel(
        prior,
        n_series,
        n_parallel,
        n_rc,
        capacity_ah,
        fit_capacity,
        pre.knots,
        pre.soc0_pct,
        steady_rc=not pre.starts_rested,
    )
    bp, intervals = fit_knots(model, work, pre.r0_init_ohm, warnings)
    v_rc0 = model.v_rc0(bp, d.current_a.to_numpy()[0])
    return _Fitted(bp, pre.soc0_pct, v_rc0, 0.0, intervals, pre.ocv_correction, fit_capacity)


def _fit_by_map(
    prior,
    work,
    d,
    pre: Prefit,
    *,
    n_series,
    n_parallel,
    n_rc,
    capacity_ah,
    fit_capacity,
    fit_delay,
    warnings,
) -> _Fitted:
    """Phase 3, ``method="map"``: the initial state, the capacity and the delay are fitted."""
    coarse = bin_log(work, COARSE_POINTS)
    t_all, i_all, _ = columns(d)
    res = fit_map(
        prior,
        *columns(work),
        n_series=n_series,
        n_parallel=n_parallel,
        n_rc=n_rc,
        capacity_ah=float(capacity_ah),
        capacity_sigma=CAPACITY_SIGMA_FREE if fit_capacity else CAPACITY_SIGMA,
        soc0_guess=pre.soc0_full_pct if SOC0_FROM_FULL else pre.soc0_pct,
        starts_rested=pre.starts_rested,
        r0_init=pre.r0_init_ohm,
        q_total_ah=float(np.sum(i_all[:-1] * np.diff(t_all))) / 3600.0,
        tau_bounds=TAU_BOUNDS_S[n_rc],
        r_bounds=R_BOUNDS_OHM,
        fit_delay=fit_delay,
        t_coarse=None if len(coarse) == len(work) else columns(coarse),
        # no rest anywhere: SOC0 from a loaded voltage, a loose prior and several starts
        soc0_sigma_pct=SIGMA_SOC0_PCT if pre.has_rest else SIGMA_SOC0_NO_REST_PCT,
        soc0_starts=() if pre.has_rest else NO_REST_SOC0_STARTS_PCT,
    )
    if not pre.has_rest:
        starts = ", ".join(f"{x:g}" for x in NO_REST_SOC0_STARTS_PCT)
        warnings.append(f"the initial-SOC fit also started from {starts} % (no rest in the log)")
    warnings += map_warnings(res)
    # Q is a parameter of the MAP fit (with its prior)
    return _Fitted(
        res.params,
        res.soc0_pct,
        res.v_rc0,
        res.delay_s,
        map_intervals(res),
        map_ocv_note(res),
        capacity_fitted=True,
    )
