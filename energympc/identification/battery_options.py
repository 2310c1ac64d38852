"""What ``fit-battery`` fits with when the user leaves options out (issue 19).

Values, each from the first place that has it:

- cells: ``--cells``, else the log's (PX4 ``BAT1_N_CELLS``), else a one-line error;
- capacity of one cell string: ``--capacity-ah``, else the log's pack capacity / ``--parallel``
  (``BATT_CAPACITY``, ``BAT1_CAPACITY``), else the ``--params`` file's, else (``--fit-capacity``)
  fitted from the shipped pack's; found nowhere, a one-line error asks for ``--capacity-ah``
  (fitted blind, the capacity of a synthetic 3 Ah pack came out 2.2 Ah, outside its interval);
- the prior R0 (the start of the fit and the sag correction of a rest): the ``--params`` file's,
  else the log's per-cell internal resistance (``BAT1_R_INTERNAL``).

The log's empty and charged cell voltages (PX4's are under load, ArduPilot's the thrust
compensation range) are reported with the other settings but not used: the fit's OCV is a rest
voltage.

Model choice (``n_rc`` / ``method`` None): every candidate, 1 or 2 RC pairs x the knots or the
MAP method, is fitted on the first 1 - F of the *fitting part* and predicts the rest of that part
from its current (F the --validate-fraction, else ``INNER_FRACTION``). The held-out validation
part is never seen by the choice. Candidates that cannot fit (e.g. knots on a log with no rest)
are skipped; refused predictions (battery_validate.refusal) rank after every accepted one.
Among the rest, the one-standard-error rule (Hastie, Tibshirani & Friedman, The Elements of
Statistical Learning, 2nd ed., sec. 7.10): with e_c,k the inner prediction error of candidate c
[mV per cell] and b the lowest-MSE candidate,

    D_c = mean_k(e_c,k^2 - e_b,k^2),   SE(D_c) = sd(block means of D_c) / sqrt(B)

over ``INNER_BLOCKS`` = B contiguous blocks (a prediction's errors are correlated in time: blocks,
not samples, are the independent units); the candidates with D_c <= SE(D_c) cannot be told apart
from the best by the data, and of those the simplest wins: fewer RC pairs, then the MAP method
before knots (its OCV shape correction is penalised by a prior, the knots' is free: fewer free
parameters, and outside the band the data cover it keeps the prior's shape mapped rather than
offset), then the lower inner RMSE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .battery_input import clean_log, split_index

INNER_FRACTION = 0.3  # the share of the fitting part the choice predicts (no --validate-fraction)
INNER_BLOCKS = 10  # contiguous blocks of the inner prediction for the standard error
CANDIDATES = ((1, "knots"), (2, "knots"), (1, "map"), (2, "map"))
SIMPLER_METHOD = ("map", "knots")  # at equal RC pairs (module docstring: free parameters)


@dataclass
class Options:
    n_series: int
    capacity_ah: float  # per cell string
    fit_capacity: bool
    prior: object  # BatteryParams
    from_log: dict = field(default_factory=dict)
    log_params: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def resolve_options(
    df, *, cells, capacity_ah, n_parallel, prior, params_file, fit_capacity, src
) -> Options:
    """The module docstring's order for cells, capacity and the prior R0."""
    lp = df.attrs.get("log_params")
    if lp is None:
        from ..io.log_params import LogBatteryParams

        lp = LogBatteryParams()
    from_log, notes = {}, []
    n_series = cells
    if n_series is None:
        if lp.cells is None:
            raise InputError(
                f"{src}: the log carries no cell count (ArduPilot has no such parameter; PX4 "
                "logs BAT1_N_CELLS); give --cells N"
            )
        n_series = int(lp.cells)
        from_log["cells"] = {"value": n_series, "source": lp.sources["cells"]}
    lp = lp.with_cells(int(n_series))
    if capacity_ah is None and lp.capacity_ah is not None:
        capacity_ah = lp.capacity_ah / n_parallel
        from_log["capacity_ah"] = {"value": capacity_ah, "source": lp.sources["capacity_ah"]}
        if n_parallel > 1:
            from_log["capacity_ah"]["source"] += f" / {n_parallel} parallel strings"
    if capacity_ah is None and params_file:
        capacity_ah = float(prior.capacity_ah) / n_parallel
        notes.append(f"capacity {capacity_ah:g} Ah per cell string from {params_file}")
    if capacity_ah is None and fit_capacity:
        capacity_ah = float(prior.capacity_ah) / n_parallel
        notes.append(f"capacity fitted from the shipped pack's {capacity_ah:g} Ah (--fit-capacity)")
    if capacity_ah is None:
        # a fitted capacity misses a synthetic pack's by ~30 % outside its own 95 % interval
        # (tests/test_log_battery_params.py): the scale of the SOC axis is asked for instead
        raise InputError(
            f"{src}: no capacity in the log (BATT_CAPACITY / BAT1_CAPACITY) or a --params "
            "file; give --capacity-ah Q (one cell string, Ah)"
        )
    if not (math.isfinite(capacity_ah) and capacity_ah > 0):
        raise InputError(f"--capacity-ah: expected a capacity > 0 Ah, got {capacity_ah:g}")
    if not params_file and lp.r_internal_ohm is not None:
        prior = prior.replace(r0_ohm=float(lp.r_internal_ohm))
        from_log["r0_prior_ohm"] = {
            "value": float(lp.r_internal_ohm),
            "source": lp.sources["r_internal_ohm"] + " (the fit's starting R0)",
        }
    return Options(int(n_series), float(capacity_ah), bool(fit_capacity), prior, from_log,
                   lp.as_dict(), notes)  # fmt: skip


def choose_model(df, *, n_rc, method, validate_fraction, src, **fit_kw) -> tuple[int, str, dict]:
    """(n_rc, method, report) by the inner validation of the module docstring; ``n_rc`` or
    ``method`` given (not None) fixes that part of the choice. ``fit_kw`` go to fit_battery."""
    from .battery_fit import fit_battery

    cands = [(r, m) for r, m in CANDIDATES if n_rc in (None, r) and method in (None, m)]
    if len(cands) == 1:
        return cands[0][0], cands[0][1], {}
    d, _ = clean_log(df, src)
    k_split = split_index(len(d), validate_fraction, src)
    inner = d.iloc[:k_split].reset_index(drop=True)
    # the same proportion as the held-out test asks for: extrapolate as far, relative to the data
    f_in = validate_fraction or INNER_FRACTION
    rows, errors = [], {}
    for r, m in cands:
        row = {"rc": r, "method": m}
        try:
            f = fit_battery(inner, n_rc=r, method=m, validate_fraction=f_in,
                            source=src, **fit_kw)  # fmt: skip
        except InputError as e:
            row["skipped"] = str(e).removeprefix(f"{src}: ")
        else:
            row["inner_validation_rmse_mv_per_cell"] = f.validation_rmse_mv_per_cell
            if f.validation_refused:
                row["refused"] = f.validation_refused
            pred = f.data[f.data.part == "validate"]
            errors[(r, m)] = 1e3 * (pred.predicted_v - pred.voltage_v).to_numpy() / f.n_series
        rows.append(row)
    ok = [x for x in rows if "skipped" not in x]
    if not ok:
        raise InputError(f"{src}: no model could be fitted: {rows[0]['skipped']}")
    best, rule = one_se_choice(ok, errors)
    report = {
        "rc": best["rc"],
        "method": best["method"],
        "by": f"validation inside the fitting part (fitted on its first {100 * (1 - f_in):.0f} "
        f"%, predicting the rest): {rule}",
        "candidates": rows,
    }
    return best["rc"], best["method"], report


def one_se_choice(rows: list[dict], errors: dict) -> tuple[dict, str]:
    """(chosen row, why) of the module docstring's one-standard-error rule; ``rows`` carry
    rc, method, inner_validation_rmse_mv_per_cell[, refused], ``errors[(rc, method)]`` the
    inner prediction errors [mV per cell]. Adds the MSE excess over the best and its standard
    error to each row."""
    accepted = [x for x in rows if "refused" not in x]
    pool = accepted or rows  # every prediction refused: the least bad, said so

    def key(x):
        return (x["rc"], x["method"])

    best = min(pool, key=lambda x: x["inner_validation_rmse_mv_per_cell"])
    e_b = errors[key(best)]
    tied = []
    for x in pool:
        dsq = errors[key(x)] ** 2 - e_b**2
        excess, se = float(np.mean(dsq)), _block_se(dsq)
        x["mse_above_best_mv2_per_cell2"] = excess
        x["mse_above_best_se_mv2_per_cell2"] = se
        x["within_one_se"] = excess <= se
        if x["within_one_se"]:
            tied.append(x)
    pick = min(
        tied,
        key=lambda x: (x["rc"], SIMPLER_METHOD.index(x["method"]),
                       x["inner_validation_rmse_mv_per_cell"]),
    )  # fmt: skip
    name = f"{best['rc']} RC {best['method']}"
    if pick is best:
        why = f"{name} predicts best" + (
            f", the simplest of {len(tied)} within one standard error" if len(tied) > 1 else ""
        )
    else:
        why = (
            f"{pick['rc']} RC {pick['method']}, the simplest within one standard error of the "
            f"best ({name})"
        )
    if not accepted:
        why += "; every candidate's prediction was refused"
    return pick, why


def _block_se(x) -> float:
    """Standard error of mean(x) from the means of INNER_BLOCKS contiguous blocks (0 when x is
    too short for two blocks of two samples)."""
    n_blocks = min(INNER_BLOCKS, len(x) // 2)
    if n_blocks < 2:
        return 0.0
    edges = np.linspace(0, len(x), n_blocks + 1).astype(int)
    means = np.array([np.mean(x[a:b]) for a, b in zip(edges[:-1], edges[1:], strict=True)])
    return float(np.std(means, ddof=1) / math.sqrt(n_blocks))


def fit_with_defaults(
    df,
    *,
    cells,
    n_parallel,
    capacity_ah,
    n_rc,
    method,
    validate_fraction,
    prior,
    params_file,
    source,
    fit_capacity=False,
):
    """``fit-battery``: :func:`resolve_options`, :func:`choose_model`, then the fit on the whole
    fitting part; the BatteryFit says what came from the log and how the model was chosen."""
    from .battery_fit import fit_battery

    o = resolve_options(
        df,
        cells=cells,
        capacity_ah=capacity_ah,
        n_parallel=n_parallel,
        prior=prior,
        params_file=params_file,
        fit_capacity=fit_capacity,
        src=source,
    )
    kw = dict(n_series=o.n_series, n_parallel=n_parallel, capacity_ah=o.capacity_ah,
              prior=o.prior, fit_capacity=o.fit_capacity)  # fmt: skip
    n_rc, method, choice = choose_model(
        df, n_rc=n_rc, method=method, validate_fraction=validate_fraction, src=source, **kw
    )
    fit = fit_battery(
        df, n_rc=n_rc, method=method, validate_fraction=validate_fraction, source=source, **kw
    )
    fit.from_log, fit.log_params, fit.model_choice = o.from_log, o.log_params, choice
    fit.warnings[:0] = o.notes
    return fit
