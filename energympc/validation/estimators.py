"""The battery estimators against simulated truth (issue 19, "It must show" 1):
``energympc estimate --monte-carlo N``.

Draw k (seed S + k) is :func:`energympc.simulation.battery_draws.battery_draw`: the shipped pack
(``tvc2.yaml``) as the estimators know it, the real pack off by capacity x U(0.85, 1.15) and R0 x
U(0.7, 2), a flight-like current profile at the vehicle's hover current, measured by the power
module (10 mV and 0.3 A noise, a current bias U(-1, 1) A, 10 Hz, quantised). The EKF and the
ArduPilot-style estimator start from the draw's initial SOC guess (the truth +- up to 25 %), the
PX4-style one from its own documented rule (the first sample's voltage), as in
``tests/test_estimation.py``.

Per draw and estimator:

- ``soc_rmse_after_60s_pct``: RMS of SOC - SOC_true over the samples at least 60 s after the
  first;
- ``remaining_time_error_pct`` = 100 (t_est - t_true) / t_true at the first sample whose true SOC
  is at or below 50 %: t_est the estimator's remaining hover time to the reserve
  (:func:`energympc.estimation.remaining.remaining_from_estimate`: its SOC and capacity, the
  measured hover current I_hover + b corrected by its bias estimate), t_true = (SOC_true - R) /
  100 x Q_true x 3600 / I_hover of the real pack.

Summaries are the median, 95th percentile (linear) and maximum over the draws (of |error| for the
remaining time). Targets: the EKF's SOC RMSE <= 1 % on every draw and its mean <= 0.5 x the
PX4-style baseline's on the same draws; its remaining-time error within 3 % on every draw.

With a ``store`` file each finished draw is kept at once (atomically); a rerun with the same
settings and the same estimator code takes the stored draws and runs the rest, so the result
is the same whether it ran in one go or was resumed.
"""

from __future__ import annotations

import hashlib
import json
import math
from concurrent.futures import ProcessPoolExecutor
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import InputError

AFTER_S = 60.0
CROSSING_SOC_PCT = 50.0
NAMES = ("ekf", "px4", "ardupilot")
SOC_RMSE_LIMIT_PCT, RATIO_LIMIT, REMAINING_LIMIT_PCT = 1.0, 0.5, 3.0
_CODE = ("estimation/common.py", "estimation/model.py", "estimation/ekf.py", "estimation/px4.py",
         "estimation/ardupilot.py", "estimation/remaining.py", "simulation/battery_draws.py",
         "simulation/sensors.py", "validation/estimators.py", "battery/thevenin.py")  # fmt: skip


@lru_cache(maxsize=1)
def _setup():
    from ..battery import BatteryParams
    from ..simulation.battery_draws import hover_current_a
    from ..vehicle.parameters import load_params

    p = load_params()
    return BatteryParams.from_params(p), hover_current_a(p)


def draw_record(seed: int, reserve_pct: float) -> dict:
    """The figures of the module docstring for draw ``seed``."""
    from ..estimation import ESTIMATORS, run
    from ..estimation.remaining import remaining_from_estimate, remaining_time_s
    from ..simulation.battery_draws import battery_draw

    bp, hover_a = _setup()
    d = battery_draw(seed, bp, hover_a)
    s = d.samples
    t = s["t_s"].to_numpy(float)
    true_soc = s["true_soc_pct"].to_numpy(float)
    after = t >= t[0] + AFTER_S
    k = int(np.argmax(true_soc <= CROSSING_SOC_PCT))
    t_true = remaining_time_s(float(true_soc[k]), reserve_pct, d.truth_pack.capacity_ah, hover_a)
    out = {}
    for name in NAMES:
        guess = None if name == "px4" else d.initial_soc_guess_pct
        table = run(ESTIMATORS[name](bp, initial_soc_pct=guess), s)
        err = table["soc_pct"].to_numpy(float)[after] - true_soc[after]
        t_est = remaining_from_estimate(table.iloc[k], bp, hover_a + d.current_bias_a,
                                        reserve_pct)  # fmt: skip
        out[name] = {
            "soc_rmse_after_60s_pct": float(np.sqrt(np.mean(err**2))),
            "remaining_time_s": float(t_est),
            "remaining_time_error_pct": float(100.0 * (t_est - t_true) / t_true),
        }
    return {
        "seed": int(seed), "true_initial_soc_pct": float(d.truth_pack.initial_soc_pct),
        "initial_soc_guess_pct": float(d.initial_soc_guess_pct),
        "capacity_scale": float(d.truth_pack.capacity_ah / bp.capacity_ah),
        "r0_scale": float(d.truth_pack.r0_ohm / bp.r0_ohm),
        "current_bias_a": float(d.current_bias_a),
        "flight_s": float(t[-1] - t[0]), "t_at_50pct_s": float(t[k]),
        "true_remaining_time_s": float(t_true), "estimators": out,
    }  # fmt: skip


def _fingerprint(reserve_pct: float) -> str:
    """Settings and estimator code the stored draws were computed with."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256(json.dumps({"reserve_pct": reserve_pct, "after_s": AFTER_S}).encode())
    for rel in _CODE:
        h.update((root / rel).read_bytes())
    h.update((root / "data" / "tvc2.yaml").read_bytes())
    return h.hexdigest()[:16]


def _load(store: Path | None, key: str) -> dict:
    if store is None or not store.exists():
        return {}
    try:
        data = json.loads(store.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise InputError(f"{store}: not a Monte Carlo store of energympc estimate (unreadable "
                         "JSON); remove it or choose another --out") from None  # fmt: skip
    if not isinstance(data, dict) or data.get("fingerprint") != key:
        return {}  # other settings or estimator code: start again
    return {int(r["seed"]): r for r in data.get("draws", [])}


def _save(store: Path | None, key: str, done: dict) -> None:
    if store is not None:
        from ..io.atomic import write_json

        write_json(store, {"fingerprint": key, "draws": [done[s] for s in sorted(done)]})


def _stats(values) -> dict:
    x = np.asarray(values, float)
    # rms: the figure pooled over the draws (each draw weighted alike): for the SOC RMSEs, the
    # RMSE of all the draws' samples together
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)),
            "max": float(np.max(x)), "mean": float(np.mean(x)),
            "rms": float(np.sqrt(np.mean(x**2)))}  # fmt: skip


def summarise(records: list, reserve_pct: float) -> dict:
    """The JSON of ``estimate --monte-carlo``: per-estimator summaries and the targets."""
    per = {}
    for name in NAMES:
        rmse = [r["estimators"][name]["soc_rmse_after_60s_pct"] for r in records]
        rem = [r["estimators"][name]["remaining_time_error_pct"] for r in records]
        rem_stats = {**_stats(np.abs(rem)), "signed_median": float(np.median(rem))}
        per[name] = {"soc_rmse_after_60s_pct": _stats(rmse), "remaining_time_error_pct": rem_stats}
    ekf, px4 = per["ekf"], per["px4"]
    ratio = ekf["soc_rmse_after_60s_pct"]["mean"] / px4["soc_rmse_after_60s_pct"]["mean"]

    def target(name, figure, value, limit):
        return {"estimator": name, "figure": figure, "value": float(value), "limit": limit,
                "holds": bool(value <= limit)}  # fmt: skip

    targets = []
    for name in NAMES:
        f = per[name]
        rmse_max, rem_max = f["soc_rmse_after_60s_pct"]["max"], f["remaining_time_error_pct"]["max"]
        targets.append(target(name, "soc_rmse_after_60s_pct (every draw)", rmse_max,
                              SOC_RMSE_LIMIT_PCT))  # fmt: skip
        targets.append(target(name, "|remaining_time_error_pct| (every draw)", rem_max,
                              REMAINING_LIMIT_PCT))  # fmt: skip
        targets.append(
            target(
                name,
                "soc_rmse_after_60s_pct (pooled over the draws)",
                f["soc_rmse_after_60s_pct"]["rms"],
                SOC_RMSE_LIMIT_PCT,
            )
        )
        targets.append(
            target(
                name,
                "remaining_time_error_pct (RMS over the draws)",
                f["remaining_time_error_pct"]["rms"],
                REMAINING_LIMIT_PCT,
            )
        )
    targets.append(target("ekf", "mean soc_rmse_after_60s_pct ekf / px4", ratio, RATIO_LIMIT))
    seeds = [r["seed"] for r in records]
    return {
        "monte_carlo": {"draws": len(records), "seeds": [min(seeds), max(seeds)],
                        "reserve_pct": reserve_pct, "after_s": AFTER_S,
                        "remaining_time_at_true_soc_pct": CROSSING_SOC_PCT,
                        "draw": "energympc.simulation.battery_draws.battery_draw (module "
                                "docstring of energympc/validation/estimators.py)"},
        "estimators": per, "targets": targets,
        "targets_hold": {"ekf": all(x["holds"] for x in targets if x["estimator"] == "ekf")},
    }  # fmt: skip


def monte_carlo(n: int, seed: int = 0, *, reserve_pct: float = 20.0, jobs: int = 1,
                store: str | Path | None = None, progress=None) -> dict:  # fmt: skip
    """Draws ``seed`` .. ``seed + n - 1`` (module docstring); ``jobs`` worker processes;
    ``progress(done, n)`` after each draw. Returns :func:`summarise` with the records."""
    if not (isinstance(n, int) and n >= 1):
        raise InputError(f"--monte-carlo: expected a number of draws >= 1, got {n!r}")
    if not (math.isfinite(reserve_pct) and 0.0 <= reserve_pct < CROSSING_SOC_PCT):
        raise InputError(f"--reserve-pct: expected a SOC reserve in [0, {CROSSING_SOC_PCT:g}) % "
                         f"(the remaining time is taken at {CROSSING_SOC_PCT:g} %), got "
                         f"{reserve_pct:g}")  # fmt: skip
    store = Path(store) if store is not None else None
    key = _fingerprint(float(reserve_pct))
    seeds = list(range(seed, seed + n))
    done = {s: r for s, r in _load(store, key).items() if s in seeds}
    todo = [s for s in seeds if s not in done]

    def finished(rec):
        done[rec["seed"]] = rec
        _save(store, key, done)
        if progress:
            progress(len(done), n)

    if jobs > 1 and len(todo) > 1:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            for rec in ex.map(draw_record, todo, [float(reserve_pct)] * len(todo)):
                finished(rec)
    else:
        for s in todo:
            finished(draw_record(s, float(reserve_pct)))
    records = [done[s] for s in seeds]
    return {**summarise(records, float(reserve_pct)), "draws": records}


def write_monte_carlo(result: dict, folder: str | Path) -> list[Path]:
    """``estimate_monte_carlo.json`` (the summary with every draw) and
    ``estimate_monte_carlo_draws.csv`` (one row per draw and estimator), all or none."""
    import pandas as pd

    from ..io.atomic import final_paths, staged_folder, write_csv, write_json

    rows = []
    for r in result["draws"]:
        base = {k: v for k, v in r.items() if k != "estimators"}
        rows += [{**base, "estimator": n, **f} for n, f in r["estimators"].items()]
    with staged_folder(folder) as tmp:
        paths = [
            write_json(Path(tmp) / "estimate_monte_carlo.json", result),
            write_csv(Path(tmp) / "estimate_monte_carlo_draws.csv", pd.DataFrame(rows)),
        ]
    return final_paths(paths, tmp, folder)
