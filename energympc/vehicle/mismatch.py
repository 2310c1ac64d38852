"""Model mismatch (report 4.1.2): the plant runs on perturbed parameters while the controller
keeps the nominal ones.

A :class:`Mismatch` is a set of multiplicative factors on dotted parameter keys. Groups name the
report's cases: ``mass``, ``inertia``, ``thrust`` (c2, c1, c0 of eq. 7), ``diff_torque`` (eq. 8)
and ``gimbal`` (c1, c0 of eq. 12, both axes).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .parameters import Params

GROUPS: dict[str, tuple[str, ...]] = {
    "mass": ("mass_kg",),
    "inertia": ("inertia_kgm2.xx", "inertia_kgm2.yy", "inertia_kgm2.zz"),
    "thrust": ("thrust_n.c2", "thrust_n.c1", "thrust_n.c0"),
    "diff_torque": ("diff_torque_nm.c2", "diff_torque_nm.c1", "diff_torque_nm.c0"),
    "gimbal": ("gimbal_deg.x.c1", "gimbal_deg.x.c0", "gimbal_deg.y.c1", "gimbal_deg.y.c0"),
}


@dataclass
class Mismatch:
    """Model mismatch of the simulated plant: multiplicative factors, dotted parameter key ->
    factor (1.0 = nominal; dimensionless). Groups: ``mass``, ``inertia``, ``thrust``,
    ``diff_torque``, ``gimbal``.

    Example::

        m = Mismatch.parse("mass=1.2,inertia=0.7")
        plant = m.apply(load_params())    # the plant flies 20 % heavier than the controller's model
        simulate(ctrl, ref, 5.0, params, plant_params=plant)
    """

    factors: dict[str, float] = field(default_factory=dict)

    def apply(self, params: Params) -> Params:
        """Perturbed copy of ``params``."""
        if not self.factors:
            return params
        d = params.data

        def get(key):
            node = d
            for k in key.split("."):
                node = node[k]
            return node

        return params.replace(**{k: get(k) * f for k, f in self.factors.items()})

    @classmethod
    def scaled(cls, **groups: float) -> Mismatch:
        """Same factor for every coefficient of a group, e.g. ``scaled(mass=1.2, thrust=0.9)``."""
        factors = {}
        for g, f in groups.items():
            if g not in GROUPS:
                raise InputError(f"mismatch: unknown group '{g}'; expected one of {sorted(GROUPS)}")
            factors.update({k: float(f) for k in GROUPS[g]})
        return cls(factors)

    @classmethod
    def random(
        cls,
        rng: np.random.Generator,
        mass_pct=20.0,
        inertia_pct=30.0,
        thrust_pct=10.0,
        diff_torque_pct=10.0,
        gimbal_pct=10.0,
    ) -> Mismatch:
        """Each coefficient scaled independently by U(1 - pct/100, 1 + pct/100) (report 4.1.2:
        'randomly increase/decrease' the coefficients); mass and inertia as one factor each."""
        pct = dict(
            mass=mass_pct,
            inertia=inertia_pct,
            thrust=thrust_pct,
            diff_torque=diff_torque_pct,
            gimbal=gimbal_pct,
        )
        factors = {}
        for g, keys in GROUPS.items():
            a = pct[g] / 100.0
            if g in ("mass", "inertia"):
                f = 1.0 + rng.uniform(-a, a)
                factors.update({k: f for k in keys})
            else:
                factors.update({k: 1.0 + rng.uniform(-a, a) for k in keys})
        return cls(factors)

    @classmethod
    def parse(cls, text: str, source: str = "--mismatch") -> Mismatch:
        """Parse ``"mass=1.1,thrust=0.95"`` (group or dotted key = factor)."""
        factors = {}
        for item in filter(None, (s.strip() for s in text.split(","))):
            name, sep, value = item.partition("=")
            try:
                f = float(value)
            except ValueError:
                f = float("nan")
            if not sep or not np.isfinite(f) or f <= 0:
                raise InputError(
                    f"{source}: expected GROUP=FACTOR items (factor > 0), e.g. 'mass=1.1', "
                    f"got {item!r}"
                )
            name = name.strip()
            if name in GROUPS:
                factors.update({k: f for k in GROUPS[name]})
            elif any(name in keys for keys in GROUPS.values()):
                factors[name] = f
            else:
                raise InputError(
                    f"{source}: unknown mismatch '{name}'; expected one of {sorted(GROUPS)}"
                )
        return cls(factors)
