"""Vehicle parameters and constraints: load, validate, override (report 2.2 ``tvc2.yaml`` and 3.2
``constraints.yaml``).

``load_params()`` with no argument returns the shipped, identified values; ``load_params(path)``
reads another file. Every value is checked against a schema: a missing, non-numeric, non-finite or
physically impossible value, or an unknown key, raises :class:`~energympc.errors.InputError` with
one line naming the file and the dotted key.
"""

from __future__ import annotations

import copy
import difflib
import math
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from ..errors import InputError
from .layout import IDF

DATA = resources.files("energympc") / "data"


# --------------------------------------------------------------------------------------------
# A small declarative schema: leaves are Num / Str / Vec, branches are dicts of specs.
@dataclass(frozen=True)
class Num:
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False  # lo excluded (strictly positive quantities)
    integer: bool = False
    optional: bool = False
    what: str = "a number"

    def check(self, value, src, key):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InputError(f"{src}: key '{key}': expected {self.describe()}, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise InputError(f"{src}: key '{key}': expected a finite number, got {value!r}")
        if self.integer and v != int(v):
            raise InputError(f"{src}: key '{key}': expected an integer, got {value!r}")
        if self.lo is not None and (v < self.lo or (self.lo_open and v == self.lo)):
            raise InputError(f"{src}: key '{key}': expected {self.describe()}, got {value!r}")
        if self.hi is not None and v > self.hi:
            raise InputError(f"{src}: key '{key}': expected {self.describe()}, got {value!r}")
        return int(v) if self.integer else v

    def describe(self):
        kind = "an integer" if self.integer else "a number"
        if self.lo is not None and self.hi is not None:
            return f"{kind} in [{self.lo:g}, {self.hi:g}]"
        if self.lo is not None:
            return f"{kind} {'>' if self.lo_open else '>='} {self.lo:g}"
        if self.hi is not None:
            return f"{kind} <= {self.hi:g}"
        return kind


@dataclass(frozen=True)
class Str:
    optional: bool = False

    def check(self, value, src, key):
        if not isinstance(value, str):
            raise InputError(f"{src}: key '{key}': expected a string, got {value!r}")
        return value


@dataclass(frozen=True)
class Vec:
    """A list of numbers; ``length`` fixed or ``min_len``; ``interval`` means [lo, hi], lo <= hi."""

    item: Num = Num()
    length: int | None = None
    min_len: int = 1
    interval: bool = False
    optional: bool = False
    nullable: bool = False

    def check(self, value, src, key):
        if value is None and self.nullable:
            return None
        form = (
            "[lo, hi] with lo <= hi"
            if self.interval
            else f"a list of {self.length or f'at least {self.min_len}'} numbers"
        )
        if not isinstance(value, list | tuple):
            raise InputError(f"{src}: key '{key}': expected {form}, got {value!r}")
        n_ok = len(value) == self.length if self.length else len(value) >= self.min_len
        if not n_ok:
            raise InputError(f"{src}: key '{key}': expected {form}, got {len(value)} items")
        out = [self.item.check(v, src, f"{key}[{i}]") for i, v in enumerate(value)]
        if self.interval and out[0] > out[1]:
            raise InputError(f"{src}: key '{key}': expected {form}, got {value!r}")
        return out


@dataclass(frozen=True)
class Table:
    """A mapping of equal-length lists ``{x_key: [...], y_key: [...]}`` (e.g. an OCV table)."""

    x_key: str
    y_key: str
    optional: bool = False

    def check(self, value, src, key):
        form = f"{{{self.x_key}: [numbers], {self.y_key}: [numbers of the same length]}}"
        if not isinstance(value, dict) or set(value) != {self.x_key, self.y_key}:
            raise InputError(f"{src}: key '{key}': expected {form}, got {value!r}")
        out = {k: Vec(min_len=2).check(value[k], src, f"{key}.{k}") for k in value}
        if len(out[self.x_key]) != len(out[self.y_key]):
            raise InputError(f"{src}: key '{key}': expected {form}, got lengths "
                             f"{len(out[self.x_key])} and {len(out[self.y_key])}")  # fmt: skip
        return out


@dataclass(frozen=True)
class NumOrTable:
    """A number, or a table over SOC (R0 constant or SOC-dependent)."""

    num: Num
    table: Table
    optional: bool = False

    def check(self, value, src, key):
        return (
            self.table.check(value, src, key)
            if isinstance(value, dict)
            else self.num.check(value, src, key)
        )


@dataclass(frozen=True)
class Records:
    """A list of mappings, each validated against ``spec`` (e.g. the RC pairs)."""

    spec: dict
    max_len: int = 10
    optional: bool = False

    def check(self, value, src, key):
        if not isinstance(value, list) or len(value) > self.max_len:
            raise InputError(f"{src}: key '{key}': expected a list of at most {self.max_len} "
                             f"mappings {sorted(self.spec)}, got {value!r}")  # fmt: skip
        return [_validate(v, self.spec, src, f"{key}[{i}]") for i, v in enumerate(value)]


POS = Num(lo=0.0, lo_open=True, what="a positive number")
NONNEG = Num(lo=0.0)
ANY = Num()
FRACTION = Num(lo=0.0, hi=1.0, lo_open=True)
POLY2 = {"c2": ANY, "c1": ANY, "c0": ANY}
LINE = {"c1": ANY, "c0": ANY}

#: the ``sensors`` section: key -> (spec, default); the defaults and where they come from are
#: documented in energympc/simulation/sensors.py (a PM02-class power module, a 12-bit ADC)
SENSORS: dict[str, tuple] = {
    "rate_hz": (POS, 10.0),
    "voltage_noise_v": (NONNEG, 0.01),
    "current_noise_a": (NONNEG, 0.3),
    "voltage_resolution_v": (NONNEG, 0.0146),
    "current_resolution_a": (NONNEG, 0.029),
    "voltage_bias_v": (ANY, 0.0),
    "current_bias_a": (ANY, 0.0),
    "latency_s": (Num(lo=0.0, hi=10.0), 0.02),
    "latency_jitter_s": (Num(lo=0.0, hi=10.0), 0.005),
    "dropout_probability": (Num(lo=0.0, hi=1.0), 0.0),
    "dropout_mean_s": (POS, 0.5),
    "seed": (Num(lo=0, integer=True), 0),
}
SENSORS_DEFAULTS = {k: d for k, (_, d) in SENSORS.items()}
# every key may be left out (its default holds)
_SENSORS_SPEC = {k: Num(**{**s.__dict__, "optional": True}) for k, (s, _) in SENSORS.items()}


def validate_sensors(d: dict, src: str = "<sensors>") -> dict:
    """A ``sensors`` mapping validated (one-line InputError naming ``sensors.<key>``), with the
    defaults for absent keys."""
    return {**SENSORS_DEFAULTS, **_validate(d, _SENSORS_SPEC, src, "sensors")}


PARAMS_SCHEMA: dict[str, Any] = {
    "mass_kg": POS,
    "inertia_kgm2": {"xx": POS, "yy": POS, "zz": POS},
    "gimbal_to_com_m": POS,
    "thrust_n": POLY2,
    "diff_torque_nm": POLY2,
    "gimbal_deg": {"x": LINE, "y": LINE},
    "vectoring": {"fn_dp_n": LINE, "fe_dr_n": LINE, "ty_dp_nm": LINE, "tx_dr_nm": LINE},
    "input_delay_s": Num(lo=0.0, hi=1.0),
    "sensor_bias": {k: ANY for k in ("fn_n", "fe_n", "fd_n", "tx_nm", "ty_nm", "tz_nm")},
    "aero": {"drag_area_m2": NONNEG, "air_density_kgm3": POS},
    "gravity_mps2": POS,
    "battery": {
        "source": Str(optional=True),
        "capacity_ah": POS,
        "cells": Num(lo=1, integer=True),
        "cells_parallel": Num(lo=1, integer=True, optional=True),
        "nominal_cell_voltage_v": POS,
        "v_min_cell_v": POS,
        "v_max_cell_v": Num(lo=0.0, lo_open=True, optional=True),
        # maximum continuous pack current [A] (C rating x capacity): a limit of the NMPC
        "i_max_a": Num(lo=0.0, lo_open=True, optional=True),
        "initial_soc_pct": Num(lo=0.0, hi=100.0),
        "ocv": Table("soc_pct", "cell_v"),
        "r0_ohm": NumOrTable(NONNEG, Table("soc_pct", "ohm")),
        "rc": Records({"r_ohm": NONNEG, "tau_s": POS}, max_len=2),
        "current_a": {
            "a": Vec(length=None, min_len=1),
            "a_diff": NONNEG,
            "throttle_range": Vec(item=Num(lo=0.0, hi=1.0), length=2, interval=True),
        },
        "prior": {
            "rotor_radius_m": POS,
            "air_density_kgm3": POS,
            "figure_of_merit": FRACTION,
            "coaxial_factor": POS,
            "drive_efficiency": FRACTION,
            "avionics_current_a": NONNEG,
            "optional": True,
        },
    },
    # the ESC hands the motors a fraction of the pack voltage: eq. 7-8 and battery.current_a hold
    # at v_ref_v, and act at d (V / v_ref_v)^voltage_exponent elsewhere (energympc.battery)
    "propulsion": {
        "v_ref_v": POS,
        "voltage_exponent": Num(lo=0.0, hi=3.0),
    },
    # the power module's measurement of pack voltage and current (energympc.simulation.sensors)
    "sensors": {**_SENSORS_SPEC, "optional": True},
}

CONSTRAINTS_SCHEMA: dict[str, Any] = {
    "bounds": {
        "dR": Vec(item=Num(lo=-1.0, hi=1.0), length=2, interval=True),
        "dP": Vec(item=Num(lo=-1.0, hi=1.0), length=2, interval=True),
        "dF": Vec(item=Num(lo=0.0, hi=1.0), length=2, interval=True),
        "dFdiff": Vec(item=Num(lo=-1.0, hi=1.0), length=2, interval=True),
        "z_max_m": ANY,
        "throttle_safe": Vec(item=Num(lo=0.0, hi=1.0), length=2, interval=True, nullable=True),
    },
    "nmpc": {
        "horizon_s": POS,
        "nodes": Num(lo=2, integer=True),
        "rk4_substeps": Num(lo=1, integer=True),
        "Q": {
            "v": Vec(item=NONNEG, length=3),
            "w": Vec(item=NONNEG, length=3),
            "p": Vec(item=NONNEG, length=3),
            "q": Vec(item=NONNEG, length=4),
        },
        "R": Vec(item=NONNEG, length=4),
        "mayer_factor": NONNEG,
        "u_s": Vec(length=4),
        "optional": True,
    },
}


def _validate(node, spec, src, prefix=""):
    if not isinstance(spec, dict):
        return spec.check(node, src, prefix)
    if not isinstance(node, dict):
        raise InputError(f"{src}: key '{prefix or '<top>'}': expected a mapping, got {node!r}")
    fields = {k: v for k, v in spec.items() if k != "optional"}
    for k in node:
        if k not in fields:
            near = difflib.get_close_matches(str(k), list(fields), n=1)
            hint = f" (did you mean '{near[0]}'?)" if near else ""
            name = f"{prefix}.{k}" if prefix else str(k)
            raise InputError(f"{src}: unknown key '{name}'{hint}; expected one of {sorted(fields)}")
    out = {}
    for k, sub in fields.items():
        name = f"{prefix}.{k}" if prefix else k
        optional = sub.get("optional", False) if isinstance(sub, dict) else sub.optional
        if k not in node:
            if optional:
                continue
            raise InputError(f"{src}: missing key '{name}'")
        out[k] = _validate(node[k], sub, src, name)
    return out


class _NumberLoader(yaml.SafeLoader):
    """PyYAML's safe loader, with numbers decided by Python's float grammar: YAML 1.1 reads
    ``1e6``, ``-2e-3``, ``+5e2`` or ``.5e3`` as text (it wants a dot and a signed exponent, as in
    ``1.0e+6``), so ``horizon_s: 1e6`` would be refused as "not a number". Quoted scalars, and
    plain ones that are not numbers, stay strings; ``.inf``/``.nan`` are YAML's own."""


_DIGITS = r"[0-9](?:_?[0-9])*"  # Python's digitpart: single underscores between digits
_NumberLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(rf"^[-+]?(?:(?:{_DIGITS})?\.{_DIGITS}|{_DIGITS}\.?)(?:[eE][-+]?{_DIGITS})?$"),
    list("-+0123456789."),
)  # tried after YAML's own resolvers, so its ints, floats and dates keep their meaning


def read_yaml(path: str | Path) -> dict:
    """Read a YAML mapping, turning every I/O or syntax problem into one-line InputError."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{p}: file not found") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as e:
        raise InputError(f"{p}: cannot read ({e.__class__.__name__})") from None
    try:
        data = yaml.load(text, Loader=_NumberLoader)  # a SafeLoader: no objects
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(f"{p}: invalid YAML{at}: {getattr(e, 'problem', e)}") from None
    if not isinstance(data, dict):
        raise InputError(f"{p}: expected a YAML mapping at the top level")
    return data


# --------------------------------------------------------------------------------------------
class Params:
    """Validated vehicle parameters (``tvc2.yaml``). Attribute access for the common values
    (``mass_kg`` [kg], ``input_delay_s`` [s], ``battery`` with ``capacity_ah`` [Ah],
    ``internal_resistance_ohm`` [ohm], ``initial_soc_pct`` [%], ...); ``data`` holds the full
    validated mapping, ``source`` the file it came from.

    Example::

        p = load_params()
        p.mass_kg, p.battery["capacity_ah"]            # (1.04, 2.2)
        heavier = p.replace(mass_kg=1.2)              # a validated copy
        aged = p.replace(**{"battery.capacity_ah": 1.8})
    """

    def __init__(self, data: dict, source: str = "<dict>"):
        self.source = str(source)
        self.data = _validate(data, PARAMS_SCHEMA, self.source)
        b = self.data["battery"]
        from ..battery.parameters import BatteryParams

        BatteryParams.from_dict(b, self.source)  # checks what the schema cannot: monotone OCV, ...
        if len(b["current_a"]["a"]) > 4:
            raise InputError(
                f"{self.source}: key 'battery.current_a.a': expected 1 to 4 coefficients "
                f"(a0..a3), got {len(b['current_a']['a'])}"
            )

    # convenient accessors ------------------------------------------------------------------
    mass_kg = property(lambda s: s.data["mass_kg"])
    gravity_mps2 = property(lambda s: s.data["gravity_mps2"])
    input_delay_s = property(lambda s: s.data["input_delay_s"])
    battery = property(lambda s: s.data["battery"])
    propulsion = property(lambda s: s.data["propulsion"])

    @property
    def pack_voltage_nominal_v(self) -> float:
        b = self.battery
        return b["cells"] * b["nominal_cell_voltage_v"]

    def to_dict(self) -> dict:
        return copy.deepcopy(self.data)

    def replace(self, **dotted: float) -> Params:
        """New Params with dotted keys replaced, e.g. ``replace(**{"inertia_kgm2.xx": 0.03})``."""
        d = self.to_dict()
        for key, value in dotted.items():
            node = d
            *head, last = key.split(".")
            for h in head:
                node = node[h]
            if last not in node:
                raise InputError(f"{self.source}: unknown key '{key}'")
            node[last] = value
        return Params(d, self.source)

    def __repr__(self):
        return f"Params(source={self.source!r}, mass_kg={self.mass_kg})"


class Constraints:
    """Validated ``constraints.yaml``: input bounds (eq. 15: ``u_lower``, ``u_upper`` of
    ``[dR, dP, dF, dFdiff]``, normalised), the altitude bound ``z_max_m`` [m, NED] and the NMPC
    tuning (``nmpc``: horizon [s], nodes, weights).

    Example::

        c = load_constraints()
        c.u_lower, c.u_upper     # throttle dF within the safe range
        c.nmpc["horizon_s"]
    """

    def __init__(self, data: dict, source: str = "<dict>"):
        self.source = str(source)
        self.data = _validate(data, CONSTRAINTS_SCHEMA, self.source)
        if "nmpc" not in self.data:
            self.data["nmpc"] = _validate(
                read_yaml(DATA / "constraints.yaml")["nmpc"],
                CONSTRAINTS_SCHEMA["nmpc"],
                str(DATA / "constraints.yaml"),
                "nmpc",
            )

    @property
    def u_lower(self) -> list[float]:
        return self._bounds()[0]

    @property
    def u_upper(self) -> list[float]:
        return self._bounds()[1]

    @property
    def z_max_m(self) -> float:
        return self.data["bounds"]["z_max_m"]

    @property
    def nmpc(self) -> dict:
        return self.data["nmpc"]

    def _bounds(self):
        b = self.data["bounds"]
        lo = [b["dR"][0], b["dP"][0], b["dF"][0], b["dFdiff"][0]]
        hi = [b["dR"][1], b["dP"][1], b["dF"][1], b["dFdiff"][1]]
        if b.get("throttle_safe"):
            lo[IDF] = max(lo[IDF], b["throttle_safe"][0])
            hi[IDF] = min(hi[IDF], b["throttle_safe"][1])
        return lo, hi


def load_params(path: str | Path | None = None) -> Params:
    """Load and validate a parameter file (the shipped identified ``tvc2.yaml`` when ``path``
    is None). Any bad key or value raises :class:`~energympc.errors.InputError` with one line
    naming the file and the key (SI units, names carry the unit: ``mass_kg``, ``tau_s``).

    Example::

        params = load_params()                  # shipped values
        params = load_params("my_vehicle.yaml")  # validated, or InputError
    """
    src = Path(path) if path is not None else DATA / "tvc2.yaml"
    return Params(read_yaml(src), str(src))


def load_constraints(path: str | Path | None = None) -> Constraints:
    """Load and validate a constraints file (the shipped ``constraints.yaml`` when ``path`` is
    None): input bounds, altitude bound [m] and NMPC tuning; bad input raises
    :class:`~energympc.errors.InputError`.

    Example::

        constraints = load_constraints()
        nmpc = build_nmpc(load_params(), constraints)
    """
    src = Path(path) if path is not None else DATA / "constraints.yaml"
    return Constraints(read_yaml(src), str(src))
