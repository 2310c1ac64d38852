"""Pareto study of tracking error vs battery use per manoeuvre, on the energy-aware embedded NMPC.

For each manoeuvre: a tracking-only and an energy-heavy anchor run give the utopia/nadir scales,
then ``--points`` closed-loop runs sweep the energy weight (``--method weights``) or a power cap
(``--method epsilon``: minimise tracking s.t. the pack current <= eps [A] at every node, a
throttle cap; no energy-heavy anchor is needed). Writes, under ``--out``, ``<id>_runs.csv`` (one
row per run), ``<id>_front.png``, ``<id>_summary.md`` and ``summary.json``; the runs themselves
are stored as they finish under ``<out>/<study-id>/`` so that an interrupted study resumes where
it stopped.
A sweep file (``--sweep studies/relocate_climb.yaml``) holds the same settings; flags override it.
"""

from __future__ import annotations

import math
import sys

from ..errors import InputError
from ._common import (
    add_battery_estimate_argument,
    add_initial_soc_argument,
    positive_int,
    print_json,
    with_initial_soc,
)

HELP = "Pareto front of tracking error vs battery use per manoeuvre (energy-aware NMPC)"


def add_arguments(p) -> None:
    p.add_argument("--manoeuvre", action="append", metavar="ID",
                   help="manoeuvre id (repeat for several)")  # fmt: skip
    p.add_argument("--sweep", metavar="FILE", help="sweep definition YAML (see studies/*.yaml)")
    p.add_argument("--method", choices=("weights", "epsilon", "budget"), default=None,
                   help="weighted sum (default), epsilon-constraint (pack current <= eps [A] "
                        "at every node) or budget (the flight on <= E Wh, E from the open-loop "
                        "optimum's energy to the tracking-only run's)")  # fmt: skip
    p.add_argument("--points", type=positive_int, default=None, help="runs per front (15)")
    p.add_argument("--measure", choices=("charge", "soc", "energy"), default=None,
                   help="battery measure of the OCP and the front (energy [Wh])")  # fmt: skip
    p.add_argument("--mode", choices=("rti", "converged"), default=None,
                   help="embedded solver mode (rti)")  # fmt: skip
    p.add_argument("--executor", default="local",
                   help="serial | local (default) | dask-local | dask://HOST:PORT")  # fmt: skip
    p.add_argument("--workers", type=positive_int, default=None, help="workers (= cores)")
    p.add_argument("--study-id", default=None, help="id of the resumable study (default: derived)")
    p.add_argument("--out", default="energympc-pareto", metavar="DIR", help="output folder")
    p.add_argument("--manoeuvres", metavar="FILE", help="manoeuvre library YAML")
    p.add_argument("--params", metavar="FILE", help="vehicle parameters YAML")
    p.add_argument("--no-bound", action="store_true", help="skip the convex lower bound")
    p.add_argument("--no-optimum", action="store_true",
                   help="skip the open-loop minimum-energy trajectory (IPOPT)")  # fmt: skip
    p.add_argument("--optimum-nodes", type=positive_int, default=25, metavar="N",
                   help="intervals of the open-loop optimum over the manoeuvre (25)")  # fmt: skip
    add_initial_soc_argument(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_battery_estimate_argument(p, default=None)  # None: the --sweep file's, else ekf


def build_specs(args):
    from ..studies.spec import StudySpec, load_sweep
    from ..studies.store import check_study_id

    src = args.sweep or "pareto"
    sw = load_sweep(args.sweep) if args.sweep else {}
    ids = args.manoeuvre or sw.get("manoeuvres")
    if not ids:
        raise InputError("pareto: give --manoeuvre ID (or a --sweep file with 'manoeuvres')")
    pick = lambda flag, key, default: flag if flag is not None else sw.get(key, default)  # noqa: E731
    specs = []
    for mid in ids:
        spec = StudySpec(
            manoeuvre=mid, method=pick(args.method, "method", "weights"),
            points=pick(args.points, "points", 15), measure=pick(args.measure, "measure", "energy"),
            weights=None if args.points is not None else sw.get("weights"),
            nmpc=sw.get("nmpc") or {},
            mode=pick(args.mode, "mode", "rti"), manoeuvres_file=args.manoeuvres,
            params_file=args.params, initial_soc_pct=args.initial_soc,
            battery_estimate=pick(args.battery_estimate, "battery_estimate", "ekf"),
        )  # fmt: skip
        specs.append(spec.validate(src))
    study_id = args.study_id or sw.get("study_id")
    if study_id is not None:
        check_study_id(study_id)
    return specs, study_id


def run(args) -> int:
    from ..report.outputs import check_output_dir
    from ..simulation.manoeuvres import get_manoeuvre
    from ..studies.executors import parse_executor
    from ..studies.pareto import run_fronts
    from ..vehicle.parameters import load_params

    specs, study_id = build_specs(args)
    parse_executor(args.executor)
    for s in specs:  # every input checked before anything is written
        get_manoeuvre(s.manoeuvre, s.manoeuvres_file)
    params = with_initial_soc(load_params(args.params), args.initial_soc)
    out = check_output_dir(args.out, "--out")
    r = run_fronts(specs, params, out, study_id=study_id, executor=args.executor,
                   workers=args.workers, progress=not args.no_progress, bound=not args.no_bound,
                   optimum=not args.no_optimum, optimum_nodes=args.optimum_nodes)  # fmt: skip
    if args.json:
        print_json(r["studies"][0] if len(r["studies"]) == 1 else r)
        return 0
    for s in r["studies"]:
        print_summary(s)
    print(f"outputs in {out}/ ({r['wall_s']:.1f} s)", file=sys.stderr)
    return 0


def _f(v, fmt):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def print_summary(s: dict) -> None:
    key = s["measure"]
    t = s["tracking_only"]
    print(f"{s['manoeuvre']}: {s['n_points']} runs ({s['method']}), {s['n_reached']} reached, "
          f"{s['n_pareto']} non-dominated, solver {s['solver']}, {s['wall_s']:.1f} s")  # fmt: skip
    print(f"  tracking-only: {t[key]:.3f} {key} ({t[key + '_above_hover']:+.3f} above hover), "
          f"RMS {t['tracking_rms_m']:.3f} m")  # fmt: skip
    if s.get("knee"):
        k = s["knee"]
        print(f"  knee: w={k['weight']:.3f}: {k[key]:.3f} ({k[key + '_above_hover']:+.3f} above "
              f"hover), RMS {k['tracking_rms_m']:.3f} m")  # fmt: skip
    print(f"  saved at <=5% / <=10% more tracking error: "
          f"{s['saving_pct_at_5pct_tracking']:.2f}% / {s['saving_pct_at_10pct_tracking']:.2f}% "
          f"of total; {_f(s['saving_pct_above_hover_at_5pct_tracking'], '.1f')}% / "
          f"{_f(s['saving_pct_above_hover_at_10pct_tracking'], '.1f')}% above hover")  # fmt: skip
    if s.get("open_loop_min_energy_wh") is not None:
        print(f"  open-loop optimum {s['open_loop_min_energy_wh']:.4f} Wh "
              f"({s['open_loop_min_energy_wh_above_hover']:+.4f} above hover at "
              f"{s['initial_soc_pct']:g} % SOC); best / optimum above hover "
              f"{_f(s.get('best_above_hover_ratio'), '.2f')}, knee "
              f"{_f(s.get('knee_above_hover_ratio'), '.2f')}")  # fmt: skip
    if s.get("optimal_path"):
        p = s["optimal_path"]
        print(f"  NMPC along the optimum's path: {p['energy_wh']:.4f} Wh (above hover "
              f"{_f(p['above_hover_ratio'], '.2f')} x the optimum's), RMS to the manoeuvre "
              f"{p['tracking_rms_m']:.3f} m, {'reached' if p['reached'] else 'NOT reached'}; "
              f"weight sweep alone {_f(s.get('sweep_best_above_hover_ratio'), '.2f')}")  # fmt: skip
    if s.get("bound"):
        print(f"  lower bound {s['bound']['charge_mah']:.3f} mAh; tracking-only / bound = "
              f"{_f(s.get('ratio_to_bound'), '.3f')}")  # fmt: skip
