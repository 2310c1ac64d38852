"""Writing identified coefficients into a parameter file: keep the other keys, validate with
:class:`~energympc.vehicle.parameters.Params` before writing, write atomically."""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

import yaml

from ..io.atomic import write_text
from ..vehicle.parameters import Params, load_params


def base_params(path: str | Path | None) -> tuple[Params, bool]:
    """The file's parameters if it exists, else the shipped ones (and False)."""
    if path is not None and Path(path).exists():
        return load_params(path), True
    return load_params(), False


def updated(params: Params, updates: dict, target: str | Path) -> Params:
    """Validated Params with dotted ``updates`` applied (raises InputError naming the key)."""
    d = params.to_dict()
    for key, value in updates.items():
        node = d
        *head, last = key.split(".")
        for h in head:
            node = node.setdefault(h, {})
        node[last] = _round(value)
    return Params(d, str(target))


def _round(v):
    """6 significant digits: far below every interval, and a readable file."""
    if isinstance(v, float):
        return float(f"{v:.6g}")
    if isinstance(v, dict):
        return {k: _round(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_round(x) for x in v]
    return v


def write_params(params: Params, target: str | Path, what: str) -> Path:
    """Atomic YAML dump of validated parameters (comments of the old file are not kept)."""
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    head = (
        f"# energympc parameter file, updated by {what} on {stamp}.\n"
        "# Units SI unless the key says otherwise (see energympc/data/tvc2.yaml for comments).\n"
    )
    return write_text(target, head + yaml.safe_dump(params.to_dict(), sort_keys=False, width=200))
