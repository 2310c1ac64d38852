"""The NMPC controller (report 3): the OCP of :mod:`energympc.ocp` solved every control step by
the embedded real-time SQP (default) or by IPOPT (reference), behind the protocol of
:mod:`energympc.control.protocol`.

    ctrl = NMPCController(NMPCConfig.from_constraints(), solver="embedded", mode="rti")
    u, info = ctrl.step(t, x, reference)

Warm start: the previous plan shifted in time by the elapsed time (states interpolated, inputs
held), and for the embedded solver the shifted input active set and multipliers. A failed or
non-finite solve never reaches the actuators: the controller returns the previous plan's input
for the current time, clipped to the bounds, with ``info["status"]`` the reason and
``info["ok"] = False``.

The embedded RTI (``solver="embedded", mode="rti"``) is the C loop of
``energympc/solvers/rti.c`` (what ``energympc export-c`` ships): shift, warm start, cold start,
fallback input and statuses are all in C; per step Python packs the measured state and the
reference over the horizon and makes one call. ``info["solver_status"]`` is the C status as it
came (ok, max_iter, infeasible, nonfinite, factorization, bad_input, qp_max_iter,
line_search, warming). Whether to fly is the C's policy, read from its ``fly`` flag (``rti.c``
``flyable``): a converged step, or a cold start (first step, or after ``reset``) that stopped at
its SQP iteration limit (``rti_init_iterations``) or at a failed line search with every QP
converged (its last accepted iterate): ``info["status"] = "ok"`` with ``solver_status``
"max_iter" or "line_search" and ``info["note"]`` saying so. A plan older than
``cfg.max_plan_age_s`` is never flown; the cold start that follows in flight is real-time
(``cfg.cold_start``): one Gauss-Newton step a period, "warming" (not flown) until a step moves
the plan's positions by at most ``cfg.cold_settle_m``.
The converged mode keeps its globalisation (line search, exact-Hessian switch) in Python around
the same compiled QP. ``update_tuning(...)`` changes any runtime field of the config (weights,
bounds, horizon length, energy options) without rebuilding; structural fields (nodes, substeps,
transcription, degree, battery_rc_states) rebuild the solver.

State count: the OCP's state has ``nx = 14 + cfg.battery_rc_states`` entries (default 16, the
plant's full battery state; 0 gives the report's 14-state OCP). ``step`` takes the plant's full
state (16) or the OCP's own (nx), and the controller keeps the first nx entries (a reduced OCP
drops the RC voltages). ``info["predicted_x"]`` always has the plant's 16 columns: a reduced
plan is padded with RC voltages of 0, which is exactly what the reduced model is (the full
model with V_RC held at 0), so the supervisor's voltage checks on it evaluate the OCP's own
model. ``info["ocp_nx"]`` says which state count planned.

Battery limits (``cfg.v_min_cell_v``, ``cfg.i_max_a``; issue 18). The embedded solver imposes
them on the predicted states: rows of its QP at every node, the model's loaded cell voltage
>= v_min and pack current <= i_max, linearised at the iterate (``qp.c``), soft with an L1 and an
L2 weight (``cfg.battery_l1``, ``cfg.battery_l2``). ``info["battery_slack_v"]`` [V] and
``info["battery_slack_a"]`` [A] are the largest slacks of the QP that planned,
``info["v_cell_plan_min"]`` the plan's lowest linearised cell voltage. IPOPT's NLP has no
battery rows: with IPOPT the limits are a throttle bound (the largest throttle that keeps both
at the present state and at every node of the last plan, exact, ``info["throttle_cap"]``).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import time
from functools import lru_cache

import casadi as ca
import numpy as np

from ..errors import FLIGHT_ERRORS, InputError
from ..ocp import NMPCConfig, build_ocp
from ..ocp.config import SCALE_KEYS
from ..solvers.codegen import DEFAULT_FLAGS
from ..solvers.fastcall import FastFunction
from ..vehicle import model as M
from ..vehicle.parameters import Constraints, Params, load_params
from .reference import Reference
from .warm_start import shift_active, shift_plan

__all__ = ["NMPCConfig", "NMPCController"]

_EXTRA_OPTIONS = {"control_rate_hz", "delay_s"}  # accepted from the controller registry
MAX_ITERATIONS = 10_000  # SQP iterations of one step (converged mode, cold start): a bound


def _check_options(tol, max_iter, rti_init_iterations) -> None:
    """The solver options, checked when the controller is made (a bad one would fail every
    step: the C loop refuses it at the first)."""
    if isinstance(tol, bool) or not isinstance(tol, numbers.Real) or not 0 < tol < math.inf:
        raise InputError(f"NMPC: option 'tol': expected a positive number, got {tol!r}")
    for name, v in (("max_iter", max_iter), ("rti_init_iterations", rti_init_iterations)):
        if name == "max_iter" and v is None:
            continue
        if (
            isinstance(v, bool)
            or not isinstance(v, numbers.Integral)
            or not (1 <= v <= MAX_ITERATIONS)
        ):
            raise InputError(
                f"NMPC: option '{name}': expected an integer in [1, {MAX_ITERATIONS}], got {v!r}"
            )


class NMPCController:
    """NMPC with ``solver`` "embedded" (real-time SQP, multiple shooting only) or "ipopt";
    ``mode`` "rti" (one SQP iteration per step) or "converged"; ``warm`` (IPOPT) shifts the
    previous solution, otherwise IPOPT starts every step from the hover guess. ``options``: config
    fields; ``w_energy`` among them is the normalised weight of
    :meth:`NMPCConfig.with_energy_weight` (scales of the first OCP unless given)."""

    def __init__(
        self,
        config: NMPCConfig | Params | None = None,
        constraints: Constraints | None = None,
        *,
        solver: str = "embedded",
        mode: str = "rti",
        params: Params | None = None,
        warm: bool = True,
        max_iter: int | None = None,
        tol: float = 1e-6,
        rti_init_iterations: int = 50,
        **options,
    ):
        if isinstance(config, Params):  # registry form: NMPCController(params, constraints)
            params, config = config, None
        extra = {k: v for k, v in options.items() if k not in _EXTRA_OPTIONS}
        if config is None:
            config = NMPCConfig.from_constraints(constraints, **extra)
        elif "w_energy" in extra:  # a weight: the same meaning as in from_constraints
            scales = {k: extra.pop(k) for k in SCALE_KEYS if k in extra}
            config = config.with_energy_weight(extra.pop("w_energy"), **scales).replace(**extra)
        elif extra:
            config = config.replace(**extra)
        config.validate()
        if solver not in ("embedded", "ipopt"):
            raise InputError(f"NMPC: solver '{solver}': expected 'embedded' or 'ipopt'")
        if mode not in ("rti", "converged"):
            raise InputError(f"NMPC: mode '{mode}': expected 'rti' or 'converged'")
        if solver == "embedded" and config.transcription != "multiple_shooting":
            raise InputError("NMPC: the embedded solver needs transcription 'multiple_shooting'")
        _check_options(tol, max_iter, rti_init_iterations)
        self.solver_kind, self.mode, self.warm = solver, mode, warm
        self.tol, self.rti_init_iterations = float(tol), int(rti_init_iterations)
        self.max_iter = int(max_iter or 100)  # the converged SQP's (RTI: one iteration a step)
        self.cfg = config
        self._auto = config.scales_pending  # scales this tuning takes from the first OCP
        self.params = params or load_params()
        self.pv = M.param_vector(self.params)
        self._build()
        self.reset(None)
        self._push_config()

    # construction / tuning ---------------------------------------------------------------------
    def _build(self):
        self.ocp = build_ocp(self.cfg)
        self._grid = None  # (h, reference times, node times) of the C RTI's step
        self._c_rti = self.solver_kind == "embedded" and self.mode == "rti"
        if self._c_rti:
            from ..solvers.embedded import RTISolver

            self.solver = RTISolver(self.ocp)
            self.solver_name = "sqp-rti/riccati-pdas"
        elif self.solver_kind == "embedded":  # the converged SQP (the RTI is the C loop)
            from ..solvers.embedded import EmbeddedSolver

            self.solver = EmbeddedSolver(self.ocp)
            self.solver_name = "sqp-converged/riccati-pdas"
        else:
            from ..solvers.ipopt import IpoptSolver

            self.solver = IpoptSolver(self.ocp)
            tr = "ms" if self.cfg.transcription == "multiple_shooting" else "radau"
            self.solver_name = f"ipopt-{'warm' if self.warm else 'cold'}/{tr}"
        self.name = f"nmpc[{self.solver_name}]"
        self._structure = tuple(getattr(self.cfg, k) for k in NMPCConfig.STRUCTURAL)
        self._prepare_limits()

    def _prepare_limits(self) -> None:
        """Compile (or load from the cache) the plan's throttle-cap function before the first
        control step when the config sets battery limits: built inside a step, it would make
        that step late."""
        cfg = self.cfg
        if self.solver_kind == "ipopt" and (math.isfinite(cfg.v_min_cell_v) or
                                            math.isfinite(cfg.i_max_a)):  # fmt: skip
            n_rc, n = self.ocp.nx - M.NX_BASE, self.ocp.N + 1
            _throttle_cap_map(n_rc, n + 1)  # the present state and the plan's nodes
            if n_rc != M.MAX_RC:  # a reduced OCP: the plan and the plant's state apart
                _throttle_cap_map(n_rc, n)
            for k in {n_rc, M.MAX_RC}:  # the measurement: the OCP's state or the plant's
                _throttle_cap_map(k, 1)
                _pack_operating(k)

    def update_tuning(self, **changes) -> None:
        """Change config fields as they are (weights, bounds, horizon_s, energy options: no
        rebuild; nodes, rk4_substeps, transcription, radau_degree, battery_rc_states: rebuild).
        Checked here: a bad value raises :class:`InputError` naming the key, and the config in
        use stays. A scale set to None is taken from the next step's OCP (the first after a
        reset)."""
        cfg = self.cfg.replace(**changes)
        auto = set(self._auto)
        for k in SCALE_KEYS:
            if k in changes:
                (auto.add if changes[k] is None else auto.discard)(k)
        self.cfg, self._auto, self._dirty = cfg, tuple(k for k in SCALE_KEYS if k in auto), True
        if tuple(getattr(self.cfg, k) for k in NMPCConfig.STRUCTURAL) != self._structure:
            self._build()
            self.reset(None)
        else:
            self._prepare_limits()
        self._push_config()

    def set_v_min_cell_v(self, v_min_cell_v: float) -> None:
        """The cell-voltage limit [V] alone, every step if need be: the embedded RTI's QP rows
        are set in place (``update_tuning`` would push the whole configuration into C)."""
        if not (self._c_rti and not self._dirty and math.isfinite(v_min_cell_v)):
            self.update_tuning(v_min_cell_v=v_min_cell_v)
            return
        self.cfg = dataclasses.replace(self.cfg, v_min_cell_v=float(v_min_cell_v))
        self.solver.set_battery_limits(self.cfg)

    def reset(self, x0=None, t0: float = 0.0) -> None:
        self._dirty = True
        if self._c_rti:
            self.solver.reset()
        self._py_plan = None  # (t, w) of the last successful solve
        self._act = np.zeros(self.ocp.N * M.NU, dtype=np.int32)
        if self.solver_kind == "embedded" and not self._c_rti:
            from ..solvers.embedded import n_candidates

            self._lam = np.zeros(n_candidates(self.ocp))  # the QP's row multipliers
        else:
            self._lam = np.zeros(0)
        if self._auto:  # a new run: its first OCP gives the scales again
            self.cfg = self.cfg.replace(**dict.fromkeys(self._auto))

    @property
    def _plan(self):
        """(t, w) of the stored plan (the C loop's for the embedded RTI), None before the first."""
        if self._c_rti:
            info = self.solver.info
            return (info.t_plan, self.solver.plan.copy()) if info.plan_valid else None
        return self._py_plan

    @_plan.setter
    def _plan(self, value):
        self._py_plan = value

    def sync_c(self) -> None:
        """Push the config, model parameters and hover input into the C loop (when changed)."""
        if self._c_rti and self._dirty:
            n_cold = self.rti_init_iterations
            self.solver.configure(self.cfg, self.pv, self._hover_u(), cold_iterations=n_cold,
                                  tol=self.tol)  # fmt: skip
            self._dirty = False

    def _push_config(self) -> None:
        """The C loop takes the tuning when it is set, so that a value its setters refuse is an
        error here, not a failure of every step after (scales still to be taken: at the step)."""
        if self.cfg.scales_pending:
            return
        try:
            self.sync_c()
        except ValueError as e:
            raise InputError(f"NMPC: the tuning {e}") from None

    def _take_scales(self, t: float, x: np.ndarray, reference: Reference) -> bool:
        """The pending scales (``cfg.track_scale`` / ``energy_scale`` None) from this OCP,
        tracking-only (:func:`energympc.control.tuning.first_ocp_scales`); False if it failed
        (the scales stay pending)."""
        from .tuning import FirstOCPFailed, first_ocp_scales

        spec, auto, pending = self.cfg, self._auto, self.cfg.scales_pending
        self._auto = ()  # the inner reset must not clear the scales it sets
        try:
            scales = first_ocp_scales(self, reference, x, t, spec.energy_measure)
        except FirstOCPFailed:
            scales = None
        finally:
            self._auto = auto
        if scales is None:
            self.cfg = spec
        else:
            self.cfg = spec.replace(**{k: scales[k] for k in pending})
        self._dirty = True
        self._push_config()
        return scales is not None

    # helpers ------------------------------------------------------------------------------------
    def parameters(self, t: float, reference: Reference) -> np.ndarray:
        """Runtime parameter vector for time ``t`` (x_ref sampled over the horizon)."""
        h = self.cfg.h
        x_ref = reference.states(t + self.ocp.ref_times(h))
        return self.ocp.layout.pack(self.cfg, self.pv, x_ref, h)

    def _hover_u(self) -> np.ndarray:
        return np.clip(M.hover_trim(self.pv), self.cfg.u_lower, self.cfg.u_upper)

    def battery_bounds(self, x: np.ndarray):
        """(lo, hi, cap) of the inputs under the battery limits with IPOPT (module docstring), or
        None when the config sets none or the embedded QP carries them as rows. ``x``: the
        measured state."""
        cfg = self.cfg
        if self.solver_kind != "ipopt" or not (math.isfinite(cfg.v_min_cell_v) or
                                               math.isfinite(cfg.i_max_a)):  # fmt: skip
            return None
        vmin = cfg.v_min_cell_v if math.isfinite(cfg.v_min_cell_v) else -1e3
        imax = cfg.i_max_a if math.isfinite(cfg.i_max_a) else 1e9
        plan = self._plan
        if plan is None:
            cap = float(self._caps(np.asarray(x, float)[None, :], np.zeros(1), vmin, imax)[0])
        else:
            X, U = self.ocp.unpack(plan[1])
            dd = np.concatenate(
                [U[:1, M.IDFDIFF], U[:, M.IDFDIFF], U[-1:, M.IDFDIFF]]
            )  # the present state, the nodes
            if X.shape[1] == len(x):  # one call for the present state and the plan's nodes
                caps = self._caps(np.vstack([x, X]), dd, vmin, imax)
            else:  # a reduced OCP: the measurement has the plant's RC voltages
                caps = np.concatenate([self._caps(x[None, :], dd[:1], vmin, imax),
                                       self._caps(X, dd[1:], vmin, imax)])  # fmt: skip
            cap = float(caps[0])
            if np.all(np.isfinite(caps[1:])):
                cap = min(cap, float(caps[1:].min()))
        lo = np.array(cfg.u_lower, float)
        hi = np.array(cfg.u_upper, float)
        if math.isfinite(cap):
            hi[M.IDF] = min(hi[M.IDF], max(cap, lo[M.IDF]))
        return lo, hi, cap

    def _caps(self, X: np.ndarray, dd: np.ndarray, vmin: float, imax: float) -> np.ndarray:
        """Throttle caps at the states ``X`` (n, nx) with differential commands ``dd`` (n,)."""
        f = _throttle_cap_map(X.shape[1] - M.NX_BASE, X.shape[0])
        a = f.arg
        a["x"].T[...] = X
        a["dd"][:] = dd
        a["p"][:] = self.pv
        a["vmin"][:] = vmin
        a["imax"][:] = imax
        f.call()
        return f.res["cap"].copy()

    def _battery_slacks(self, x: np.ndarray, u: np.ndarray, info: dict) -> None:
        """Shortfall of the applied input against the battery limits (module docstring)."""
        cfg = self.cfg
        f = _pack_operating(len(x) - M.NX_BASE)
        f.arg["x"][:], f.arg["u"][:], f.arg["p"][:] = x, u, self.pv
        f.call()
        v, cur = float(f.res["V"][0]), float(f.res["I"][0])
        v_cell = v / float(self.params.battery["cells"])
        info["battery_slack_v"] = max(0.0, cfg.v_min_cell_v - v_cell)
        info["battery_slack_a"] = max(0.0, cur - cfg.i_max_a)

    def _shifted(self, t: float):
        """Previous plan moved to start at ``t`` (:func:`.warm_start.shift_plan`; collocation:
        the previous solution as is); None if there is none."""
        if self._plan is None:
            return None
        t_prev, w_prev = self._plan
        if self.cfg.transcription != "multiple_shooting":
            return w_prev
        return shift_plan(self.ocp, w_prev, t_prev, t, self.cfg.h)

    def _measured(self, x) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(the OCP's state, the measurement) from the plant's full state (16) or the OCP's
        own (nx); a reduced OCP keeps the first nx entries. (None, None) for any other shape.
        The battery limits use the whole measurement (with its RC voltages, when given and
        finite; the OCP's state otherwise)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape not in ((M.NX,), (self.ocp.nx,)):
            return None, None
        x_ocp = x[: self.ocp.nx]
        return x_ocp, (x if np.isfinite(x).all() else x_ocp)

    def pad_plan_states(self, X: np.ndarray) -> np.ndarray:
        """Plan states with the plant's NX columns (RC voltages of a reduced OCP: 0)."""
        if X.shape[1] == M.NX:
            return X
        return np.hstack([X, np.zeros((X.shape[0], M.NX - X.shape[1]))])

    def _fallback_u(self, t: float) -> np.ndarray:
        if self._plan is None:
            return self._hover_u()
        t_prev, w_prev = self._plan
        _, U = self.ocp.unpack(w_prev)
        k = int(min(max((t - t_prev) / self.cfg.h, 0.0), self.ocp.N - 1))
        u = U[k] if np.all(np.isfinite(U[k])) else self._hover_u()
        return np.clip(u, self.cfg.u_lower, self.cfg.u_upper)

    def _shift_active(self, t: float):
        if self._plan is not None:
            shift_active(self._act, self._lam, self._plan[0], t, self.cfg.h,
                         self.solver.lib.shift_duals)  # fmt: skip

    def plan_cost_terms(self, info: dict, reference: Reference) -> tuple[float, float]:
        """(J_track, J_energy) of the plan a step returned (``info``), under the current tuning:
        the OCP's own unweighted tracking cost sum h l + mayer l_nc (eq. 14-19) and the energy
        used over the horizon in the selected measure (multiple shooting only)."""
        if getattr(self, "_cost_terms", None) is None:
            self._cost_terms = self.ocp.cost_terms_function()
        T = np.asarray(info["predicted_t"], float)
        X = np.asarray(info["predicted_x"])[:, : self.ocp.nx]
        w = self.ocp.pack_w(X, info["predicted_u"])
        j_track, j_energy = self._cost_terms(w, self.parameters(float(T[0]), reference))
        return float(j_track), float(j_energy)

    # the protocol ---------------------------------------------------------------------------------
    def step(self, t: float, x: np.ndarray, reference: Reference) -> tuple[np.ndarray, dict]:
        """Input for time ``t`` from measured state ``x``. ``info``: status, ok, solve_ms (wall
        time of this call), cpu_ms (the process's CPU time: the computation without the
        preemption a shared machine adds), iterations, cost (the SQP's cost at its last
        linearisation point; for IPOPT the optimum), predicted_x/u/t, and for the embedded
        solver prep_ms / feedback_ms (the two RTI phases) and qp_iterations."""
        cfg = self.cfg  # two lookups, not the scales_pending tuple: this is the hot path
        if (cfg.track_scale is None or cfg.energy_scale is None) and not self._take_scales(
            t, x, reference
        ):
            self._cpu0 = time.process_time()
            info = {"mode": self.mode, "solver": self.solver_name, "ocp_nx": self.ocp.nx}
            return self._fail(t, time.perf_counter(), "scales_failed", info)
        t0 = time.perf_counter()
        self._cpu0 = time.process_time()
        if self._c_rti:
            return self._step_c(t, t0, x, reference)
        x, x_meas = self._measured(x)
        info = {"mode": self.mode, "solver": self.solver_name, "ocp_nx": self.ocp.nx}
        if x is None or not np.all(np.isfinite(x)):
            return self._fail(t, t0, "nonfinite", info)
        P = self.parameters(t, reference)
        guess = self._shifted(t) if (self.warm or self.solver_kind == "embedded") else None
        if guess is None:
            guess = self.ocp.initial_guess(x, self._hover_u())
        cfg, limited = self.cfg, self.battery_bounds(x_meas)
        if limited is not None:  # the same config with the throttle bound of this step
            cfg = dataclasses.replace(cfg, u_upper=tuple(limited[1]))
            info["throttle_cap"] = limited[2]
        if self.solver_kind == "embedded":  # the converged SQP (the RTI is _step_c)
            self._shift_active(t)
            try:
                r = self.solver.solve(x, P, cfg, guess, self._act, self._lam,
                                      max_iter=self.max_iter, tol=self.tol)  # fmt: skip
            except FLIGHT_ERRORS as e:  # never let a solver failure reach the actuators ...
                from ..errors import exception_record

                # ... but it is a bug, not a QP failure: record it with its traceback
                # (re-raised under ENERGYMPC_STRICT=1, as in the test suite)
                info["traceback"] = exception_record(e)
                return self._fail(t, t0, f"exception:{e.__class__.__name__}", info)
            info.update(prep_ms=r["prep_ms"], feedback_ms=r["feedback_ms"],
                        qp_iterations=r["qp_iterations"], battery_slack_v=r["slack_v"],
                        battery_slack_a=r["slack_i"])  # fmt: skip
            if r["ok"]:
                self._act, self._lam = r["act"], r["lam"]
        else:
            r = self.solver.solve(x, P, cfg, guess)
        w = r["w"][: self.ocp.nw]
        info.update(iterations=r["iterations"], cost=r["cost"])
        X, U = self.ocp.unpack(w)
        if not r["ok"] or not np.all(np.isfinite(U[0])):
            return self._fail(t, t0, r["status"] if not r["ok"] else "nonfinite", info)
        self._plan = (t, w)
        u = np.clip(U[0], cfg.u_lower, cfg.u_upper)
        if limited is not None:
            self._battery_slacks(x_meas, u, info)
        info.update(
            status="ok", ok=True, solve_ms=(time.perf_counter() - t0) * 1e3,
            cpu_ms=(time.process_time() - self._cpu0) * 1e3,
            predicted_x=self.pad_plan_states(X), predicted_u=U,
            predicted_t=t + self.ocp.node_times(self.cfg.h),
        )  # fmt: skip
        return u, info

    def _step_c(self, t, t0, x, reference):
        """The embedded RTI: one call into the C loop (see the module docstring)."""
        from ..solvers.embedded import STATUS

        # the OCP's state (_measured's, without the finiteness test of the whole measurement,
        # which only the throttle cap of the Python path uses; the C takes NaN states)
        x = np.asarray(x, dtype=float).reshape(-1)
        nx = self.ocp.nx
        info = {"mode": self.mode, "solver": self.solver_name, "ocp_nx": nx}
        if x.shape != (M.NX,) and x.shape != (nx,):
            return self._fail(t, t0, "nonfinite", info)
        x = x[:nx]
        S = self.solver
        h = self.cfg.h
        if self._grid is None or self._grid[0] != h:  # the horizon's time grids, once per h
            self._grid = (h, self.ocp.ref_times(h), self.ocp.node_times(h))
        try:
            self.sync_c()
            code = S.step(t, x, reference.states(t + self._grid[1]))
        except FLIGHT_ERRORS as e:  # as in the Python path: recorded, never flown
            from ..errors import exception_record

            info["traceback"] = exception_record(e)
            return self._fail(t, t0, f"exception:{e.__class__.__name__}", info)
        ci = S.info
        status = STATUS.get(code, f"status_{code}")
        ok = bool(ci.fly)  # the policy is the C's (rti.c flyable)
        u = S.u0.copy()
        info.update(
            status="ok" if ok else status, ok=ok, solver_status=status,
            cold_start=bool(ci.cold_start), qp_status=STATUS.get(ci.qp_status, ci.qp_status),
            iterations=ci.iterations, qp_iterations=ci.qp_iterations,
            qp_dual_iterations=ci.qp_dual_iterations, factorizations=ci.factorizations,
            cost=ci.cost, prep_ms=ci.prep_ms, feedback_ms=ci.feedback_ms,
            c_ms=ci.prep_ms + ci.feedback_ms, plan_age_s=ci.plan_age_s,
        )  # fmt: skip
        if math.isfinite(self.cfg.v_min_cell_v) or math.isfinite(self.cfg.i_max_a):
            info.update(battery_slack_v=ci.slack_v, battery_slack_a=ci.slack_i,
                        v_cell_plan_min=ci.v_cell_plan)  # fmt: skip
        if ok:
            if code in (1, 7):
                why = "at rti_init_iterations" if code == 1 else "at a failed line search"
                info["note"] = (
                    f"cold start stopped {why}: its last accepted iterate is flown "
                    "(the next steps are real-time iterations from it)"
                )
            X, U = self._plan_views(S.plan)
            info.update(predicted_x=X, predicted_u=U, predicted_t=t + self._grid[2])
        info.update(solve_ms=(time.perf_counter() - t0) * 1e3,
                    cpu_ms=(time.process_time() - self._cpu0) * 1e3)  # fmt: skip
        return u, info

    def _plan_views(self, plan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pad_plan_states(X), U) of ``ocp.unpack`` of the C loop's plan (multiple shooting:
        w = [x_0 u_0 ... x_N]): the same values, as views of one copy of it for the full state
        (the hot path: no stacking)."""
        N, nz, nx = self.ocp.N, self.ocp.nz, self.ocp.nx
        # (N + 1) rows of nz: w, then the inputs' place of node N (unused); a copy, as the C
        # loop overwrites its plan at the next step
        buf = np.empty((N + 1) * nz)
        buf[: plan.size] = plan
        rows = buf.reshape(N + 1, nz)
        if nx == M.NX:
            return rows[:, :nx], rows[:N, nx:]
        X = np.zeros((N + 1, M.NX))  # a reduced OCP: the plant's RC voltages at 0
        X[:, :nx] = rows[:, :nx]
        return X, rows[:N, nx:]

    def _fail(self, t, t0, status, info):
        u = self._fallback_u(t)
        info.update(status=status, ok=False, solve_ms=(time.perf_counter() - t0) * 1e3,
                    cpu_ms=(time.process_time() - self._cpu0) * 1e3)  # fmt: skip
        info.setdefault("iterations", 0)
        info.setdefault("cost", math.nan)
        return u, info


# --------------------------------------------------------------------------------------------
@lru_cache(maxsize=8)
def _throttle_cap_map(n_rc: int, n: int) -> FastFunction:
    """The model's throttle cap (dF only) over the ``n`` nodes of a plan, compiled once per
    shape (cached by :mod:`energympc.solvers.codegen`), called on preallocated buffers:
    evaluated every step with battery limits, where a call through CasADi costs ~60 us."""
    f = M.get_model(n_rc).throttle_cap
    x, dd = ca.SX.sym("x", f.size1_in(0), n), ca.SX.sym("dd", n)
    p, vmin, imax = ca.SX.sym("p", M.NP), ca.SX.sym("vmin"), ca.SX.sym("imax")
    caps = [f(x[:, k], dd[k], p, vmin, imax)[0] for k in range(n)]
    g = ca.Function(f"nmpc_throttle_cap_{n_rc}_{n}", [x, dd, p, vmin, imax], [ca.vertcat(*caps)],
                    ["x", "dd", "p", "vmin", "imax"], ["cap"])  # fmt: skip
    return FastFunction(g, flags=DEFAULT_FLAGS)


@lru_cache(maxsize=4)
def _pack_operating(n_rc: int) -> FastFunction:
    """(x, u, p) -> (terminal voltage [V], current [A]) of the model, as
    :func:`_throttle_cap_map`."""
    x, u, p = ca.SX.sym("x", M.NX_BASE + n_rc), ca.SX.sym("u", M.NU), ca.SX.sym("p", M.NP)
    V, cur, _, _ = M.operating_point(x, u, p)
    g = ca.Function(f"nmpc_pack_operating_{n_rc}", [x, u, p], [V, cur], ["x", "u", "p"],
                    ["V", "I"])  # fmt: skip
    return FastFunction(g, flags=DEFAULT_FLAGS)
