"""One entry point for every bench/flight recording format: ``read_recording(spec)``.

A recording spec (from an experiment YAML, see :mod:`energympc.identification.experiments`):

    file: bench/thrust_ft.csv.gz        # relative to the YAML's folder
    format: csv | tyto | rosbag | ulog  # optional: guessed from the file (extension, header)
    columns: {t_s: time, fd_n: {column: Fz, unit: N}}     # csv
    esc_range_us: [1000, 2000]                            # tyto, ulog (actuator_outputs)
    topics: {/bota/wrench: {fd_n: wrench.force.z}}        # rosbag
    time: header | bag                                    # rosbag

Returns a list of canonical DataFrames (one per stream: a bag gives one per topic), each with
``t_s`` and ``attrs['source']``.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from .csv_reader import check_time, read_csv
from .tyto import is_tyto, read_tyto

FORMATS = ("csv", "tyto", "rosbag", "ulog")


def guess_format(path: Path, has_columns: bool) -> str:
    name = path.name.lower()
    if name.endswith(".bag") or name.endswith(".db3") or name.endswith(".mcap"):
        return "rosbag"
    if path.is_dir() and (path / "metadata.yaml").exists():
        return "rosbag"
    if name.endswith(".ulg"):
        return "ulog"
    if not has_columns and is_tyto(path):
        return "tyto"
    return "csv"


def read_recording(spec: dict, base_dir: Path | str = ".", src: str = "<spec>") -> list:
    """Read one recording (see module docstring); every problem raises a one-line InputError."""
    if not isinstance(spec, dict) or not isinstance(spec.get("file"), str):
        raise InputError(f"{src}: recording: expected a mapping with a 'file' key, got {spec!r}")
    path = Path(base_dir) / spec["file"]
    if not path.exists():
        raise InputError(f"{path}: file not found (named in {src})")
    fmt = spec.get("format") or guess_format(path, "columns" in spec)
    if fmt not in FORMATS:
        raise InputError(f"{src}: key 'format': expected one of {FORMATS}, got {fmt!r}")
    esc = tuple(spec.get("esc_range_us", (1000.0, 2000.0)))
    if fmt == "csv":
        if not isinstance(spec.get("columns"), dict):
            raise InputError(f"{src}: recording '{spec['file']}': key 'columns' is required")
        frames = [read_csv(path, spec["columns"], time="t_s" if "t_s" in spec["columns"] else None)]
    elif fmt == "tyto":
        frames = [read_tyto(path, esc)]
    elif fmt == "ulog":
        from .ulog import read_ulog

        frames = [read_ulog(path, motor=int(spec.get("motor", 0)), esc_range_us=esc)]
    else:
        from .rosbag import read_bag

        if not isinstance(spec.get("topics"), dict):
            raise InputError(f"{src}: recording '{spec['file']}': key 'topics' is required")
        frames = list(read_bag(path, spec["topics"], time=spec.get("time", "header")).values())
    for df in frames:
        if "t_s" in df and fmt != "tyto":
            check_time(df["t_s"].to_numpy(), df.attrs.get("source", path))
    return frames
