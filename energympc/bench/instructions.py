"""The exported controller's deterministic cost: instructions per control period (issue 20,
Build 2; ``energympc bench``, key ``controller_instructions_*``).

``energympc/solvers/bench_periods.c`` flies the benchmark case (:mod:`.case`, 50 Hz control,
200 Hz plant, the identified input delay) built from the files ``energympc export-c`` writes,
with the export's own flags (``-std=c99 -Wall -Wextra -Werror -pedantic -O2``), and does each
period's on-board work in one function: the battery EKF on the power module's samples that
arrived, the estimate into the measured state, the NMPC step. Valgrind's callgrind counts the
instructions executed inside that function only (``--toggle-collect``), one dump per period
(``--dump-after``): the plant, the power module and the fault injection are not counted. Two
flights, both from the pre-flight solve (the whole cold-start SQP, before the first period and not
counted): the benchmark flight, and a faulted one (NaN state estimates, QPs capped to fail,
plans discarded in flight and their real-time cold starts, a stalled power module's burst of
samples, NaN voltages; the schedule is in the C file's head). The headline keys are the larger
of the two flights' figures.

Budget (issue 20, must-show 2): a 20 ms period on a 1 GHz in-order core at 1 instruction per
cycle with a 4x margin, 5e6 instructions. The header ``energympc_nmpc.h`` states the work's
worst case in units (linearisations, QP iterations); :func:`header_worst_case` prices it at the
unit costs measured in the same run. The driver is built on first use and cached under a hash
of its sources, compiler and flags (:func:`energympc.solvers.codegen.cache_dir`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

BUDGET_INSTRUCTIONS = 5e6  # 20 ms x 1 GHz x 1 instruction/cycle / 4 (margin)
FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2")  # the export's Makefile
FLIGHTS = {"nominal": 0, "faulted": 1}
PERIOD_FN = "ems_bench_period"
UNITS = ("emsqp_linearize", "emsqp_solve", "ems_ekf_update")  # priced for the header's bound
# the driver's integer columns (its CSV on stdout; t_s is the other one)
INT_COLUMNS = ("period", "fault", "status", "cold_start", "iterations", "qp_iterations",
               "ekf_samples", "factorizations", "fly")  # fmt: skip
KEYS = ("controller_instructions_median", "controller_instructions_p99",
        "controller_instructions_max")  # fmt: skip


class InstructionsUnavailable(RuntimeError):
    """No valgrind, no compiler, or the driver did not build or run (the reason, one line)."""


def valgrind() -> str | None:
    """Path of valgrind, or None."""
    return shutil.which("valgrind")


def _sources() -> dict[str, str]:
    """The exported project's C files (its examples left out) and the period driver."""
    from ..solvers.library import _static
    from .export import export_project

    with tempfile.TemporaryDirectory() as tmp:
        export_project(Path(tmp) / "export")
        files = {p.name: p.read_text() for p in sorted((Path(tmp) / "export").iterdir())
                 if p.suffix in (".c", ".h") and not p.name.startswith("example_")}  # fmt: skip
    files["bench_periods.c"] = _static("bench_periods.c")
    return files


def build_driver() -> Path:
    """Path of the cached period driver (built on first use: tens of seconds)."""
    from ..solvers.codegen import cache_dir

    cc = shutil.which(os.environ.get("CC") or "gcc")
    if cc is None:
        raise InstructionsUnavailable("no C compiler (gcc or $CC) to build the exported controller")
    files = _sources()
    h = hashlib.sha256("\0".join([cc, *FLAGS]).encode())
    for name, text in files.items():
        h.update(f"\0{name}\0{text}".encode())
    exe = cache_dir() / f"bench_periods_{h.hexdigest()[:16]}"
    if exe.exists():
        return exe
    exe.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=exe.parent) as tmp:
        for name, text in files.items():
            Path(tmp, name).write_text(text)
        sources = [n for n in files if n.endswith(".c")]
        r = subprocess.run([cc, *FLAGS, *sources, "-o", exe.name, "-lm"], cwd=tmp,
                           capture_output=True, text=True)  # fmt: skip
        if r.returncode != 0:
            detail = " ".join(r.stderr.split())[:300]
            raise InstructionsUnavailable(f"the exported controller did not build: {detail}")
        os.replace(Path(tmp, exe.name), exe)  # atomic: a concurrent build never sees half of it
    return exe


def _stdin(flight: str, duration_s: float, plant_repeat: int, cold_iterations: int, pm) -> str:
    vals = [FLIGHTS[flight], duration_s, plant_repeat, cold_iterations, pm.rate_hz,
            pm.voltage_noise_v, pm.current_noise_a, pm.voltage_resolution_v,
            pm.current_resolution_a, pm.latency_s, pm.seed]  # fmt: skip
    return " ".join(repr(v) for v in vals) + "\n"


def parse_dump(text: str) -> dict:
    """Instructions of one callgrind dump: ``total`` and, per function of :data:`UNITS`, its
    calls and inclusive instructions (summed over its call sites)."""
    out = {"total": None, **{u: [0, 0] for u in UNITS}}
    callee, pending = None, None
    for line in text.splitlines():
        if pending is not None:
            out[pending][1] += int(line.split()[-1])
            pending = None
        elif line.startswith("totals:"):
            out["total"] = int(line.split()[1])
        elif line.startswith("cfn="):
            callee = line[4:].strip()
        elif line.startswith("calls=") and callee in UNITS:
            out[callee][0] += int(line[6:].split()[0])
            pending = callee
    return out


def run_flight(flight: str, duration_s: float, *, plant_repeat: int = 1,
               cold_iterations: int = 0, pm=None, exe: Path | None = None) -> dict:  # fmt: skip
    """One flight under callgrind: per period the driver's row (status, cold start, SQP and QP
    iterations, EKF samples) and its ``instructions``; ``cold_iterations`` 0 keeps the
    export's cap; ``plant_repeat`` evaluates the plant that many times a step (same flight)."""
    from ..simulation.sensors import PowerModule
    from ..vehicle.parameters import load_params

    vg = valgrind()
    if vg is None:
        raise InstructionsUnavailable("valgrind not found: no instruction count")
    exe = exe or build_driver()
    pm = pm or PowerModule.from_params(load_params())
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp, "cg.out")
        cmd = [vg, "-q", "--tool=callgrind", "--collect-atstart=no",
               f"--toggle-collect={PERIOD_FN}", f"--dump-after={PERIOD_FN}", "--dump-line=no",
               "--compress-strings=no", "--compress-pos=no", f"--callgrind-out-file={out}",
               str(exe)]  # fmt: skip
        # a fixed environment: the client's stack (and so any alignment-dependent path in the
        # C library) does not move with the caller's variables
        env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "LC_ALL": "C"}
        if "VALGRIND_LIB" in os.environ:
            env["VALGRIND_LIB"] = os.environ["VALGRIND_LIB"]
        r = subprocess.run(cmd, input=_stdin(flight, duration_s, plant_repeat, cold_iterations,
                           pm), capture_output=True, text=True, cwd=tmp, env=env)  # fmt: skip
        if r.returncode != 0:
            detail = " ".join((r.stderr or r.stdout).split())[:300]
            raise InstructionsUnavailable(f"the {flight} flight under callgrind failed: {detail}")
        dumps = sorted(Path(tmp).glob("cg.out.*"), key=lambda p: int(p.suffix[1:]))
        counts = [parse_dump(p.read_text()) for p in dumps]
    lines = r.stdout.splitlines()
    head = lines[0].split(",")
    rows = [dict(zip(head, map(float, ln.split(",")), strict=True)) for ln in lines[1:-1]]
    if len(rows) != len(counts) or not lines[-1].startswith("# final_position_error_m"):
        raise InstructionsUnavailable(f"the {flight} flight: {len(rows)} periods but "
                                      f"{len(counts)} callgrind dumps")  # fmt: skip
    for row, c in zip(rows, counts, strict=True):
        for key in INT_COLUMNS:
            row[key] = int(row[key])
        row["instructions"] = c["total"]
        row["units"] = {u: c[u] for u in UNITS}
    return {"flight": flight, "duration_s": duration_s, "periods": rows,
            "final_position_error_m": float(lines[-1].split()[-1])}  # fmt: skip


def statistics(counts) -> dict:
    """Median, p99 (linear interpolation) and max of per-period instruction counts, rounded to
    whole instructions."""
    a = np.asarray(counts, float)
    return {"median": round(float(np.median(a))), "p99": round(float(np.percentile(a, 99))),
            "max": int(a.max())}  # fmt: skip


def flight_summary(run: dict) -> dict:
    """The figures of one flight: statistics over every period, over the warm steps and the
    cold starts apart, and what the flight exercised."""
    ps = run["periods"]
    warm = [p["instructions"] for p in ps if not p["cold_start"]]
    cold = [p["instructions"] for p in ps if p["cold_start"]]
    worst = max(ps, key=lambda p: p["instructions"])
    return {
        **statistics([p["instructions"] for p in ps]),
        "periods": len(ps),
        "warm": statistics(warm) if warm else None,
        "cold_start": statistics(cold) if cold else None,
        "cold_starts": len(cold),
        "max_period": {k: worst[k] for k in ("period", "t_s", *INT_COLUMNS[1:-2])},
        "status_counts": {
            str(s): sum(p["status"] == s for p in ps) for s in sorted({p["status"] for p in ps})
        },
        "ekf_samples_max": max(p["ekf_samples"] for p in ps),
        "final_position_error_m": run["final_position_error_m"],
    }


def unit_costs(runs) -> dict:
    """The largest measured cost of one linearisation, one QP active-set iteration (a QP's
    instructions over its outer iterations, per period) and one EKF update [instructions]."""
    lin = qp_it = ekf = 0.0
    for run in runs:
        for p in run["periods"]:
            u = p["units"]
            if u["emsqp_linearize"][0]:
                lin = max(lin, u["emsqp_linearize"][1] / u["emsqp_linearize"][0])
            if p["qp_iterations"]:
                qp_it = max(qp_it, u["emsqp_solve"][1] / p["qp_iterations"])
            if u["ems_ekf_update"][0]:
                ekf = max(ekf, u["ems_ekf_update"][1] / u["ems_ekf_update"][0])
    return {"linearisation": lin, "qp_iteration": qp_it, "ekf_update": ekf}


def header_worst_case(units: dict, qp_max_iter: int, ekf_updates: int) -> float:
    """energympc_nmpc.h's worst case per period in flight (real-time cold starts) priced at
    ``units``: one linearisation, a QP at its iteration cap, the period's EKF updates (an
    estimate: the QP's cost per iteration is its largest measured)."""
    return (units["linearisation"] + qp_max_iter * units["qp_iteration"]
            + ekf_updates * units["ekf_update"])  # fmt: skip


def instructions_section(quick: bool = False, duration: float | None = None) -> dict:
    """``energympc bench``'s instruction counts: both flights (``duration`` [s]; 3 s, ``quick``
    0.5 s), the headline keys the larger of the two; the keys None with the reason in
    ``controller_instructions.note`` when valgrind or a compiler is missing."""
    T = duration or (0.5 if quick else 3.0)
    try:
        vg = valgrind()
        if vg is None:
            raise InstructionsUnavailable("valgrind not found: no instruction count")
        exe = build_driver()
        runs = {name: run_flight(name, T, exe=exe) for name in FLIGHTS}
    except InstructionsUnavailable as e:
        return {**dict.fromkeys(KEYS), "controller_instructions": {"note": str(e)}}
    version = subprocess.run([vg, "--version"], capture_output=True, text=True).stdout.strip()
    flights = {name: flight_summary(run) for name, run in runs.items()}
    units = unit_costs(runs.values())
    out = {key: max(f[key.rsplit("_", 1)[1]] for f in flights.values()) for key in KEYS}
    ekf_max = max(f["ekf_samples_max"] for f in flights.values())
    # the export's defaults (energympc/bench/export.py: EMS_DEFAULT_*): 100 QP iterations
    worst = header_worst_case(units, 100, ekf_max)
    out["controller_instructions"] = {
        "tool": f"{version} callgrind, instructions executed (Ir) inside {PERIOD_FN}",
        "build": " ".join(FLAGS) + " (the export's Makefile), x86-64",
        "duration_s": T,
        "flights": flights,
        "budget_instructions": BUDGET_INSTRUCTIONS,
        "within_budget": out["controller_instructions_max"] <= BUDGET_INSTRUCTIONS,
        "warm_max": max((f["warm"]["max"] for f in flights.values() if f["warm"]), default=None),
        "unit_costs": units,
        "header_worst_case_estimate": worst,
    }
    return out
