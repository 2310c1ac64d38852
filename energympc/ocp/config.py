"""The configuration of the OCP (:class:`NMPCConfig`: horizon, weights, bounds, energy options),
its sizes and the stand-in for infinity the QP solver sees; checked when it is made."""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, where
from ..vehicle import model as M
from ..vehicle.parameters import Constraints, load_constraints

NX, NU = M.NX, M.NU  # the plant's state count; an OCP's own is ``ocp.nx`` (battery_rc_states)
NZ = NX + NU
NREF = 13
ENERGY_MEASURES = ("soc_pct", "charge_mah", "energy_wh", "loss_wh")
TRANSCRIPTIONS = ("multiple_shooting", "radau")
# a bound with |value| >= NO_LIMIT is none: the one "no limit" value of the QPs, the NLPs and
# the C (whose EMS_NO_LIMIT the generated energympc_dims.h takes from here)
NO_LIMIT = 1e8
BIG = NO_LIMIT  # (the transcriptions' name for it)
SCALE_KEYS = ("track_scale", "energy_scale")
COLD_STARTS = ("realtime", "converged")

# Sizes that allocate and the horizon, checked when a config is made. The linearisation, the QP
# and the plan grow with the nodes (one RTI step: 1 ms at 25 nodes, 7 ms at 100, 130 ms at 400
# on the development machine, past any control period) and the generated model with the RK4
# substeps (unrolled: 64 substeps build in about a minute); 100000 nodes end in bad_alloc.
MAX_NODES = 1000  # as the optimum's NLP (energympc optimum --nodes)
MAX_RK4_SUBSTEPS = 64
# one RK4 step of the OCP's model at most this long [s] (horizon_s <= nodes * rk4_substeps * it):
# on relocate_2m with 25 nodes and 4 substeps the solves start failing at steps of 3.8 s (all
# of them at 10 s; horizon_s: 1e6 is steps of 10000 s), and the plans stop tracking long before
MAX_RK4_STEP_S = 1.0

# the fields of NMPCConfig.from_constraints by their key in the constraints file
_FILE_KEYS = {"horizon_s": "nmpc.horizon_s", "nodes": "nmpc.nodes",
              "rk4_substeps": "nmpc.rk4_substeps", "Q": "nmpc.Q", "R": "nmpc.R",
              "mayer_factor": "nmpc.mayer_factor", "u_s": "nmpc.u_s", "u_lower": "bounds",
              "u_upper": "bounds", "z_max_m": "bounds.z_max_m"}  # fmt: skip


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
    rk4_substeps: int = 2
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
    track_scale: float | None = 1.0  # None: the first OCP's (with_energy_weight)
    energy_scale: float | None = 1.0
    # energy used over the horizon <= eps (selected measure). In closed loop a plan can meet it
    # by dipping thrust at the horizon end; `energympc pareto` caps u_upper[2] instead.
    energy_eps: float = math.inf
    soc_reserve_pct: float = -math.inf  # SOC at the end of the horizon >= reserve
    slack_penalty: float = 1e4  # exact L1 penalty rho of the soft constraints
    # battery limits (issue 18): rows of the embedded QP on the predicted states, loaded cell
    # voltage >= v_min_cell_v [V] and pack current <= i_max_a [A] at every node, soft: a
    # violation s costs battery_l1 s + battery_l2 s^2 / 2 (IPOPT: a throttle bound instead)
    v_min_cell_v: float = -math.inf
    i_max_a: float = math.inf
    battery_l1: float = 1e4
    battery_l2: float = 1e4
    # a plan older than this [s] is never flown: the embedded RTI cold-starts (energympc_nmpc.h);
    # None: the horizon (a plan whose last node is past)
    max_plan_age_s: float | None = None
    # a cold start in flight (no plan, or one too old; energympc_nmpc.h ems_set_realtime_cold):
    # "realtime" is one Gauss-Newton step a period, the work of a warm step, flown once a step
    # moves the plan's positions by at most cold_settle_m [m]; "converged" runs the whole
    # cold-start SQP in the period. The first plan comes from the pre-flight solve either way.
    cold_start: str = "realtime"
    cold_settle_m: float = 0.05
    hess_reg: float = 1e-8  # Levenberg term added to the QP Hessian (keeps the Riccati PD)
    extra: dict = field(default_factory=dict)

    STRUCTURAL = ("nodes", "rk4_substeps", "transcription", "radau_degree", "battery_rc_states")

    @classmethod
    def from_constraints(cls, constraints: Constraints | None = None, *,
                         w_energy: float | None = None, **overrides) -> NMPCConfig:  # fmt: skip
        """Config from ``constraints.yaml`` (bounds + ``nmpc`` tuning; a value out of range names
        the file and its key), then ``w_energy`` (the normalised weight of
        :meth:`with_energy_weight`, raw ``track_scale`` / ``energy_scale`` if given) and the other
        ``overrides`` (fields as they are)."""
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
        cfg.validate(c.source, _FILE_KEYS)
        if w_energy is not None:
            if "w_track" in overrides:
                raise InputError(
                    "NMPCConfig: key 'w_track': follows 'w_energy' (1 - w_energy); expected "
                    "w_energy alone, or both raw through replace()"
                )
            scales = {k: overrides.pop(k) for k in SCALE_KEYS if k in overrides}
            cfg = cfg.with_energy_weight(w_energy, **scales)
        return cfg.replace(**overrides) if overrides else cfg

    def with_energy_weight(self, w_energy: float, track_scale: float | None = None,
                           energy_scale: float | None = None) -> NMPCConfig:  # fmt: skip
        """The energy-aware tuning of weight ``w_energy`` = w in [0, 1) (report 3, issue 5):
        J = (1 - w) J_track / s_t + w J_energy / s_e, the scales s_t, s_e those of the first OCP
        the controller solves after a reset, tracking-only (None here: taken by
        :class:`~energympc.control.nmpc.NMPCController` at that step, as
        :func:`~energympc.control.tuning.normalised_tuning` takes them for the CLI), or the
        raw ``track_scale`` / ``energy_scale`` given. The same w means the same in the API and
        the CLI's ``--w-energy``."""
        w = w_energy
        if isinstance(w, bool) or not isinstance(w, numbers.Real) or not 0.0 <= w < 1.0:
            raise InputError(f"NMPCConfig: key 'w_energy': expected a weight in [0, 1), got {w!r}")
        return self.replace(w_track=1.0 - float(w), w_energy=float(w), track_scale=track_scale,
                            energy_scale=energy_scale)  # fmt: skip

    def replace(self, **changes) -> NMPCConfig:
        """The config with ``changes`` (fields as they are), checked."""
        bad = [k for k in changes if k not in {f.name for f in dataclasses.fields(self)}]
        if bad:
            raise InputError(f"NMPCConfig: unknown key '{bad[0]}'")
        out = dataclasses.replace(self, **changes)
        out.validate()
        return out

    def validate(self, source: str = "NMPCConfig", keys: dict | None = None) -> None:
        """Every field against its form and range (the module's limits); raises
        :class:`InputError` naming ``source`` and the key (``keys``: a field's name in the file)."""
        keys = keys or {}

        def bad(name: str, form: str):
            got = getattr(self, name)
            raise InputError(f"{where(source, keys.get(name, name))}: expected {form}, got {got!r}")

        def num(name, lo=-math.inf, hi=math.inf, form="a finite number", lo_open=False, inf=False):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or math.isnan(v):
                bad(name, form)
            if not (inf or math.isfinite(v)) or v < lo or v > hi or (lo_open and v == lo):
                bad(name, form)
            return float(v)

        def integer(name, lo, hi, kind=numbers.Real):
            v = getattr(self, name)
            ok = not isinstance(v, bool) and isinstance(v, kind) and math.isfinite(v)
            if not (ok and v == int(v) and lo <= v <= hi):
                bad(name, f"an integer in [{lo}, {hi}]")
            return int(v)

        def vec(name, n, lo=-math.inf, form=None):
            try:
                v = np.asarray(getattr(self, name), dtype=float)
            except (TypeError, ValueError):
                v = np.zeros(0)
            if v.shape != (n,) or not np.all(np.isfinite(v)) or np.any(v < lo):
                bad(name, form or f"{n} finite numbers")
            return v

        h = num("horizon_s", 0.0, form="a positive horizon [s]", lo_open=True)
        nodes = integer("nodes", 2, MAX_NODES)
        substeps = integer("rk4_substeps", 1, MAX_RK4_SUBSTEPS)
        if self.transcription not in TRANSCRIPTIONS:
            bad("transcription", f"one of {TRANSCRIPTIONS}")
        degree = integer("radau_degree", 1, 9)
        per = substeps if self.transcription == "multiple_shooting" else degree
        if h / (nodes * per) > MAX_RK4_STEP_S:
            what = "rk4_substeps" if self.transcription == "multiple_shooting" else "radau_degree"
            bad("horizon_s", f"at most nodes * {what} * {MAX_RK4_STEP_S:g} s = "
                f"{nodes * per * MAX_RK4_STEP_S:g} s (model steps of at most "
                f"{MAX_RK4_STEP_S:g} s; more nodes for a longer horizon)")  # fmt: skip
        integer("battery_rc_states", 0, M.MAX_RC, numbers.Integral)  # a count: no 2.0
        if self.energy_measure not in ENERGY_MEASURES:
            bad("energy_measure", f"one of {ENERGY_MEASURES}")
        vec("Q", NREF, 0.0, f"{NREF} finite weights >= 0")
        vec("R", NU, 0.0, f"{NU} finite weights >= 0")
        lo, hi = vec("u_lower", NU), vec("u_upper", NU)
        if np.any(np.abs(vec("u_s", NU)) > 1.0):  # the commands are normalised to [-1, 1]
            bad("u_s", f"{NU} normalised commands in [-1, 1]")
        vec("wind_mps", 3)
        if np.any(lo > hi):
            bad("u_upper", "u_lower <= u_upper in every entry")
        for k in ("mayer_factor", "w_track", "w_energy", "slack_penalty", "hess_reg",
                  "battery_l1", "battery_l2"):  # fmt: skip
            num(k, 0.0, form="a finite number >= 0")
        if self.max_plan_age_s is not None:
            num("max_plan_age_s", 0.0, form="a positive age [s] (or None: the horizon)",
                lo_open=True, inf=True)  # fmt: skip
        for k in SCALE_KEYS:
            if getattr(self, k) is not None:  # None: the first OCP's (with_energy_weight)
                num(k, 0.0, form="a positive number (or None: the first OCP's)", lo_open=True)
        num("energy_eps", form="a number or inf", inf=True)
        num("soc_reserve_pct", form="a number or -inf", inf=True)
        if num("v_min_cell_v", form="a cell voltage < 5 V (or -inf)", inf=True) >= 5.0:
            bad("v_min_cell_v", "a cell voltage < 5 V (or -inf)")
        num("i_max_a", 0.0, form="a positive current [A] (or inf)", lo_open=True, inf=True)
        num("z_max_m")
        if self.cold_start not in COLD_STARTS:
            bad("cold_start", f"one of {COLD_STARTS}")
        num("cold_settle_m", 0.0, form="a positive distance [m]", lo_open=True)

    @property
    def scales_pending(self) -> tuple[str, ...]:
        """The scales still to be taken from the first OCP (None: :meth:`with_energy_weight`)."""
        return tuple(k for k in SCALE_KEYS if getattr(self, k) is None)

    @property
    def plan_age_limit_s(self) -> float:
        """The age [s] beyond which a plan is never flown (``max_plan_age_s``, or the horizon)."""
        return self.horizon_s if self.max_plan_age_s is None else self.max_plan_age_s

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
