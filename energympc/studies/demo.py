"""The demo's job (``energympc demo``): the pack current fitted from a bench recording, the
energy-aware NMPC on the fitted parameters flown over a small Pareto front of one manoeuvre, the
convex lower bound beside it, and the outputs (tables, plots, the fitted parameter file) written
to one folder, all or none (:func:`energympc.io.atomic.staged_folder`)."""

from __future__ import annotations

import time
from pathlib import Path

from ..errors import InputError


def run_demo(out: Path, *, manoeuvre: str = "relocate_2m", points: int = 5, bench=None,
             executor: str = "local", workers: int | None = None,
             progress: bool = True) -> tuple[dict, object, Path]:  # fmt: skip
    """Fit, front, bound and outputs (module docstring); returns (summary, the current fit, the
    bench recording used). ``out`` is checked by the caller (an output folder)."""
    from ..identification.current import fit_current
    from ..identification.current_samples import shipped_bench_csv
    from ..identification.paramfile import updated, write_params
    from ..io.atomic import final_paths, staged_folder, write_json
    from ..simulation.manoeuvres import get_manoeuvre
    from ..vehicle.parameters import load_params
    from .comparisons import bound_comparison
    from .executors import parse_executor
    from .point import solver_name
    from .report import write_outputs
    from .spec import StudySpec
    from .summary import json_points
    from .sweep import run_study

    t0 = time.perf_counter()
    parse_executor(executor)
    get_manoeuvre(manoeuvre)
    if points < 3:
        raise InputError(f"--points: expected an integer >= 3, got {points}")
    bench = Path(bench) if bench else shipped_bench_csv()
    params_path = out / "params_fitted.yaml"
    # the study is checked (points, limits) before the fit writes anything
    spec = StudySpec(manoeuvre=manoeuvre, points=points,
                     params_file=str(params_path)).validate("demo")  # fmt: skip
    # 1. the current fit -> a validated parameter file in the output folder
    base = load_params()
    fit = fit_current(bench, params=base)
    updates = {f"battery.{k}": v for k, v in fit.battery_section().items()}
    params = updated(base, updates, params_path)
    write_params(params, params_path, f"energympc demo (fit of {bench.name})")  # the study's input
    # 2-3. the energy-aware NMPC on one manoeuvre, a small front
    df, summary = run_study(spec, executor=executor, workers=workers, out=out,
                            study_id=f"demo-{manoeuvre}-{points}", progress=progress)  # fmt: skip
    summary["solver"] = solver_name(spec)
    summary.update(bound_comparison(spec, df, params))
    with staged_folder(out) as tmp:  # the outputs all or none (an interrupt, a failed plot)
        write_json(tmp / "fit_current.json", fit.as_dict())
        files = write_outputs(tmp, df, summary, summary["measure"])
        files["timeseries_png"] = str(runs_figure(spec, summary, tmp))
        files = final_paths(files, tmp, out)
        files["params"] = str(params_path)
        summary["files"] = files
        summary["points"] = json_points(df)
        summary["current_fit"] = {"source": str(bench), "polynomial_a": fit.a, "r2": fit.r2,
                                  "rmse_a": fit.rmse_a}  # fmt: skip
        summary["wall_s"] = time.perf_counter() - t0
        write_json(tmp / "summary.json", summary)
    return summary, fit, bench


def vs_hover(diff: float, unit: str) -> str:
    """``E - E_hover`` in words: "0.027 Wh above hover" or "0.0031 Wh below hover" (hover: the
    energy of hovering for the manoeuvre's duration)."""
    return f"{abs(diff):.3g} {unit} {'below' if diff < 0 else 'above'} hovering as long"


def runs_figure(spec, summary: dict, out: Path) -> Path:
    """Position and current over time of the tracking-only and the knee runs, side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ..io.atomic import save_figure
    from .point import base_task, simulate_point

    sc = summary["scales"]
    runs = {"tracking only": summary["tracking_only"], "knee": summary["knee"]}
    fig, ax = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
    for label, pt in runs.items():
        if pt is None:
            continue
        task = {**base_task(spec), "task_id": label, "weight": pt["weight"],
                "track_scale": sc["track_scale"], "energy_scale": sc["energy_scale"]}  # fmt: skip
        if pt["weight"] == 0.0:
            task.update(track_scale=1.0, energy_scale=1.0)
        res = simulate_point(task)[0]
        d = res.df
        pos = d[["pn_m", "pe_m", "pd_m"]].to_numpy()
        err = np.linalg.norm(pos - d[["ref_pn_m", "ref_pe_m", "ref_pd_m"]].to_numpy(), axis=1)
        ax[0].plot(d["t_s"], err, label=f"{label} (w={pt['weight']:.2f})")
        ax[1].plot(d["t_s"], -d["pd_m"], label=label)
        ax[2].plot(d["t_s"], d["current_a"], label=label, lw=0.8)
    ax[0].set_ylabel("position error [m]")
    ax[1].set_ylabel("altitude [m]")
    ax[2].set_ylabel("pack current [A]")
    ax[2].set_xlabel("t [s]")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    fig.suptitle(f"{spec.manoeuvre}: tracking-only vs knee of the front", fontsize=10)
    fig.tight_layout()
    try:
        return save_figure(out / f"{spec.manoeuvre}_timeseries.png", fig, dpi=110)
    finally:
        plt.close(fig)
