"""The controller interface that the simulator calls (:class:`Controller`).

A controller maps (time, measured 14-state, reference) to an input and an info dict::

    u, info = controller.step(t, x, reference)

``u`` is ``[dR, dP, dF, dFdiff]``, finite and within the input bounds. ``info`` carries at least
``status`` ("ok", or a short failure reason) and ``solve_ms`` (wall time of this call); NMPC
controllers add ``iterations``, ``cost`` and ``predicted_x`` ((N+1, NX) plan, with
``predicted_t`` its times) so that the run can be replayed against its predictions.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:  # annotations only: importing the protocol stays cheap
    import numpy as np

    from .reference import Reference


@runtime_checkable
class Controller(Protocol):
    """What :func:`energympc.simulation.simulate` and the supervisor call: ``reset`` before a
    run, then ``step`` once per control period (see the module docstring for ``info``).

    Example::

        isinstance(build_nmpc(params, constraints), Controller)  # True (runtime checkable)
    """

    name: str

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        """Forget internal state (integrators, warm starts) before a new run."""

    def step(self, t: float, x: np.ndarray, reference: Reference) -> tuple[np.ndarray, dict]:
        """Input to apply from time ``t`` [s] given the measured state ``x`` (NX,)."""
