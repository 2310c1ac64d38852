"""Builders of the NMPC controllers the CLI, the studies and the examples fly: the embedded NMPC
from the constraints file's tuning (:func:`build_nmpc`), an NMPC supervised with the cascaded PID
as fallback (:func:`build_supervised`, report 5.2), and the two together with the energy-aware
tuning normalised on the manoeuvre (:func:`build_supervised_nmpc`, report 3 and 5.2): the one
controller ``energympc run``, the robustness study and the examples fly.

The controller modules are imported inside the builders so that listing the registry
(:mod:`energympc.simulation.registry`) stays cheap.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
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
    c_entry: bool | None = None,
) -> Supervisor:
    """``primary`` (an NMPC) supervised with the cascaded PID as fallback, at
    ``control_rate_hz`` [Hz], compensating ``delay_s`` [s] (default: the identified input delay);
    ``c_entry``: whether the C entry point flies it (default: when it can, see
    :class:`~energympc.supervisor.Supervisor`).

    Example::

        params, constraints = load_params(), load_constraints()
        ctrl = build_supervised(params, constraints, build_nmpc(params, constraints))
        res = simulate(ctrl, get_manoeuvre("hover").reference(), 3.0, params)
    """
    from ..control.pid import CascadedPID
    from . import Supervisor, SupervisorConfig

    delay_s = params.input_delay_s if delay_s is None else delay_s
    fallback = CascadedPID(params, constraints, delay_s=delay_s, control_rate_hz=control_rate_hz)
    # a copy: the caller's config may serve other controllers at other rates and delays
    cfg = dataclasses.replace(config or SupervisorConfig(), control_period_s=1.0 / control_rate_hz,
                              delay_s=delay_s)  # fmt: skip
    return Supervisor(primary, fallback, params, constraints, cfg, clock=clock, c_entry=c_entry)


def build_supervised_nmpc(
    params: Params,
    constraints: Constraints,
    reference,
    x0,
    *,
    w_energy: float = 0.0,
    measure: str = "energy",
    track_scale: float | None = None,
    energy_scale: float | None = None,
    solver: str = "embedded",
    mode: str = "rti",
    nmpc_options: dict | None = None,
    supervised: bool = True,
    config: SupervisorConfig | None = None,
    control_rate_hz: float = 50.0,
    delay_s: float | None = None,
    wrap: Callable | None = None,
):
    """The energy-aware NMPC, J = (1-w) J_track/s_t + w J_energy/s_e (report 3), with the scales
    s_t, s_e of the first OCP of ``reference`` from ``x0`` (:func:`normalised_tuning`; given
    ``track_scale`` / ``energy_scale`` replace them), supervised with the PID fallback (report
    5.2) at ``control_rate_hz`` [Hz]. ``nmpc_options``: :func:`build_nmpc` overrides
    (``energy_eps``, ``i_max_a``, ...). ``wrap``: applied to the tuned NMPC before it is
    supervised (fault injection). ``supervised=False``: the NMPC alone, delay-compensated unless
    ``config.delay_compensation`` is off. ``delay_s`` [s]: default the identified input delay.

    Example::

        man = get_manoeuvre("relocate_2m")
        ctrl = build_supervised_nmpc(params, constraints, man.reference(), man.x0(params),
                                     w_energy=0.3, config=SupervisorConfig(clock="cpu"))
    """
    from ..control.delay import DelayCompensated
    from ..control.tuning import FirstOCPFailed, normalised_tuning
    from . import SupervisorConfig

    nmpc = build_nmpc(params, constraints, solver=solver, mode=mode, **(nmpc_options or {}))
    try:
        tuning = normalised_tuning(nmpc, params, reference, x0, w_energy, measure)
    except FirstOCPFailed:  # no plan to take the scales from
        raise _first_ocp_failed(constraints, nmpc_options) from None
    if track_scale:
        tuning["track_scale"] = track_scale
    if energy_scale:
        tuning["energy_scale"] = energy_scale
    nmpc.update_tuning(**tuning)
    primary = wrap(nmpc) if wrap is not None else nmpc
    cfg = config or SupervisorConfig()
    if supervised:
        return build_supervised(params, constraints, primary, control_rate_hz=control_rate_hz,
                                delay_s=delay_s, config=cfg)  # fmt: skip
    if not cfg.delay_compensation:
        return primary
    return DelayCompensated(primary, params, delay_s, (constraints.u_lower, constraints.u_upper))


def _first_ocp_failed(constraints: Constraints, nmpc_options: dict | None):
    from ..errors import InputError

    given = ", ".join(f"{k}={v:g}" for k, v in (nmpc_options or {}).items())
    return InputError(
        f"{constraints.source}: the NMPC's first OCP (tracking-only, converged: the energy "
        f"tuning's scales) failed{' with ' + given if given else ''}: expected settings under "
        "which it solves (keys 'nmpc' and 'bounds')"
    )
