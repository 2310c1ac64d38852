"""The manoeuvre library: named closed-loop test cases (reference, initial state, duration, wind).

The shipped library is ``energympc/data/manoeuvres.yaml``; users point ``--manoeuvres FILE`` at
their own YAML of the same form::

    manoeuvres:
      relocate_2m:
        description: lateral relocation of 2 m north
        duration_s: 5.0
        initial: {position_m: [0, 0, -1], euler_deg: [0, 0, 0]}   # optional (default: ref at 0)
        reference: {kind: setpoint, position_m: [2, 0, -1], yaw_deg: 0}
        wind: {speed_mps: 5.0, from_deg: 45.0, gust_std_mps: 0.5}  # or null / absent
        tolerance_m: 0.1                                          # "reached" radius

Reference kinds: ``setpoint`` (position_m, yaw_deg), ``waypoints`` (t_s, position_m as a list of
[n, e, d], optional yaw_deg list; shape-preserving interpolation), ``circle`` (centre_m, radius_m,
speed_mps, optional ramp_s, yaw_deg, shape: circle | figure_eight). YAML anchors and merge keys
(``<<: *base``) work, which is how the ``_wind`` variants are written.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from ..control.reference import NREF, Reference, SetPoint, TimeSeries, _upright_quat
from ..errors import InputError
from ..vehicle import quaternion as quat
from ..vehicle.model import IP, IQ, IV
from ..vehicle.parameters import Num, Params, Str, Vec, read_yaml
from ..vehicle.parameters import _validate as validate_schema

DEFAULT_PATH = resources.files("energympc") / "data" / "manoeuvres.yaml"
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")

_POS = Num(lo=0.0, lo_open=True)
_VEC3 = Vec(length=3)
_BASE_SCHEMA = {
    "description": Str(),
    "duration_s": _POS,
    "initial": {
        "position_m": Vec(length=3, optional=True),
        "euler_deg": Vec(length=3, optional=True),
        "optional": True,
    },
    "reference": None,  # validated per kind
    "wind": None,  # null or a mapping, validated below
    "tolerance_m": Num(lo=0.0, lo_open=True, optional=True),
}
_WIND_SCHEMA = {
    "speed_mps": Num(lo=0.0),
    "from_deg": Num(),
    "gust_std_mps": Num(lo=0.0, optional=True),
}
_REF_SCHEMAS = {
    "setpoint": {"kind": Str(), "position_m": _VEC3, "yaw_deg": Num(optional=True)},
    "waypoints": {
        "kind": Str(),
        "t_s": Vec(min_len=2),
        "position_m": None,  # list of [n, e, d], checked below
        "yaw_deg": Vec(min_len=2, optional=True),
    },
    "circle": {
        "kind": Str(),
        "centre_m": _VEC3,
        "radius_m": _POS,
        "speed_mps": _POS,
        "ramp_s": Num(lo=0.0, optional=True),
        "yaw_deg": Num(optional=True),
        "shape": Str(optional=True),
    },
}
SHAPES = ("circle", "figure_eight")


# --------------------------------------------------------------------------------------------
class Circle(Reference):
    """Horizontal circle (or figure-eight) at the altitude of ``centre_m`` [m, NED], constant yaw.

    Path parameter phi(t) with rate phi' = (speed/radius) s(t/ramp), s the smoothstep 3τ²-2τ³
    (speed ramped up from rest, no step in the commanded acceleration); circle
    p = c + r [cos phi, sin phi, 0] (starts at c + [r, 0, 0]); figure-eight (Gerono lemniscate)
    p = c + r [sin phi, sin phi cos phi, 0] (starts at c; its speed varies between about
    0.66 and 1.41 x ``speed_mps``). Velocities are analytic.
    """

    def __init__(self, centre_m, radius_m, speed_mps, ramp_s=1.0, yaw_rad=0.0, shape="circle"):
        self.centre = np.asarray(centre_m, float)
        self.r, self.speed, self.ramp = float(radius_m), float(speed_mps), float(ramp_s)
        self.yaw, self.shape = float(yaw_rad), shape
        self.rate = self.speed / self.r  # [rad/s] after the ramp

    def phase(self, t):
        """phi(t) [rad] and phi'(t) [rad/s] (zero before t = 0)."""
        t = np.maximum(np.asarray(t, float), 0.0)
        if self.ramp <= 0:
            return self.rate * t, np.full_like(t, self.rate)
        tau = np.minimum(t / self.ramp, 1.0)
        s = 3 * tau**2 - 2 * tau**3
        # integral of the smoothstep over the ramp: ramp (tau^3 - tau^4 / 2)
        phi_ramp = self.rate * self.ramp * (tau**3 - tau**4 / 2)
        phi = phi_ramp + self.rate * np.maximum(t - self.ramp, 0.0)
        return phi, self.rate * s

    def states(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, float))
        phi, dphi = self.phase(t)
        out = np.zeros((t.size, NREF))
        c, s = np.cos(phi), np.sin(phi)
        if self.shape == "figure_eight":
            xy = np.stack([s, s * c], axis=1)
            dxy = np.stack([c, c * c - s * s], axis=1)
        else:
            xy = np.stack([c, s], axis=1)
            dxy = np.stack([-s, c], axis=1)
        out[:, IV.start : IV.start + 2] = self.r * dxy * dphi[:, None]
        out[:, IP] = self.centre
        out[:, IP.start : IP.start + 2] += self.r * xy
        out[:, IQ] = _upright_quat(np.full(t.size, self.yaw))
        return out


# --------------------------------------------------------------------------------------------
@dataclass
class Manoeuvre:
    """One library entry. Positions [m, NED], angles [deg], wind ``(speed_mps, from_deg,
    gust_std_mps)`` or None."""

    id: str
    description: str
    duration_s: float
    reference_spec: dict
    initial_position_m: tuple | None = None
    initial_euler_deg: tuple = (0.0, 0.0, 0.0)
    wind: tuple | None = None
    tolerance_m: float = 0.1
    source: str = "<manoeuvres>"
    _ref: Reference | None = field(default=None, repr=False, compare=False)

    def reference(self) -> Reference:
        if self._ref is None:
            self._ref = _build_reference(self.reference_spec, f"{self.source}: {self.id}")
        return self._ref

    def x0(self, params: Params) -> np.ndarray:
        """Initial 14-state: at rest at the initial position and attitude, battery at the
        parameter file's initial SOC."""
        from . import initial_state

        pos = self.initial_position_m
        pos = self.reference().position(0.0) if pos is None else np.asarray(pos, float)
        q = quat.from_euler(*np.radians(self.initial_euler_deg))
        return initial_state(params, pos, q)

    def wind_model(self):
        """:class:`energympc.simulation.Wind` of the entry, or None."""
        if self.wind is None:
            return None
        from . import Wind

        return Wind(*self.wind)

    def target_position(self) -> np.ndarray:
        """Where the reference is at the end of the manoeuvre [m, NED]."""
        return self.reference().position(self.duration_s)

    def to_dict(self) -> dict:
        return {
            "id": self.id,
            "description": self.description,
            "duration_s": self.duration_s,
            "initial": {
                "position_m": None if self.initial_position_m is None
                else list(self.initial_position_m),
                "euler_deg": list(self.initial_euler_deg),
            },
            "reference": dict(self.reference_spec),
            "wind": None if self.wind is None else dict(
                zip(("speed_mps", "from_deg", "gust_std_mps"), self.wind, strict=True)
            ),
            "tolerance_m": self.tolerance_m,
        }  # fmt: skip


def _build_reference(spec: dict, where: str) -> Reference:
    kind = spec["kind"]
    yaw = math.radians(spec.get("yaw_deg", 0.0)) if kind != "waypoints" else None
    if kind == "setpoint":
        return SetPoint(tuple(spec["position_m"]), yaw)
    if kind == "circle":
        return Circle(
            spec["centre_m"], spec["radius_m"], spec["speed_mps"], spec.get("ramp_s", 1.0), yaw,
            spec.get("shape", "circle"),
        )  # fmt: skip
    yaw_deg = spec.get("yaw_deg")
    yaw = None if yaw_deg is None else np.radians(yaw_deg)
    return TimeSeries(spec["t_s"], spec["position_m"], yaw, source=where)


def _parse_entry(mid, node, src: str) -> Manoeuvre:
    key = f"manoeuvres.{mid}"
    if not isinstance(mid, str) or not _ID.match(mid):
        raise InputError(f"{src}: key '{key}': expected an id of letters, digits, '_', '-' or '.'")
    if not isinstance(node, dict):
        raise InputError(f"{src}: key '{key}': expected a mapping, got {node!r}")
    base_spec = {k: v for k, v in _BASE_SCHEMA.items() if v is not None}
    base_spec["optional"] = False
    plain = {k: v for k, v in node.items() if k not in ("reference", "wind")}
    if "reference" not in node:
        raise InputError(f"{src}: missing key '{key}.reference'")
    d = validate_schema(plain, base_spec, src, key)

    ref = node["reference"]
    if not isinstance(ref, dict):
        raise InputError(f"{src}: key '{key}.reference': expected a mapping, got {ref!r}")
    kind = ref.get("kind")
    if kind not in _REF_SCHEMAS:
        raise InputError(
            f"{src}: key '{key}.reference.kind': expected one of {sorted(_REF_SCHEMAS)}, "
            f"got {kind!r}"
        )
    schema = dict(_REF_SCHEMAS[kind])
    raw_pos = ref.get("position_m") if kind == "waypoints" else None
    if kind == "waypoints":
        schema["position_m"] = Vec(min_len=2)  # placeholder, rows checked below
        ref_v = validate_schema({**ref, "position_m": [0.0, 0.0]}, schema, src, f"{key}.reference")
        ref_v["position_m"] = _waypoint_rows(raw_pos, len(ref_v["t_s"]), src, key)
        if "yaw_deg" in ref_v and len(ref_v["yaw_deg"]) != len(ref_v["t_s"]):
            raise InputError(
                f"{src}: key '{key}.reference.yaw_deg': expected {len(ref_v['t_s'])} values "
                f"(one per time), got {len(ref_v['yaw_deg'])}"
            )
    else:
        ref_v = validate_schema(ref, schema, src, f"{key}.reference")
    if kind == "circle" and ref_v.get("shape", "circle") not in SHAPES:
        raise InputError(
            f"{src}: key '{key}.reference.shape': expected one of {list(SHAPES)}, "
            f"got {ref_v['shape']!r}"
        )
    for pk in ("position_m", "centre_m"):
        rows = ref_v.get(pk)
        if rows is not None and np.any(np.asarray(rows, float)[..., 2] > 0):
            raise InputError(
                f"{src}: key '{key}.reference.{pk}': below ground (NED down must be <= 0)"
            )

    wind = node.get("wind")
    if wind is not None:
        w = validate_schema(wind, _WIND_SCHEMA, src, f"{key}.wind")
        wind = (w["speed_mps"], w["from_deg"], w.get("gust_std_mps", 0.0))

    init = d.get("initial", {})
    pos = init.get("position_m")
    if pos is not None and pos[2] > 0:
        raise InputError(
            f"{src}: key '{key}.initial.position_m': below ground (NED down must be <= 0)"
        )
    man = Manoeuvre(
        id=mid,
        description=d["description"],
        duration_s=d["duration_s"],
        reference_spec=ref_v,
        initial_position_m=None if pos is None else tuple(pos),
        initial_euler_deg=tuple(init.get("euler_deg", (0.0, 0.0, 0.0))),
        wind=wind,
        tolerance_m=d.get("tolerance_m", 0.1),
        source=src,
    )
    man.reference()  # build now: reference errors surface at load time, with the file named
    return man


def _waypoint_rows(rows, n, src, key):
    form = f"a list of {n} [n, e, d] positions (one per time)"
    where = f"{src}: key '{key}.reference.position_m'"
    if not isinstance(rows, list) or len(rows) != n:
        raise InputError(f"{where}: expected {form}, got {rows!r}")
    out = []
    for i, r in enumerate(rows):
        out.append(Vec(length=3).check(r, src, f"{key}.reference.position_m[{i}]"))
    return out


def load_manoeuvres(path: str | Path | None = None) -> dict[str, Manoeuvre]:
    """All manoeuvres of a YAML library (the shipped one when ``path`` is None), by id; each
    with its reference, initial state, duration [s], wind and success tolerance [m].

    Example::

        sorted(load_manoeuvres())       # ['circle', 'climb_1m', 'hover', ...]
    """
    src = Path(path) if path is not None else Path(str(DEFAULT_PATH))
    data = read_yaml(src)
    unknown = [k for k in data if k != "manoeuvres"]
    if unknown:
        raise InputError(f"{src}: unknown key '{unknown[0]}'; expected 'manoeuvres'")
    entries = data.get("manoeuvres")
    if not isinstance(entries, dict) or not entries:
        raise InputError(f"{src}: key 'manoeuvres': expected a non-empty mapping of id -> entry")
    return {mid: _parse_entry(mid, node, str(src)) for mid, node in entries.items()}


def get_manoeuvre(name: str, path: str | Path | None = None) -> Manoeuvre:
    """One manoeuvre by id (positions [m, NED], duration [s]); an unknown id raises
    :class:`~energympc.errors.InputError` listing the available ones.

    Example::

        man = get_manoeuvre("relocate_2m")
        ref, x0 = man.reference(), man.x0(load_params())
        man.duration_s, man.target_position()     # 5.0, array([2., 0., -1.])
    """
    lib = load_manoeuvres(path)
    if name not in lib:
        import difflib

        near = difflib.get_close_matches(name, list(lib), n=1)
        hint = f" (did you mean '{near[0]}'?)" if near else ""
        src = path if path is not None else DEFAULT_PATH
        raise InputError(
            f"{src}: unknown manoeuvre '{name}'{hint}; available: {', '.join(sorted(lib))}"
        )
    return lib[name]
