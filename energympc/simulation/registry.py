"""Controller registry: name -> factory, shared by ``energympc simulate`` and the studies.

A factory is called as ``factory(params, constraints, **options)`` and returns an object that
follows :class:`energympc.control.protocol.Controller`. Register another controller with::

    @register("my-ctrl", "one line for --help")
    def _mine(params, constraints, *, control_rate_hz=50.0, delay_s=None, **_ignored):
        return MyController(params, constraints)

``energympc simulate`` passes ``control_rate_hz`` and ``delay_s`` (the input delay the plant has
and the controller may compensate); a factory takes what it needs and ignores the rest.

Imports live inside the factories so that listing the names stays cheap.
"""

from __future__ import annotations

from collections.abc import Callable

from ..errors import InputError
from ..vehicle.parameters import Constraints, Params

_FACTORIES: dict[str, tuple[Callable, str]] = {}


def register(name: str, help_text: str = ""):
    """Decorator registering ``factory(params, constraints, **options)`` under ``name``."""

    def deco(factory):
        _FACTORIES[name] = (factory, help_text)
        return factory

    return deco


def available() -> dict[str, str]:
    """Registered names -> one-line description."""
    return {k: v[1] for k, v in sorted(_FACTORIES.items())}


def make_controller(name: str, params: Params, constraints: Constraints, **options):
    """Build the controller registered as ``name``; unknown names list the available ones."""
    if name not in _FACTORIES:
        raise InputError(
            f"--controller: unknown controller '{name}'; available: {', '.join(available())}"
        )
    return _FACTORIES[name][0](params, constraints, **options)


@register("pid", "cascaded PID position/attitude controller (the report's main control)")
def _pid(params, constraints, *, control_rate_hz=50.0, delay_s=None, **_ignored):
    from ..control.pid import CascadedPID

    return CascadedPID(params, constraints, delay_s=delay_s, control_rate_hz=control_rate_hz)


@register("nmpc", "the report's tracking NMPC, embedded real-time SQP (RTI), delay-compensated")
def _nmpc(params, constraints, *, control_rate_hz=50.0, delay_s=None, **_ignored):
    from ..control.delay import DelayCompensated
    from ..supervisor.build import build_nmpc

    nmpc = build_nmpc(params, constraints)
    return DelayCompensated(nmpc, params, delay_s, (constraints.u_lower, constraints.u_upper))


@register("nmpc-ipopt", "the same NMPC solved to convergence by IPOPT (reference, slow)")
def _nmpc_ipopt(params, constraints, *, control_rate_hz=50.0, delay_s=None, **_ignored):
    from ..control.delay import DelayCompensated
    from ..supervisor.build import build_nmpc

    nmpc = build_nmpc(params, constraints, solver="ipopt", mode="converged")
    return DelayCompensated(nmpc, params, delay_s, (constraints.u_lower, constraints.u_upper))


@register("supervised", "the NMPC with the safety supervisor and the PID fallback")
def _supervised(params, constraints, *, control_rate_hz=50.0, delay_s=None, **_ignored):
    from ..supervisor.build import build_nmpc, build_supervised

    return build_supervised(params, constraints, build_nmpc(params, constraints),
                            control_rate_hz=control_rate_hz, delay_s=delay_s)  # fmt: skip
