"""Experiment descriptions: a YAML naming the recording(s), the kind and the mapping.

    kind: thrust | diff_torque | vectoring | gimbal | inertia | delay | bias | current
    recordings:                       # read by energympc.io.readers.read_recording
      - {file: ../bench/thrust_cmd.csv.gz, columns: [t_s, dR, dP, dF, dFdiff]}
      - {file: ../bench/thrust_ft.csv.gz, columns: {t_s: time, fd_n: {column: Fz, unit: N}}}
    no_load: {file: ..., columns: [...]}   # Table 1 bias recording (default: the parameter
                                          # file's sensor_bias); or bias: {fd_n: -3.33, ...}
    mass_kg: 1.04                     # weight compensation (default: parameter file)
    rate_hz: 200                      # common grid (2.2.1)
    settle_s: 1.0                     # skipped at the start of each step before averaging
    residual_offset: true             # remove the pre-experiment offset (2.2.1)
    # kind-specific: direction (delay: down|up|both), method (gimbal: photos|forces),
    # symmetric (gimbal), string_spacing_m / string_length_m (inertia), esc_range_us.

A column list ``[t_s, fd_n]`` means "the file's columns already have the canonical names".
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
from ..vehicle.parameters import read_yaml

KINDS = ("thrust", "diff_torque", "vectoring", "gimbal", "inertia", "delay", "bias", "current")
COMMON = {"kind", "recordings", "no_load", "bias", "mass_kg", "rate_hz", "settle_s", "tail_s",
          "residual_offset", "description"}  # fmt: skip
SPECIFIC = {
    "delay": {"direction", "input", "response", "min_step"},
    "gimbal": {"method", "symmetric"},
    "inertia": {"string_spacing_m", "string_length_m"},
    "current": {"esc_range_us", "with_diff", "order", "model"},
    "thrust": set(),
    "diff_torque": set(),
    "vectoring": set(),
    "bias": set(),
}


@dataclass
class Experiment:
    path: Path
    kind: str
    recordings: list[dict]
    options: dict = field(default_factory=dict)

    @property
    def base_dir(self) -> Path:
        return self.path.parent

    def get(self, key, default=None):
        return self.options.get(key, default)


def _norm_recording(rec, src, key):
    if not isinstance(rec, dict) or not isinstance(rec.get("file"), str):
        raise InputError(f"{src}: key '{key}': expected {{file: PATH, ...}}, got {rec!r}")
    rec = dict(rec)
    cols = rec.get("columns")
    if isinstance(cols, list):
        if not all(isinstance(c, str) for c in cols):
            raise InputError(f"{src}: key '{key}.columns': expected a list of column names")
        rec["columns"] = {c: c for c in cols}
    elif cols is not None and not isinstance(cols, dict):
        raise InputError(f"{src}: key '{key}.columns': expected a list or a mapping")
    return rec


def load_experiment(path: str | Path) -> Experiment:
    """Read and validate an experiment YAML (one-line InputError naming file and key)."""
    p = Path(path)
    data = read_yaml(p)
    kind = data.get("kind")
    if kind not in KINDS:
        raise InputError(f"{p}: key 'kind': expected one of {', '.join(KINDS)}, got {kind!r}")
    allowed = COMMON | SPECIFIC[kind]
    for k in data:
        if k not in allowed:
            near = difflib.get_close_matches(str(k), sorted(allowed), n=1)
            hint = f" (did you mean '{near[0]}'?)" if near else ""
            raise InputError(f"{p}: unknown key '{k}'{hint} for kind '{kind}'")
    recs = data.get("recordings")
    if not isinstance(recs, list) or not recs:
        raise InputError(f"{p}: key 'recordings': expected a non-empty list of recordings")
    recs = [_norm_recording(r, p, f"recordings[{i}]") for i, r in enumerate(recs)]
    opts = {k: v for k, v in data.items() if k not in ("kind", "recordings")}
    if "no_load" in opts:
        opts["no_load"] = _norm_recording(opts["no_load"], p, "no_load")
    for key in ("mass_kg", "rate_hz", "settle_s", "tail_s", "string_spacing_m", "string_length_m"):
        if key in opts:
            v = opts[key]
            if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0:
                raise InputError(f"{p}: key '{key}': expected a positive number, got {v!r}")
    if kind == "gimbal" and opts.get("method", "photos") not in ("photos", "forces"):
        raise InputError(f"{p}: key 'method': expected 'photos' or 'forces'")
    if kind == "delay" and opts.get("direction", "down") not in ("down", "up", "both"):
        raise InputError(f"{p}: key 'direction': expected 'down', 'up' or 'both'")
    if kind == "inertia":
        for key in ("string_spacing_m", "string_length_m"):
            if key not in opts:
                raise InputError(f"{p}: missing key '{key}' (bifilar pendulum geometry, eq. 13)")
    return Experiment(p, kind, recs, opts)
