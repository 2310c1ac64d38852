"""The configuration of the OCP (:class:`NMPCConfig`: horizon, weights, bounds, energy options),
its sizes and the stand-in for infinity the QP solver sees; checked when it is made."""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..vehicle import model as M
from ..vehicle.parameters import Constraints, load_constraints

NX, NU = M.NX, M.NU  # the plant's state count; an OCP's own is ``ocp.nx`` (battery_rc_states)
NZ = NX + NU
NREF = 13
ENERGY_MEASURES = ("soc_pct", "charge_mah", "energy_wh", "loss_wh")
TRANSCRIPTIONS = ("multiple_shooting", "radau")
BIG = 1e8  # stands for +inf in bounds that the QP solver sees


@dataclass
class NMPCConfig:
    """Tuning and structure of the NMPC. Structural fields (changing them rebuilds the solver):
    ``nodes``, ``rk4_substeps``, ``transcription``, ``radau_degree``, ``battery_rc_states``. All
    others are runtime.

    ``battery_rc_states``: RC voltages in the OCP's state, ``nx = 14 + battery_rc_states``; the
    default is the plant's full battery state (16). 0 is the report's 14-state OCP (13 rigid
    body + SOC, terminal voltage OCV - I R0): the model of :func:`energympc.vehicle.model.get_model`
    with ``n_rc = 0``, which is the full model with the RC voltages held at 0."""

    horizon_s: float = 2.0
    nodes: int = 25
    rk4_substeps: int = 4
    transcription: str = "multiple_shooting"
    radau_degree: int = 4
    battery_rc_states: int = M.MAX_RC
    Q: tuple = (1, 1, 1, 1, 1, 1, 10, 10, 10, 10, 10, 10, 10)
    R: tuple = (1, 1, 1, 1)
    mayer_factor: float = 10.0
    u_s: tuple = (0.0, 0.0, 0.5, 0.0)
    u_lower: tuple = (-1.0, -1.0, 0.0, -1.0)
    u_upper: tuple = (1.0, 1.0, 1.0, 1.0)
    z_max_m: float = 0.0
    wind_mps: tuple = (0.0, 0.0, 0.0)
    # energy hooks (issue 5); the defaults make them inactive
    w_track: float = 1.0
    w_energy: float = 0.0
    energy_measure: str = "energy_wh"  # terminal energy integral V I dt (issue 10)
    track_scale: float = 1.0
    energy_scale: float = 1.0
    # energy used over the horizon <= eps (selected measure). In closed loop a plan can meet it
    # by dipping thrust at the horizon end; `energympc pareto` caps u_upper[2] instead.
    energy_eps: float = math.inf
    soc_reserve_pct: float = -math.inf  # SOC at the end of the horizon >= reserve
    slack_penalty: float = 1e4  # exact L1 penalty rho of the soft constraints
    # battery limits (issue 10), applied by the controller as a throttle bound recomputed every
    # step (energympc.control.nmpc): loaded cell voltage >= v_min_cell_v [V], pack current <= i_max_a [A]
    v_min_cell_v: float = -math.inf
    i_max_a: float = math.inf
    hess_reg: float = 1e-8  # Levenberg term added to the QP Hessian (keeps the Riccati PD)
    extra: dict = field(default_factory=dict)

    STRUCTURAL = ("nodes", "rk4_substeps", "transcription", "radau_degree", "battery_rc_states")

    @classmethod
    def from_constraints(cls, constraints: Constraints | None = None, **overrides) -> NMPCConfig:
        """Config from ``constraints.yaml`` (bounds + ``nmpc`` tuning), then ``overrides``."""
        c = constraints if constraints is not None else load_constraints()
        n = c.nmpc
        q = n["Q"]
        cfg = cls(
            horizon_s=n["horizon_s"],
            nodes=n["nodes"],
            rk4_substeps=n["rk4_substeps"],
            Q=tuple(q["v"] + q["w"] + q["p"] + q["q"]),
            R=tuple(n["R"]),
            mayer_factor=n["mayer_factor"],
            u_s=tuple(n["u_s"]),
            u_lower=tuple(c.u_lower),
            u_upper=tuple(c.u_upper),
            z_max_m=c.z_max_m,
        )
        return cfg.replace(**overrides)

    def replace(self, **changes) -> NMPCConfig:
        bad = [k for k in changes if k not in {f.name for f in dataclasses.fields(self)}]
        if bad:
            raise InputError(f"NMPCConfig: unknown key '{bad[0]}'")
        out = dataclasses.replace(self, **changes)
        out.validate()
        return out

    def validate(self) -> None:
        def vec(name, n):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise InputError(f"NMPCConfig: key '{name}': expected {n} finite numbers")
            return v

        if not (self.horizon_s > 0 and math.isfinite(self.horizon_s)):
            raise InputError("NMPCConfig: key 'horizon_s': expected a positive number")
        if int(self.nodes) != self.nodes or self.nodes < 2:
            raise InputError("NMPCConfig: key 'nodes': expected an integer >= 2")
        if int(self.rk4_substeps) != self.rk4_substeps or self.rk4_substeps < 1:
            raise InputError("NMPCConfig: key 'rk4_substeps': expected an integer >= 1")
        if self.transcription not in TRANSCRIPTIONS:
            raise InputError(f"NMPCConfig: key 'transcription': expected one of {TRANSCRIPTIONS}")
        if self.radau_degree not in (1, 2, 3, 4, 5, 6, 7, 8, 9):
            raise InputError("NMPCConfig: key 'radau_degree': expected an integer in [1, 9]")
        n_rc = self.battery_rc_states
        if (
            isinstance(n_rc, bool)
            or not isinstance(n_rc, numbers.Integral)
            or not (0 <= n_rc <= M.MAX_RC)
        ):
            raise InputError(
                f"NMPCConfig: key 'battery_rc_states': expected an integer in [0, {M.MAX_RC}]"
            )
        if self.energy_measure not in ENERGY_MEASURES:
            raise InputError(f"NMPCConfig: key 'energy_measure': expected one of {ENERGY_MEASURES}")
        if np.any(vec("Q", 13) < 0) or np.any(vec("R", 4) < 0):
            raise InputError("NMPCConfig: keys 'Q', 'R': expected non-negative weights")
        lo, hi = vec("u_lower", 4), vec("u_upper", 4)
        vec("u_s", 4), vec("wind_mps", 3)
        if np.any(lo > hi):
            raise InputError("NMPCConfig: keys 'u_lower', 'u_upper': expected lower <= upper")
        for k in ("mayer_factor", "w_track", "w_energy", "slack_penalty", "hess_reg"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"NMPCConfig: key '{k}': expected a finite number >= 0")
        for k in ("track_scale", "energy_scale"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"NMPCConfig: key '{k}': expected a positive number")
        if math.isnan(self.energy_eps) or math.isnan(self.soc_reserve_pct):
            raise InputError("NMPCConfig: keys 'energy_eps', 'soc_reserve_pct': not a number")
        if math.isnan(self.v_min_cell_v) or self.v_min_cell_v >= 5.0:
            raise InputError("NMPCConfig: key 'v_min_cell_v': expected a cell voltage < 5 V")
        if not self.i_max_a > 0:
            raise InputError("NMPCConfig: key 'i_max_a': expected a positive current [A]")
        if not math.isfinite(self.z_max_m):
            raise InputError("NMPCConfig: key 'z_max_m': expected a finite number")

    @property
    def h(self) -> float:
        return self.horizon_s / self.nodes

    @property
    def nx(self) -> int:
        """States of the OCP: 14 + battery_rc_states."""
        return M.NX_BASE + int(self.battery_rc_states)


# --------------------------------------------------------------------------------------------
def soft_constraint_bounds(cfg: NMPCConfig) -> tuple[float, float]:
    """(eps, reserve) with +-inf replaced by the solver's BIG."""
    eps = cfg.energy_eps if math.isfinite(cfg.energy_eps) else BIG
    res = cfg.soc_reserve_pct if math.isfinite(cfg.soc_reserve_pct) else -BIG
    return min(eps, BIG), max(res, -BIG)


# --------------------------------------------------------------------------------------------
