"""Weighted-sum tuning of the energy-aware NMPC (report 3, issue 5): the tracking and energy
terms of the cost are normalised by their values on the manoeuvre's first OCP, so that the energy
weight ``w`` in [0, 1) means the same on every manoeuvre, and the same in the API
(:meth:`energympc.ocp.NMPCConfig.with_energy_weight`, ``from_constraints(w_energy=w)``: the
controller takes the scales at its first step) and in the CLI (``--w-energy w``: this module,
before the flight)."""

from __future__ import annotations

import numpy as np

MEASURE_KEYS = {"charge": "charge_mah", "soc": "soc_pct", "energy": "energy_wh"}


class FirstOCPFailed(KeyError):
    """The tracking-only first OCP returned no plan to take the scales from (a KeyError, as the
    missing plan it stands for)."""


def first_ocp_scales(nmpc, reference, x0, t0: float = 0.0, energy_measure: str | None = None):
    """s_t = J_track,0 and s_e = J_energy,0 of the first OCP at (``t0``, ``x0``), solved
    tracking-only by ``nmpc`` itself (its cold start: converged SQP), in the OCP's own
    definitions (:meth:`~energympc.control.nmpc.NMPCController.plan_cost_terms`); floored at
    1e-3 and 1e-6. Leaves ``nmpc`` tracking-only with scales 1 and reset; ``energy_measure``: a
    key of :data:`energympc.ocp.ENERGY_MEASURES` (default: the controller's).
    Raises :class:`FirstOCPFailed` when that OCP has no solution."""
    key = energy_measure or nmpc.cfg.energy_measure
    nmpc.update_tuning(
        w_track=1.0, w_energy=0.0, track_scale=1.0, energy_scale=1.0, energy_measure=key
    )
    nmpc.reset(x0, t0)
    _, info = nmpc.step(t0, np.asarray(x0, float), reference)
    nmpc.reset(x0, t0)
    if "predicted_t" not in info:
        raise FirstOCPFailed(f"the first OCP failed: {info.get('status')}")
    j_track, j_energy = nmpc.plan_cost_terms(info, reference)
    return {"track_scale": max(j_track, 1e-3), "energy_scale": max(j_energy, 1e-6)}


def normalised_tuning(nmpc, params, reference, x0, w: float, measure: str) -> dict:
    """Weighted-sum tuning with the scales of the manoeuvre's first OCP (issue 5): solve it once
    tracking-only (converged cold start, :func:`first_ocp_scales`) and take its tracking cost
    J_track,0 and its energy over the horizon J_energy,0, so that
    J = (1-w) J_track/J_track,0 + w J_energy/J_energy,0. ``w`` in [0, 1); ``measure``:
    "charge" [mAh], "soc" [%] or "energy" [Wh]. Returns the ``update_tuning`` changes.

    Example::

        nmpc = build_nmpc(params, constraints)
        nmpc.update_tuning(**normalised_tuning(nmpc, params, man.reference(), man.x0(params),
                                               0.3, "charge"))
    """
    key = MEASURE_KEYS[measure]
    scales = first_ocp_scales(nmpc, reference, x0, 0.0, key)
    return {"w_track": 1.0 - w, "w_energy": w, "energy_measure": key, **scales}
