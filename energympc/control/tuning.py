"""Weighted-sum tuning of the energy-aware NMPC (report 3, issue 5): the tracking and energy
terms of the cost are normalised by their values on the manoeuvre's first OCP, so that the energy
weight ``w`` in [0, 1) means the same on every manoeuvre."""

from __future__ import annotations

import numpy as np

MEASURE_KEYS = {"charge": "charge_mah", "soc": "soc_pct", "energy": "energy_wh"}


def normalised_tuning(nmpc, params, reference, x0, w: float, measure: str) -> dict:
    """Weighted-sum tuning with the scales of the manoeuvre's first OCP (issue 5): solve it once
    tracking-only (converged cold start) and take its tracking cost J_track,0 and its energy
    over the horizon J_energy,0 (the OCP's own definitions), so that
    J = (1-w) J_track/J_track,0 + w J_energy/J_energy,0. ``w`` in [0, 1); ``measure``:
    "charge" [mAh], "soc" [%] or "energy" [Wh]. Returns the ``update_tuning`` changes.

    Example::

        nmpc = build_nmpc(params, constraints)
        nmpc.update_tuning(**normalised_tuning(nmpc, params, man.reference(), man.x0(params),
                                               0.3, "charge"))
    """
    key = MEASURE_KEYS[measure]
    nmpc.update_tuning(
        w_track=1.0, w_energy=0.0, track_scale=1.0, energy_scale=1.0, energy_measure=key
    )
    nmpc.reset(x0, 0.0)
    _, info = nmpc.step(0.0, np.asarray(x0, float), reference)
    nmpc.reset(x0, 0.0)
    j_track, j_energy = nmpc.plan_cost_terms(info, reference)
    return {
        "w_track": 1.0 - w,
        "w_energy": w,
        "energy_measure": key,
        "track_scale": max(j_track, 1e-3),
        "energy_scale": max(j_energy, 1e-6),
    }
