"""Pareto studies: tracking error vs battery use per manoeuvre, on the embedded NMPC (issue 5).

For one manoeuvre, a study

1. runs two *anchors* in closed loop: tracking-only (w = 0) and energy-heavy (the heaviest of
   :data:`~.sweep.HEAVY_CANDIDATES` that still reaches the target); their OCP costs over the
   horizon give the utopia/nadir scales of the normalised weighted sum
   ``J = (1 - w) J_track / track_scale + w J_energy / energy_scale`` (runtime parameters of the
   same compiled solver: nothing is rebuilt per point);
2. sweeps ``points`` weights from 0 to the energy-heavy anchor's (method ``weights``; or the
   ``weights`` given, under the same scales) or power caps ``eps`` (method ``epsilon``, below),
   each a closed-loop run of the manoeuvre on the simulator, through
   :func:`~energympc.studies.executors.run_tasks` (resumable, any executor);
3. keeps the runs that reach the target, filters the non-dominated ones (tracking RMS vs battery
   use), finds the knee, the hypervolume and the headline savings vs the tracking-only run.

Where each part lives: :mod:`.spec` (what a study runs), :mod:`.point` (one closed-loop run and
its metrics), :mod:`.sweep` (anchors, scales and the sweep), :mod:`.summary` (front, knee,
savings), :mod:`.comparisons` (the convex bound and the open-loop optimum), :mod:`.report` (the
files); this module: the entry points.

Battery use is reported in total and *above hover* (total minus the hover trim's draw over the
same time): hovering costs ~17 A whatever the controller does, so the total hides the part a
controller can change (see :mod:`energympc.studies.measures`).

Epsilon-constraint (method ``epsilon``): minimise tracking subject to the battery *power* at
every node ``I(dF_k, 0) <= eps`` [A], i.e. ``eps`` is a cap on the pack current (the per-node
rate of the charge measure, ``eps / 3.6`` mAh/s), the same at every node of every horizon of the
run; it is not a budget per horizon or per manoeuvre. Since I(dF) is increasing, it is the
throttle cap ``u_upper[2] = I^-1(eps)``, a runtime bound of the same compiled solver. The sweep
goes from no cap (the tracking-only run, p000) down to the hover current +
:data:`~.sweep.EPS_FLOOR_A` in equal steps of current, starting at the tracking-only run's peak
current. A cap on the energy of
the horizon (``NMPCConfig.energy_eps``) is *not* used: the plan meets it by dipping the thrust at
the end of the horizon, a dip the receding horizon never flies (measured on relocate_2m: 15 caps
raised the charge from 25.75 to 28.33 mAh). A power cap has no such loophole: the node the
vehicle flies next is capped like every other one. (The ``dFdiff`` term of the current, a_diff
dFdiff^2 for yaw torque, is not capped; it is < 1 % of the current on these manoeuvres.)
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from .comparisons import bound_comparison, optimum_comparison
from .point import solver_name
from .spec import StudySpec
from .summary import json_points
from .sweep import run_study


@dataclass
class ParetoResult:
    """A computed tracking/battery front.

    ``runs``: one row per sweep point (``weight``, ``eps``, ``tracking_rms_m`` [m],
    ``charge_mah`` [mAh], ``soc_used_pct`` [%], ``energy_wh`` [Wh], the same ``*_above_hover``,
    ``peak_current_a`` [A], ``reached``, ``pareto`` (on the front), solve times [ms]);
    ``summary``: the front's knee, savings at +5 % / +10 % tracking error, hypervolume,
    monotonicity (:func:`~.summary.summarise_front`), anchors and scales.

    Example::

        res = pareto_study("relocate_2m", points=3)
        res.knee["weight"], res.knee["charge_mah"]   # the knee of the front
        res.front[["tracking_rms_m", "charge_mah"]]   # the non-dominated runs
    """

    runs: pd.DataFrame
    summary: dict

    @property
    def front(self) -> pd.DataFrame:
        """The non-dominated runs, best tracking first."""
        return self.runs[self.runs["pareto"]].sort_values("tracking_rms_m")

    @property
    def knee(self) -> dict | None:
        """The knee point (``weight``, ``tracking_rms_m`` [m], the measure and its value above
        hover), or None when the front has fewer than 3 points."""
        return self.summary.get("knee")

    @property
    def measure(self) -> str:
        """Column of the battery measure (``charge_mah``, ``soc_used_pct`` or ``energy_wh``)."""
        return self.summary["measure"]


def pareto_study(manoeuvre: str, *, points: int = 5, method: str = "weights",
                 measure: str = "energy", out: str | Path | None = None,
                 executor: str = "local", workers: int | None = None, progress: bool = False,
                 **spec_fields) -> ParetoResult:  # fmt: skip
    """Sweep the energy weight (``method="weights"``) or a current cap (``"epsilon"``) of the
    energy-aware NMPC on one manoeuvre and return the front (:func:`run_study`; ``out`` makes it
    resumable). ``spec_fields``: any other :class:`StudySpec` field (``params_file``, ``mode``,
    ``nmpc`` overrides, ...). ``measure``: ``charge`` [mAh], ``soc`` [%] or ``energy`` [Wh].

    Example::

        res = pareto_study("hover", points=3, workers=2)
        print(res.knee)
    """
    spec = StudySpec(manoeuvre=manoeuvre, method=method, points=points, measure=measure,
                     **spec_fields).validate("pareto_study")  # fmt: skip
    df, summary = run_study(spec, executor=executor, workers=workers, out=out,
                            progress=progress)  # fmt: skip
    return ParetoResult(df, summary)


def run_fronts(specs: list[StudySpec], params, out: Path, *, study_id: str | None = None,
               executor: str = "local", workers: int | None = None, progress: bool = True,
               bound: bool = True, optimum: bool = True,
               optimum_nodes: int = 25) -> dict:  # fmt: skip
    """The studies of ``energympc pareto``: each spec's front (:func:`run_study`, resumable
    under ``out``), its solver, the convex bound (``bound``) and the open-loop optimum
    (``optimum``, ``optimum_nodes`` intervals) beside it, its files (:mod:`.report`); then
    ``out/summary.json``. ``params``: the vehicle at the studies' initial SOC. Returns
    ``{"studies": [summary per spec], "wall_s": [s]}``; ``study_id`` gets the manoeuvre appended
    when there are several specs."""
    from ..io.atomic import final_paths, staged_folder, write_json
    from .report import write_outputs

    t0 = time.perf_counter()
    results, frames = [], []
    for spec in specs:
        sid = None if study_id is None else (study_id if len(specs) == 1 else
                                              f"{study_id}-{spec.manoeuvre}")  # fmt: skip
        df, summary = run_study(spec, executor=executor, workers=workers, out=out, study_id=sid,
                                progress=progress)  # fmt: skip
        summary["solver"] = solver_name(spec)
        summary["v_min_cell"] = float(params.battery["v_min_cell_v"])
        summary["initial_soc_pct"] = float(params.battery["initial_soc_pct"])
        if bound:
            summary.update(bound_comparison(spec, df, params))
        if optimum:
            summary.update(optimum_comparison(spec, df, params, nodes=optimum_nodes))
        summary["points"] = json_points(df)
        results.append(summary)
        frames.append(df)
    wall = time.perf_counter() - t0
    with staged_folder(out) as tmp:  # the files all or none; the runs' store stays in out
        for df, summary in zip(frames, results, strict=True):
            files = write_outputs(tmp, df, summary, summary["measure"])
            summary["files"] = final_paths(files, tmp, out)
        write_json(tmp / "summary.json", {"studies": results, "wall_s": wall})
    return {"studies": results, "wall_s": wall}
