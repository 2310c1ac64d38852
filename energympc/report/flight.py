"""What a supervised flight (``energympc run``, :mod:`energympc.simulation.flight`) leaves in its
output folder: ``run.csv`` (one row per plant step), ``controls.csv`` (one row per control step,
with the supervisor's mode), ``events.json``, ``metrics.json`` (the same bytes for the same run
under the default "model" clock), ``timing.json`` (the host's timings, kept apart), and unless
``report=False`` the PNG plots and ``report.html`` (self-contained, with the prediction
slider). Each file is written atomically, and only once the flight has succeeded."""

from __future__ import annotations

from pathlib import Path

from .outputs import check_output_dir


def run_flight(req, out=None, *, report: bool = True):
    """Check ``req`` and the output folder ``out`` (default ``runs/<name>``), fly, write:
    returns (:class:`~energympc.simulation.flight.Flight`, the folder). Bad input raises
    :class:`~energympc.errors.InputError` before anything runs or is written."""
    from ..io.atomic import staged_folder
    from ..simulation.flight import fly, prepare_flight

    prep = prepare_flight(req)
    out_dir = check_output_dir(out if out else Path("runs") / prep.name, "--out")
    flight = fly(req, prep)
    with staged_folder(out_dir) as tmp:  # all the files or none (Ctrl-C, a failed plot)
        write_flight(tmp, flight, report=report)
    return flight, out_dir


def write_flight(out_dir: Path, flight, *, report: bool = True) -> None:
    """The files of the module docstring, from ``flight``."""
    from ..io.atomic import write_csv, write_json

    summary, res, prep = flight.summary, flight.result, flight.prepared
    write_csv(out_dir / "run.csv", res.df)
    write_csv(out_dir / "controls.csv", res.controls.copy())
    events = ("fallback_events", "reference_events", "controller_exceptions")
    write_json(out_dir / "events.json", {k: summary[k] for k in events})
    write_json(out_dir / "metrics.json", summary)
    write_json(out_dir / "timing.json", getattr(flight, "host_timing", {}))
    if not report:
        return
    from .html import write_report
    from .plots import save_run_plots

    save_run_plots(res, out_dir, prep.plant_params.battery["capacity_ah"], title=prep.name)
    wind = prep.wind
    meta = {
        "run": prep.name,
        "controller": summary["controller"],
        "w_energy": summary["w_energy"],
        "wind": "none" if wind is None else f"{wind.speed_mps:g} m/s from {wind.from_deg:g} deg",
        "delay_ms": round(prep.delay_s * 1e3, 1),
        "clock": summary.get("clock", "model"),
    }
    if summary["battery_reserve_pct"] is not None:
        meta["battery_reserve_pct"] = summary["battery_reserve_pct"]
    from ..supervisor import SupervisorConfig

    cfg = getattr(flight.controller, "cfg", None)  # the NMPC alone: no supervisor, no deadline
    deadline_ms = cfg.deadline_ms if isinstance(cfg, SupervisorConfig) else None
    write_report(
        out_dir / "report.html",
        res,
        title=f"energympc run: {prep.name}",
        events=summary["fallback_events"],
        notes=summary["reference_events"],
        metrics=summary,
        meta=meta,
        deadline_ms=deadline_ms,
    )
