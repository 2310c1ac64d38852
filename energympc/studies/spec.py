"""What a Pareto study runs: :class:`StudySpec`, checked before anything runs (the study's store
keys on its :meth:`~StudySpec.definition`). The study itself: :mod:`energympc.studies.pareto`."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import InputError
from ..limits import check_task_count
from .measures import MEASURES

METHODS = ("weights", "epsilon", "budget")
CONTROLLERS = ("nmpc", "pid")
#: the keys of a sweep file (the flags of ``energympc pareto`` override them)
SWEEP_KEYS = {"manoeuvres", "method", "points", "measure", "weights", "nmpc", "mode",
              "study_id", "description"}  # fmt: skip


@dataclass
class StudySpec:
    """What a Pareto study runs (everything that changes its numbers; the store checks it):
    ``manoeuvre`` id, ``method`` ("weights": energy weight sweep; "epsilon": current cap [A];
    "budget": energy budget of the flight [Wh], :mod:`energympc.control.budget`),
    ``points`` (>= 3), ``measure`` ("charge" [mAh], "soc" [%], "energy" [Wh]), optional explicit
    ``weights`` in [0, 1), the controller and solver, NMPC overrides, input files, seed.

    Example::

        spec = StudySpec(manoeuvre="relocate_2m", points=5).validate()
        df, summary = run_study(spec, out="fronts")     # or pareto_study("relocate_2m")
    """

    manoeuvre: str
    method: str = "weights"
    points: int = 15
    measure: str = "energy"
    weights: tuple | None = None  # explicit sweep in [0, 1); default: 0 .. energy-heavy anchor
    controller: str = "nmpc"
    solver: str = "embedded"
    mode: str = "rti"
    nmpc: dict = field(default_factory=dict)  # NMPCConfig overrides
    manoeuvres_file: str | None = None
    params_file: str | None = None
    seed: int = 0
    initial_soc_pct: float | None = None  # default: the parameter file's
    battery_estimate: str = "ekf"  # the battery state flown on (simulation.battery_estimate)

    def validate(self, source: str = "pareto") -> StudySpec:
        if self.method not in METHODS:
            raise InputError(
                f"{source}: key 'method': expected one of {METHODS}, got {self.method!r}"
            )
        if self.measure not in MEASURES:
            raise InputError(
                f"{source}: key 'measure': expected one of {tuple(MEASURES)}, got {self.measure!r}"
            )
        if not isinstance(self.points, int) or isinstance(self.points, bool) or self.points < 3:
            raise InputError(
                f"{source}: key 'points': expected an integer >= 3, got {self.points!r}"
            )
        check_task_count(self.points, "points", f"{source}: key 'points'")
        if self.method == "budget" and self.measure != "energy":
            raise InputError(f"{source}: key 'measure': method 'budget' expected 'energy' (a "
                             f"budget in Wh), got {self.measure!r}")  # fmt: skip
        if self.controller not in CONTROLLERS:
            raise InputError(f"{source}: key 'controller': expected one of {CONTROLLERS}")
        if self.weights is not None:
            w = np.asarray(self.weights, dtype=float) if _numeric(self.weights) else None
            if w is None or w.ndim != 1 or w.size < 3 or np.any(~np.isfinite(w)):
                raise InputError(
                    f"{source}: key 'weights': expected a list of >= 3 numbers in [0, 1)"
                )
            if np.any(w < 0) or np.any(w >= 1) or np.any(np.diff(w) <= 0) or w[0] != 0:
                raise InputError(
                    f"{source}: key 'weights': expected increasing numbers in [0, 1) starting at 0"
                )
            self.weights = tuple(float(x) for x in w)
            self.points = len(self.weights)
        soc = self.initial_soc_pct
        if soc is not None and not (_numeric(soc) and 0 < float(soc) <= 100):
            raise InputError(f"{source}: key 'initial_soc_pct': expected a SOC in (0, 100] %")
        if not isinstance(self.nmpc, dict):
            raise InputError(f"{source}: key 'nmpc': expected a mapping of NMPCConfig overrides")
        from ..simulation.battery_estimate import KINDS

        if self.battery_estimate not in KINDS:
            raise InputError(f"{source}: key 'battery_estimate': expected one of "
                             f"{', '.join(KINDS)}, got {self.battery_estimate!r}")  # fmt: skip
        return self

    def definition(self) -> dict:
        return asdict(self)


def _numeric(x) -> bool:
    try:
        np.asarray(x, dtype=float)
        return True
    except (TypeError, ValueError):
        return False


def load_sweep(path: str) -> dict:
    """The settings of a sweep file (``studies/*.yaml``: :data:`SWEEP_KEYS`), checked: unknown
    keys, NMPC overrides that are not :class:`~energympc.ocp.NMPCConfig` fields and manoeuvres
    that are not a list of ids are an :class:`InputError` naming the file and the key."""
    from ..vehicle.parameters import read_yaml

    data = read_yaml(path)
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a mapping of sweep settings")
    for k in data:
        if k not in SWEEP_KEYS:
            raise InputError(f"{path}: unknown key '{k}'; expected one of {sorted(SWEEP_KEYS)}")
    nm = data.get("nmpc")
    if nm is not None:
        import dataclasses

        from ..ocp import NMPCConfig

        fields = {f.name for f in dataclasses.fields(NMPCConfig)}
        bad = [k for k in (nm if isinstance(nm, dict) else [None]) if k not in fields]
        if bad:
            raise InputError(
                f"{path}: key 'nmpc': expected a mapping of NMPCConfig fields, got "
                f"{bad[0]!r} (e.g. horizon_s, Q, R, soc_reserve_pct)"
            )
    m = data.get("manoeuvres")
    if m is not None and (not isinstance(m, list) or not all(isinstance(x, str) for x in m)):
        raise InputError(f"{path}: key 'manoeuvres': expected a list of manoeuvre ids")
    return data
