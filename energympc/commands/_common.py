"""Argument helpers shared by the sub-commands (parsers for typed options, output folders)."""

from __future__ import annotations

import argparse
import json
import math
import sys


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def nonneg_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def check_input_files(paths, option: str) -> None:
    """Every path names an existing file; raises InputError naming the option otherwise (called
    before a fit runs, so a bad --predict fails before minutes of work and any warning)."""
    from pathlib import Path

    from ..errors import InputError

    for text in paths or ():
        p = Path(text)
        if not str(text).strip():
            raise InputError(f"{option}: expected a file path, got ''")
        if not p.exists():
            raise InputError(f"{p}: file not found ({option})")
        if not p.is_file():
            raise InputError(f"{p}: expected a file ({option}), got a folder")


def soc_percent(text: str) -> float:
    """A state of charge [%] in (0, 100]."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a SOC in (0, 100] %, got {text!r}") from None
    if not math.isfinite(v) or not 0 < v <= 100:
        raise argparse.ArgumentTypeError(f"expected a SOC in (0, 100] %, got {text!r}")
    return v


def add_initial_soc_argument(p) -> None:
    p.add_argument(
        "--initial-soc",
        type=soc_percent,
        metavar="PCT",
        help="initial state of charge [%%], 0 < PCT <= 100 (default: the parameter file's)",
    )


def add_battery_estimate_argument(p, default: str | None = "ekf") -> None:
    """``--battery-estimate``: what the controller reads for SOC and the RC voltages
    (:mod:`energympc.simulation.battery_estimate`); ``default`` None: the caller's."""
    from ..simulation.battery_estimate import DEFAULT_KIND, KINDS

    p.add_argument(
        "--battery-estimate", choices=KINDS, default=default,
        help="the battery state the controller flies on: an estimator on the simulated power "
        "module's voltage and current samples (ekf: the pack-model EKF; px4, ardupilot: the "
        f"flight stacks' methods) or the simulator's truth (default: {DEFAULT_KIND})",
    )  # fmt: skip


def add_clock_arguments(p, *, fixed: bool = True) -> None:
    """--clock (the supervisor's deadline clock, default the reproducible model), --compute-ms
    (``fixed``: a fixed modelled NMPC step time) and --host-timing (the host's timings in the
    JSON: they differ from run to run)."""
    p.add_argument(
        "--clock",
        choices=("model", "wall", "cpu"),
        default="model",
        help="a step's computation time in the loop (deadline, command release): modelled from "
        "its own work (default: the same run gives the same bytes on any host), or measured as "
        "wall or CPU time (the results then depend on the host's timing)",
    )
    if fixed:
        p.add_argument("--compute-ms", type=nonneg_float, metavar="MS",
                       help="with --clock model: every NMPC step takes MS (a fixed latency) "
                            "instead of the cost model of its iterations")  # fmt: skip
    p.add_argument("--host-timing", action="store_true",
                   help="add the host's measured timings (host_timing) to the JSON")  # fmt: skip


def host_clock_note(clock: str) -> None:
    """One line on stderr when a host clock is in the loop (the results are not reproducible)."""
    if clock != "model":
        print(f"note: --clock {clock}: the computation time in the loop is measured on this "
              "host, so the results depend on its timing (--clock model reproduces them)",
              file=sys.stderr)  # fmt: skip


def with_initial_soc(params, soc_pct):
    """``params`` with ``battery.initial_soc_pct`` set (unchanged when ``soc_pct`` is None)."""
    if soc_pct is None:
        return params
    return params.replace(**{"battery.initial_soc_pct": float(soc_pct)})


def print_json(obj) -> None:
    from ..io.atomic import _json_default

    json.dump(obj, sys.stdout, default=_json_default, indent=2)
    sys.stdout.write("\n")


def add_plant_arguments(p) -> None:
    """Options of the simulated plant shared by ``simulate`` and ``run``: wind, mismatch,
    seed, input delay, rates and the parameter / constraints files."""
    p.add_argument(
        "--wind-speed",
        type=nonneg_float,
        metavar="MPS",
        help="mean wind speed [m/s] (overrides the manoeuvre's wind)",
    )
    p.add_argument(
        "--wind-from",
        type=finite_float,
        metavar="DEG",
        help="direction the wind blows from, clockwise from North [deg] (default 45)",
    )
    p.add_argument(
        "--gust", type=nonneg_float, metavar="MPS", help="gust std per horizontal axis [m/s]"
    )
    p.add_argument(
        "--mismatch",
        metavar="SPEC",
        help="plant parameter factors, e.g. 'mass=1.2,inertia=0.7,thrust=0.95' "
        "(groups: mass, inertia, thrust, diff_torque, gimbal, or dotted keys)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the gusts (default 0)")
    p.add_argument(
        "--delay-ms",
        type=nonneg_float,
        metavar="MS",
        help="input delay [ms] of the plant, also the one the controller compensates "
        "(default: the parameter file's, 28 ms identified)",
    )
    p.add_argument(
        "--plant-rate",
        type=positive_float,
        default=200.0,
        metavar="HZ",
        help="plant integration rate [Hz] (default 200)",
    )
    p.add_argument(
        "--control-rate",
        type=positive_float,
        default=50.0,
        metavar="HZ",
        help="controller rate [Hz], plant rate / control rate must be an integer (default 50)",
    )
    p.add_argument("--params", metavar="FILE", help="vehicle parameter file (default: tvc2.yaml)")
    p.add_argument(
        "--constraints",
        metavar="FILE",
        help="constraints file (default: the shipped constraints.yaml)",
    )


def plant_options(args):
    """The :func:`add_plant_arguments` options as a
    :class:`~energympc.simulation.plant_options.PlantOptions`."""
    from ..simulation.plant_options import PlantOptions

    return PlantOptions(
        wind_speed_mps=args.wind_speed, wind_from_deg=args.wind_from, gust_std_mps=args.gust,
        mismatch=args.mismatch, seed=args.seed, delay_ms=args.delay_ms,
        plant_rate_hz=args.plant_rate, control_rate_hz=args.control_rate,
    )  # fmt: skip


def add_link_arguments(p, manoeuvre_help: str) -> None:
    """The options ``fly`` and ``sitl`` share: the transport, the manoeuvre and the files, the
    DDS domain, the real-time priority and the bag."""
    p.add_argument("--link", choices=["dds"], default="dds",
                   help="the transport (dds: Cyclone DDS with the ROS 2 names)")  # fmt: skip
    p.add_argument("--manoeuvre", default="relocate_2m", metavar="NAME", help=manoeuvre_help)
    p.add_argument("--manoeuvres", metavar="FILE", help="manoeuvre file (default: shipped)")
    p.add_argument("--params", metavar="FILE", help="parameter file (default: shipped)")
    p.add_argument("--constraints", metavar="FILE", help="constraints file (default: shipped)")
    p.add_argument(
        "--domain", type=int, metavar="ID", help="DDS domain id (default: $ROS_DOMAIN_ID, else 0)"
    )
    p.add_argument("--priority", type=int, default=0, metavar="P",
                   help="run under SCHED_FIFO at priority P (1-99; needs root or CAP_SYS_NICE; "
                        "default 0: the normal scheduler)")  # fmt: skip
    p.add_argument("--record", metavar="BAG", help="write what passed on the link as a ROS 2 bag")
