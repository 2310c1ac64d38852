"""Controller registry: name -> factory, shared by ``energympc simulate`` and the studies.

A factory is called as ``factory(params, constraints, **options)`` and returns an object that
follows :class:`energympc.control.protocol.Controller`. Register another controller with::

    @register("my-ctrl", "one line for --help")
    def _mine(params, constraints, *, control_rate_hz=50.0):
        return MyController(params, constraints, control_rate_hz)

The simulator offers every controller ``control_rate_hz``, ``delay_s`` (the input delay the
plant has and the controller may compensate) and ``clock`` (the supervisor's deadline clock,
:data:`energympc.supervisor.config.CLOCK_CHOICES`): a factory declares those of them it uses,
and is not handed the others. Any other option must be a keyword of the factory: an unknown one
is an :class:`~energympc.errors.InputError` naming the option and the controller.

Imports live inside the factories so that listing the names stays cheap.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable

from ..errors import InputError
from ..vehicle.parameters import Constraints, Params

_FACTORIES: dict[str, tuple[Callable, str]] = {}
# offered to every controller by the simulator; a factory that does not use one is not given it
COMMON_OPTIONS = ("control_rate_hz", "delay_s", "clock", "observer")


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
    factory = _FACTORIES[name][0]
    keywords, any_keyword = _keywords(factory)
    for key in options:
        if key not in keywords and key not in COMMON_OPTIONS and not any_keyword:
            takes = ", ".join(sorted(keywords)) or "none"
            raise InputError(f"controller '{name}': unknown option '{key}'; its options: {takes}")
    given = {k: v for k, v in options.items() if k in keywords or any_keyword}
    return factory(params, constraints, **given)


def _keywords(factory) -> tuple[set[str], bool]:
    """(keyword names ``factory`` takes after ``params, constraints``, whether it takes **kw)."""
    ps = list(inspect.signature(factory).parameters.values())[2:]
    names = {p.name for p in ps if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)}
    return names, any(p.kind is p.VAR_KEYWORD for p in ps)


@register("pid", "cascaded PID position/attitude controller (the report's main control)")
def _pid(params, constraints, *, control_rate_hz=50.0, delay_s=None):
    from ..control.pid import CascadedPID

    return CascadedPID(params, constraints, delay_s=delay_s, control_rate_hz=control_rate_hz)


def _margined(nmpc, observer):
    """The NMPC whose voltage limit the battery observer's uncertainty widens (None: as is)."""
    from .battery_estimate import VoltageMargin

    return nmpc if observer is None else VoltageMargin(nmpc, observer)


@register("nmpc", "the report's tracking NMPC, embedded real-time SQP (RTI), delay-compensated")
def _nmpc(params, constraints, *, delay_s=None, observer=None):
    from ..control.delay import DelayCompensated
    from ..supervisor.build import build_nmpc

    nmpc = _margined(build_nmpc(params, constraints), observer)
    return DelayCompensated(nmpc, params, delay_s, (constraints.u_lower, constraints.u_upper))


@register("nmpc-ipopt", "the same NMPC solved to convergence by IPOPT (reference, slow)")
def _nmpc_ipopt(params, constraints, *, delay_s=None, observer=None):
    from ..control.delay import DelayCompensated
    from ..supervisor.build import build_nmpc

    nmpc = _margined(build_nmpc(params, constraints, solver="ipopt", mode="converged"), observer)
    return DelayCompensated(nmpc, params, delay_s, (constraints.u_lower, constraints.u_upper))


@register("supervised", "the NMPC with the safety supervisor and the PID fallback")
def _supervised(params, constraints, *, control_rate_hz=50.0, delay_s=None, clock="model",
                observer=None):  # fmt: skip
    from ..supervisor import SupervisorConfig
    from ..supervisor.build import build_nmpc, build_supervised

    return build_supervised(params, constraints,
                            _margined(build_nmpc(params, constraints), observer),
                            control_rate_hz=control_rate_hz, delay_s=delay_s,
                            config=SupervisorConfig(clock=clock))  # fmt: skip
