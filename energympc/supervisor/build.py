"""Builders of the two NMPC controllers the CLI and the studies fly: the embedded NMPC from the
constraints file's tuning (:func:`build_nmpc`), and that NMPC supervised with the cascaded PID
as fallback (:func:`build_supervised`, report 5.2).

The controller modules are imported inside the builders so that listing the registry
(:mod:`energympc.simulation.registry`) stays cheap.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..vehicle.parameters import Constraints, Params

if TYPE_CHECKING:
    from ..control.nmpc import NMPCController
    from . import Supervisor, SupervisorConfig


def nmpc_voltage_limit(params: Params) -> float:
    """The NMPC's loaded-cell-voltage limit [V]: the pack's cut-off plus the supervisor's
    trigger margin (``V_MARGIN_CELL_V``) and ``NMPC_HEADROOM_V``, so that a plan that meets its
    limit never trips the hold-and-land: the supervisor lands only when the NMPC cannot hold it."""
    from .config import NMPC_HEADROOM_V, V_MARGIN_CELL_V

    return float(params.battery["v_min_cell_v"]) + V_MARGIN_CELL_V + NMPC_HEADROOM_V


def build_nmpc(params: Params, constraints: Constraints, *, solver="embedded", mode="rti",
               **overrides) -> NMPCController:  # fmt: skip
    """The NMPC of :mod:`energympc.control.nmpc` from ``constraints.yaml`` tuning plus ``overrides``
    (any :class:`~energympc.ocp.NMPCConfig` field: ``w_energy``, ``energy_eps`` [A],
    ``horizon_s`` [s], ``nodes``, ...); ``solver`` "embedded" (real-time SQP) or "ipopt",
    ``mode`` "rti" or "converged".

    Example::

        nmpc = build_nmpc(load_params(), load_constraints(), horizon_s=1.5)
        u, info = nmpc.step(0.0, x0, reference)     # u = [dR, dP, dF, dFdiff]
    """
    from ..control.nmpc import NMPCConfig, NMPCController

    # the battery limits: the pack's cut-off, kept above the supervisor's landing trigger
    overrides.setdefault("v_min_cell_v", nmpc_voltage_limit(params))
    if "i_max_a" in params.battery:
        overrides.setdefault("i_max_a", float(params.battery["i_max_a"]))
    cfg = NMPCConfig.from_constraints(constraints, **overrides)
    return NMPCController(cfg, params=params, solver=solver, mode=mode)


def build_supervised(
    params: Params,
    constraints: Constraints,
    primary,
    *,
    control_rate_hz: float = 50.0,
    delay_s: float | None = None,
    config: SupervisorConfig | None = None,
    clock=None,
) -> Supervisor:
    """``primary`` (an NMPC) supervised with the cascaded PID as fallback, at
    ``control_rate_hz`` [Hz], compensating ``delay_s`` [s] (default: the identified input delay).

    Example::

        params, constraints = load_params(), load_constraints()
        ctrl = build_supervised(params, constraints, build_nmpc(params, constraints))
        res = simulate(ctrl, get_manoeuvre("hover").reference(), 3.0, params)
    """
    from ..control.pid import CascadedPID
    from . import Supervisor, SupervisorConfig

    delay_s = params.input_delay_s if delay_s is None else delay_s
    fallback = CascadedPID(params, constraints, delay_s=delay_s, control_rate_hz=control_rate_hz)
    cfg = config or SupervisorConfig()
    cfg.control_period_s = 1.0 / control_rate_hz
    cfg.delay_s = delay_s
    return Supervisor(primary, fallback, params, constraints, cfg, clock=clock)
