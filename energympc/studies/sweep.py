"""The sweep of a Pareto study (:mod:`energympc.studies.pareto`): the anchors, their utopia/nadir
scales, then the points of the front as closed-loop runs (:func:`run_study`), resumable through
:mod:`.store` on any executor (:mod:`.executors`).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..limits import check_run_size
from .measures import MEASURES
from .point import base_task, controller_for, manoeuvre_for, params_for, run_point
from .spec import StudySpec
from .summary import brief, summarise_front

EPS_FLOOR_A = 2.0  # the last power cap is the hover current + this [A] (keeps altitude control)
HEAVY_CANDIDATES = (0.5, 0.35, 0.25, 0.15)  # energy-heavy anchor tries, heaviest first


def _positive(x, fallback):
    """``x`` if it is a positive number, else ``fallback`` (a scale must be > 0)."""
    return float(x) if x is not None and math.isfinite(x) and x > 0 else float(fallback)


def provisional_scales(track_row: dict, spec: StudySpec, params) -> dict:
    """Scales for the energy-heavy anchor, from the tracking-only run alone: its horizon
    tracking cost, and its horizon battery use *above hover* (the part that can change)."""
    from ..ocp import NMPCConfig
    from .measures import hover_use

    horizon_s = NMPCConfig.from_constraints(**spec.nmpc).horizon_s
    hov = hover_use(params, horizon_s)[MEASURES[spec.measure]]
    jt, je = track_row.get("ocp_track_mean"), track_row.get("ocp_energy_mean")
    if jt is None or je is None:
        return {"track_scale": 1.0, "energy_scale": 1.0}
    return {"track_scale": _positive(jt, 1.0), "energy_scale": _positive(je - hov, 1e-3 * je)}


def scales_from_anchors(track_row: dict, heavy_row: dict) -> dict:
    """Utopia/nadir of the horizon costs: tracking-only gives (J_t utopia, J_e nadir), the
    energy-heavy run (J_t nadir, J_e utopia); the scales are the nadir - utopia ranges."""
    jt_u, je_n = track_row.get("ocp_track_mean"), track_row.get("ocp_energy_mean")
    jt_n, je_u = heavy_row.get("ocp_track_mean"), heavy_row.get("ocp_energy_mean")
    if None in (jt_u, je_n, jt_n, je_u):  # a controller without horizon costs (PID)
        return {"track_scale": 1.0, "energy_scale": 1.0, "energy_utopia": None,
                "energy_nadir": None}  # fmt: skip
    return {
        "track_scale": _positive(jt_n - jt_u, max(abs(jt_u), 1e-9)),
        "energy_scale": _positive(je_n - je_u, max(abs(je_n) * 1e-3, 1e-12)),
        "track_utopia": jt_u, "track_nadir": jt_n, "energy_utopia": je_u, "energy_nadir": je_n,
    }  # fmt: skip


def equivalent_weight(w: float, old: dict, new: dict) -> float:
    """Weight giving, under scales ``new``, the same energy/tracking ratio as ``w`` under ``old``
    (the OCP is then the same up to a constant factor)."""
    rho = (w / old["energy_scale"]) / ((1.0 - w) / old["track_scale"])
    r = rho * new["energy_scale"] / new["track_scale"]
    return float(r / (1.0 + r))


def _usable(row: dict) -> bool:
    return bool(row.get("reached")) and not row.get("failures") and not row.get("ground_contact")


def run_study(
    spec: StudySpec,
    *,
    executor: str = "local",
    workers: int | None = None,
    out: str | Path | None = None,
    study_id: str | None = None,
    progress: bool = True,
    on_result=None,
) -> tuple[pd.DataFrame, dict]:
    """Anchors, then the sweep; (one row per sweep run, summary). Resumable under ``out``.

    1. ``p000``: tracking-only (w = 0), the baseline of the headline savings;
    2. energy-heavy candidates (:data:`HEAVY_CANDIDATES` under provisional scales), run in
       parallel: the heaviest that still reaches the target without a solver failure is the
       energy-heavy anchor (heavier weights let the vehicle sag or drop);
    3. scales = nadir - utopia of the anchors' horizon costs; the sweep spans the tracking-only
       point to the energy-heavy anchor: ``points`` weights evenly spaced in the normalised
       weight. Method ``epsilon`` needs no energy-heavy anchor (step 2 is skipped): power caps
       from the tracking-only run's peak current down to hover + EPS_FLOOR_A
       (:func:`epsilon_value`).
    """
    from .executors import executor_session, parse_executor
    from .store import ResultStore

    spec.validate()
    parse_executor(executor)
    man = manoeuvre_for(spec.manoeuvre, spec.manoeuvres_file)  # unknown id -> InputError, early
    check_run_size(man.duration_s, 200.0, 50.0, f"pareto: manoeuvre '{spec.manoeuvre}'")
    params = params_for(spec.params_file, spec.initial_soc_pct)
    t0 = time.perf_counter()
    store = None
    if out is not None:
        sid = study_id or f"{spec.manoeuvre}-{spec.method}-{spec.measure}-{spec.points}"
        store = ResultStore(out, sid, spec.definition())
    base = base_task(spec)
    # Build (compile) the controller once here: forked pool workers inherit it, dask workers
    # load the compiled library from the codegen cache instead of rebuilding it.
    controller_for(base, params)
    common = dict(executor=executor, workers=workers, store=store, progress=progress,
                  on_result=on_result)  # fmt: skip
    with executor_session(executor, workers):
        track, heavy, scales, rows, n_anchor_runs = _sweep(spec, base, params, common)
    df = pd.DataFrame(rows)
    summary = summarise_front(df, spec)
    if spec.method == "budget":
        summary["budget_front"] = budget_front(df)
    summary["scales"] = scales
    summary["anchors"] = {"tracking_only": brief(track), "energy_heavy": brief(heavy)}
    summary["n_runs_total"] = len(df) + n_anchor_runs
    summary["wall_s"] = time.perf_counter() - t0
    summary["study_id"] = store.study_id if store else None
    return df, summary


def _sweep(spec: StudySpec, base: dict, params, common: dict):
    """Anchors then sweep (see :func:`run_study`)."""
    from .executors import run_tasks

    (track,) = _ok(run_tasks(run_point, [{**base, "task_id": "p000", "kind": "sweep",
                                          "weight": 0.0}], desc="anchor", **common))  # fmt: skip
    prov = provisional_scales(track, spec, params)
    n_anchor_runs = 0
    if spec.method in ("epsilon", "budget") and spec.controller != "nmpc":
        raise InputError(f"pareto: method '{spec.method}' needs the nmpc controller")
    if spec.controller == "nmpc" and spec.method == "weights":
        cands = [{**base, "task_id": f"anchor-{i}", "kind": "anchor", "weight": w, **prov}
                 for i, w in enumerate(HEAVY_CANDIDATES)]  # fmt: skip
        # heaviest first, one batch per round of workers: stop at the first usable batch
        from .executors import default_workers

        batch = max(1, min(common["workers"] or default_workers(), len(cands)))
        heavy = None
        for k in range(0, len(cands), batch):
            got = _ok(run_tasks(run_point, cands[k : k + batch], desc="anchors", **common))
            n_anchor_runs += len(got)
            usable = [r for r in got if _usable(r)]
            if usable:
                heavy = usable[0]
                break
        heavy = heavy or got[-1]
    else:  # epsilon, budget (need no weights) or a controller without energy weights (PID)
        heavy = track
    scales = scales_from_anchors(track, heavy)
    scales["heavy_anchor_weight_provisional"] = heavy["weight"]
    scales["heavy_anchor_reached"] = _usable(heavy)
    w_end = equivalent_weight(heavy["weight"], prov, scales) if heavy is not track else 0.95
    scales["heavy_anchor_weight"] = w_end
    sweep = np.asarray(spec.weights) if spec.weights else np.linspace(0.0, w_end, spec.points)
    tasks = []
    for i, w in enumerate(sweep):
        if i == 0:
            continue  # p000 is the tracking-only anchor already run
        t = {
            **base,
            "task_id": f"p{i:03d}",
            "kind": "sweep",
            "track_scale": scales["track_scale"],
            "energy_scale": scales["energy_scale"],
        }
        if spec.method == "weights":
            t["weight"] = float(w)
        elif spec.method == "budget":
            t["weight"] = 0.0
            t["budget_wh"] = budget_value(i, len(sweep), track, spec, params)
        else:
            t["weight"] = 0.0
            t["eps"] = epsilon_value(i, len(sweep), track, params)
        tasks.append(t)
    rows = [track] + _ok(run_tasks(run_point, tasks, desc=spec.manoeuvre, **common))
    return track, heavy, scales, rows, n_anchor_runs


def epsilon_value(i: int, n: int, track_row: dict, params) -> float | None:
    """Power cap [A] of point ``i`` of ``n``: none for i = 0 (tracking only), then equal steps
    from the tracking-only run's peak current down to the hover current + EPS_FLOOR_A."""
    from .measures import hover_use

    if i == 0:
        return None
    lo = hover_use(params, 1.0)["hover_current_a"] + EPS_FLOOR_A
    hi = max(float(track_row["peak_current_a"]), lo)
    return float(hi - (hi - lo) * i / (n - 1))


def budget_value(i: int, n: int, track_row: dict, spec: StudySpec, params) -> float:
    """Energy budget [Wh] of point ``i`` of ``n`` (i >= 1; p000 is the tracking-only run, no
    budget): equal steps from the tracking-only run's energy down to the open-loop optimum's
    (:func:`~.comparisons.cached_optimum`, 25 intervals) at i = n - 1."""
    from .comparisons import cached_optimum

    man = manoeuvre_for(spec.manoeuvre, spec.manoeuvres_file)
    soc = float(params.battery["initial_soc_pct"])
    lo = cached_optimum(man, params, soc, 25)["energy_wh"]
    hi = float(track_row["energy_wh"])
    if lo is None:
        raise InputError(f"pareto: method 'budget': the open-loop optimum of "
                         f"'{spec.manoeuvre}' found no feasible point")  # fmt: skip
    lo = min(float(lo), hi)
    return float(hi - (hi - lo) * i / (n - 1))


def budget_front(df: pd.DataFrame) -> dict:
    """The budget sweep's front: the points by budget (p000, no budget, last), and whether the
    tracking RMS never rises as the budget grows (``monotone``; ``rms_rises``: the rises [m])."""
    by = df.assign(_b=df["budget_wh"].fillna(np.inf)).sort_values("_b")
    rms = by["tracking_rms_m"].to_numpy(float)
    rises = [float(d) for d in np.diff(rms) if d > 0.0]
    return {"monotone": not rises, "rms_rises_m": rises,
            "budget_wh": [None if not np.isfinite(b) else float(b) for b in by["_b"]],
            "energy_used_wh": by["energy_wh"].astype(float).tolist(),
            "tracking_rms_m": rms.tolist(),
            "budget_held": [None if h is None or h != h else bool(h)
                            for h in by["budget_held"]]}  # fmt: skip


def _ok(rows: list[dict]) -> list[dict]:
    bad = [r for r in rows if "error" in r]
    if bad:
        raise RuntimeError(f"study run {bad[0]['task_id']} failed: {bad[0]['error']}")
    return rows
