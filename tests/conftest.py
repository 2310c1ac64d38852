"""Test-suite settings and shared fixtures."""

import os

from energympc.vehicle.parameters import Params, load_params

# An unexpected exception inside a controller step is re-raised (energympc.errors.strict):
# a test fails on it instead of flying through it as a failed solve.
os.environ.setdefault("ENERGYMPC_STRICT", "1")


def ideal_supply(params: Params | None = None) -> Params:
    """The vehicle on an ideal supply at the bench voltage V_ref: flat OCV at V_ref / n_s, no
    series resistance, no RC pairs. The pack voltage never moves, so eq. 7-8 hold as published
    and the hover trim is an equilibrium for ever: for tests of what is not the battery (the
    simulator's delay and bookkeeping, the PID, the supervisor's logic)."""
    p = (params or load_params()).to_dict()
    b = p["battery"]
    cell_v = p["propulsion"]["v_ref_v"] / b["cells"]
    b["ocv"] = {"soc_pct": [0.0, 50.0, 100.0], "cell_v": [cell_v] * 3}
    b["r0_ohm"] = 0.0
    b["rc"] = []
    b["v_min_cell_v"] = min(b["v_min_cell_v"], 0.9 * cell_v)
    b["v_max_cell_v"] = max(b.get("v_max_cell_v", 4.2), 1.01 * cell_v)
    return Params(p, "<ideal supply at V_ref>")
