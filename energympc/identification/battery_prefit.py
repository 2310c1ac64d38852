"""The prefit phase of :func:`~.battery_fit.fit_battery`: where the non-linear fit starts, and
within which bounds.

1. Initial SOC: the first rest (|I| <= the rest threshold for >= ``MIN_REST_S``) through the
   prior OCV curve, corrected by the charge drawn before it (coulomb counting, zero-order hold);
   a log with no rest (``allow_no_rest``: a method that fits SOC0) starts from its first
   ``NO_REST_S`` sag-corrected with the prior R0.
2. OCV correction layout over the SOC band the fitting part covers: one knot per
   ``WIDE_SOC_PCT`` (at most ``MAX_KNOTS``), a single offset over a narrow band.
3. R0, linear: at current steps (|dI| >= ``STEP_FRACTION`` of the current span, too fast for
   the RC pairs to move), R0_pack = -dV/dI (median), R0 = R0_pack n_p / n_s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .battery_input import columns

MIN_REST_S = 1.0
NO_REST_S = 5.0  # without a rest, the initial OCV is read from this much of the log's start
STEP_FRACTION = 0.2  # a "step" moves the current by >= 20 % of the log's current span
WIDE_SOC_PCT = 15.0  # one OCV knot per this much covered SOC (1 knot = an offset)
MAX_KNOTS = 6
TAU_BOUNDS_S = {1: ((0.5, 2000.0),), 2: ((0.2, 60.0), (20.0, 3000.0))}
R_BOUNDS_OHM = (1e-5, 1.0)


def find_rest(t, i, rest_current_a: float, min_rest_s: float = MIN_REST_S):
    """(start, stop) indices of the first run of |I| <= rest_current_a lasting >= min_rest_s."""
    quiet = np.abs(i) <= rest_current_a
    k = 0
    n = len(i)
    while k < n:
        if not quiet[k]:
            k += 1
            continue
        j = k
        while j + 1 < n and quiet[j + 1]:
            j += 1
        if t[j] - t[k] >= min_rest_s and j > k:
            return k, j + 1
        k = j + 1
    return None


def r0_prefit(t, v, i, n_s: int, n_p: int) -> tuple[float | None, int]:
    """Linear R0 per cell from current steps: R0_pack = -dV/dI over one sample (median)."""
    di, dv = np.diff(i), np.diff(v)
    span = np.ptp(i)
    if span <= 0:
        return None, 0
    steps = np.abs(di) >= STEP_FRACTION * span
    r = -dv[steps] / di[steps]
    r = r[np.isfinite(r) & (r > 0)]
    if r.size == 0:
        return None, 0
    return float(np.median(r)) * n_p / n_s, int(r.size)


def soc_from_ocv(v_cell: float, soc_tab, v_tab) -> float:
    """Inverse of the (monotone) prior OCV table, clipped to its range."""
    return float(np.interp(v_cell, v_tab, soc_tab))


@dataclass
class Prefit:
    """Starting point of the fit (module docstring, steps 1-3)."""

    rest_current_a: float  # the rest threshold [A]
    soc0_pct: float  # initial SOC from the first rest through the prior OCV
    soc0_full_pct: float  # ... through the prior curve shifted to v_max_cell_v (MAP prior mean)
    starts_rested: bool  # the rest opens the log (else the RC pairs start in steady state)
    soc_band_pct: tuple[float, float]  # SOC band of the fitting part (nominal capacity)
    knots: np.ndarray  # SOC [%] of the OCV-correction knots (one: an offset)
    ocv_correction: str
    r0_prefit_ohm: float | None
    n_steps: int
    r0_init_ohm: float
    has_rest: bool = True  # a rest anywhere in the fitting part (else SOC0 from a loaded start)


def prefit(
    fit_part,
    prior,
    *,
    n_series: int,
    n_parallel: int,
    capacity_ah: float,
    rest_current_a: float | None,
    fit_capacity: bool,
    source: str,
    warnings: list[str],
    allow_no_rest: bool = False,
) -> Prefit:
    """Steps 1-3 of the module docstring on the fitting part; appends to ``warnings``."""
    q_pack = capacity_ah * n_parallel
    thr = rest_current_a if rest_current_a is not None else max(0.5, 0.05 * q_pack)
    t_f, i_f, v_f = columns(fit_part)
    soc0, soc0_full, rest_start = _initial_soc(
        t_f, i_f, v_f, prior, n_series, n_parallel, q_pack, thr, source, warnings, allow_no_rest
    )
    # without a rest SOC0 is a rough start the fit moves: no warning on the band it implies
    lo, hi, knots, corr_name = _ocv_layout(
        t_f, i_f, soc0, q_pack, np.asarray(prior.ocv_soc_pct, float), fit_capacity,
        warnings if rest_start >= 0 else [],
    )  # fmt: skip
    r0_lin, n_steps = r0_prefit(t_f, v_f, i_f, n_series, n_parallel)
    r0_init = r0_lin if r0_lin is not None else float(prior.r0_ohm)
    if r0_lin is None:
        warnings.append("no current step in the log: R0 starts from the prior")
    r0_init = float(np.clip(r0_init, 2 * R_BOUNDS_OHM[0], 0.5 * R_BOUNDS_OHM[1]))
    return Prefit(
        thr,
        soc0,
        soc0_full,
        rest_start == 0,
        (lo, hi),
        knots,
        corr_name,
        r0_lin,
        n_steps,
        r0_init,
        has_rest=rest_start >= 0,
    )


def _initial_soc(
    t_f, i_f, v_f, prior, n_series, n_parallel, q_pack, thr, source, warnings, allow_no_rest
):
    """(SOC0 through the prior OCV, SOC0 through the prior shifted to full charge, index where
    the rest starts, -1 without one): step 1 of the module docstring."""
    soc_tab = np.asarray(prior.ocv_soc_pct, float)
    v_prior = np.asarray(prior.ocv_cell_v, float)
    rest = find_rest(t_f, i_f, thr)
    if rest is None:
        if not allow_no_rest:
            raise InputError(
                f"{source}: field 'current_a': no rest period (|current| <= {thr:.2g} A for >= "
                f"{MIN_REST_S:g} s) to fix the OCV and the initial SOC of --method knots (--method "
                "map, the default's choice for such logs, fits the initial SOC)"
            )
        return _loaded_soc(t_f, i_f, v_f, prior, n_series, n_parallel, thr, warnings)
    a, b = rest
    tail = slice(max(a, b - max(3, (b - a) // 2)), b)  # the settled end of the rest
    v_rest_cell = float(np.median(v_f[tail])) / n_series
    i_rest = float(np.median(i_f[tail]))
    soc_rest = soc_from_ocv(v_rest_cell + i_rest * prior.r0_ohm / n_parallel, soc_tab, v_prior)
    # charge drawn from the log start to the rest (zero-order hold of the current)
    dt = np.diff(t_f)
    q_before_ah = float(np.sum(i_f[: tail.stop - 1] * dt[: tail.stop - 1])) / 3600.0
    soc0 = soc_rest + 100.0 * q_before_ah / q_pack
    if soc0 > 100.0 + 1e-6:
        warnings.append(f"initial SOC from the rest {soc0:.1f} % > 100 %: clipped to 100 %")
        soc0 = 100.0
    if v_rest_cell > v_prior[-1] or v_rest_cell < v_prior[0]:
        warnings.append(
            f"rested voltage {v_rest_cell:.3f} V/cell is outside the prior OCV table "
            f"[{v_prior[0]:.3f}, {v_prior[-1]:.3f}] V: check --cells"
        )
    where = "start of the log" if a == 0 else f"t = {t_f[a]:.1f} s"
    warnings.append(
        f"initial SOC {soc0:.1f} % assumed from the rested voltage {v_rest_cell:.3f} V/cell "
        f"({where}, {b - a} samples at |I| <= {thr:.2g} A) through the prior OCV curve, then "
        f"coulomb counting with Q = {q_pack:g} Ah"
    )
    if a > 0 and q_before_ah > 0.01 * q_pack:
        warnings.append(
            "the rest follows a load: RC relaxation may bias the initial SOC (log a rest "
            "before the first load)"
        )
    # the same rest through the prior curve shifted to the pack's full-charge voltage (the MAP
    # fit's prior mean of the initial SOC: the prior curve's level need not be the pack's)
    shift = float(prior.v_max_cell_v) - float(v_prior[-1])
    soc_rest_full = soc_from_ocv(
        v_rest_cell + i_rest * prior.r0_ohm / n_parallel, soc_tab, v_prior + shift
    )
    soc0_full = min(100.0, soc_rest_full + 100.0 * q_before_ah / q_pack)
    return soc0, soc0_full, a


def _loaded_soc(t_f, i_f, v_f, prior, n_series, n_parallel, thr, warnings):
    """(SOC0, SOC0 through the prior shifted to full charge, -1) of a log with no rest: the
    first NO_REST_S of voltage, sag-corrected with the prior R0 (OCV = V/n_s + I R0 / n_p),
    through the prior curve. Only a starting point and the prior mean of a fitted SOC0: the
    RC sag and the prior's R0 bias it."""
    soc_tab = np.asarray(prior.ocv_soc_pct, float)
    v_prior = np.asarray(prior.ocv_cell_v, float)
    head = t_f <= t_f[0] + NO_REST_S
    v_oc = float(np.median(v_f[head] / n_series + i_f[head] * prior.r0_ohm / n_parallel))
    soc0 = soc_from_ocv(v_oc, soc_tab, v_prior)
    shift = float(prior.v_max_cell_v) - float(v_prior[-1])
    soc0_full = soc_from_ocv(v_oc, soc_tab, v_prior + shift)
    warnings.append(
        f"no rest period (|I| <= {thr:.2g} A for >= {MIN_REST_S:g} s): the initial SOC is "
        f"fitted with the other parameters, starting from {soc0_full:.1f} % (the first "
        f"{NO_REST_S:g} s sag-corrected with the prior R0, through the prior OCV)"
    )
    return soc0, soc0_full, -1


def _ocv_layout(t_f, i_f, soc0, q_pack, soc_tab, fit_capacity, warnings):
    """(SOC band lo, hi [%], knots [%], description) of the OCV correction: step 2."""
    dt = np.diff(t_f)
    soc_f = soc0 - 100.0 * np.concatenate([[0.0], np.cumsum(i_f[:-1] * dt)]) / 3600.0 / q_pack
    lo, hi = float(soc_f.min()), float(soc_f.max())
    if lo < soc_tab[0]:
        warnings.append(f"SOC falls to {lo:.1f} %, below the OCV table: check --capacity-ah")
    n_knots = int(min(MAX_KNOTS, max(1, round((hi - lo) / WIDE_SOC_PCT))))
    if fit_capacity:
        # a free OCV shape absorbs any stretch of the SOC axis: with the capacity fitted, the
        # prior's shape is kept (offset only) and the capacity is read from its slope
        n_knots = 1
        warnings.append(
            "capacity fitted: the OCV is the prior curve with an offset, and the capacity is "
            "what makes the measured voltage follow its shape (a current-sensor gain error "
            "looks the same)"
        )
    knots = np.linspace(lo, hi, n_knots) if n_knots > 1 else np.array([0.5 * (lo + hi)])
    corr_name = (
        "offset of the prior OCV (narrow SOC band)"
        if n_knots == 1
        else f"piecewise-linear correction of the prior OCV on {n_knots} knots "
        f"({lo:.0f}-{hi:.0f} % SOC)"
    )
    if n_knots == 1 and not fit_capacity:
        warnings.append(
            f"the fitting part covers {hi - lo:.1f} % SOC only: the OCV is the prior curve "
            "with a fitted offset"
        )
    return lo, hi, knots, corr_name
