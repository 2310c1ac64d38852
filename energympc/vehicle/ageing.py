"""An aged pack from a new one: the usual end-of-life criteria of a Li-ion cell.

A cell is at end of life when its capacity has fallen to 80 % of the rated value or its internal
resistance has doubled, whichever comes first (the two criteria of the battery-ageing
literature, e.g. IEEE Std 1188 for the capacity). :func:`aged_params` applies both to the pack
of a parameter file: every resistance (R0 and the RC pairs' R; the time constants tau = R C keep
their values, so the capacitances halve) times ``resistance_factor``, the capacity times
``capacity_factor``. The OCV curve is kept: ageing moves it little against SOC.
"""

from __future__ import annotations

from ..errors import InputError
from .parameters import Params


def aged_params(params: Params, resistance_factor: float = 2.0,
                capacity_factor: float = 0.8) -> Params:  # fmt: skip
    """``params`` with the pack aged (module docstring). Example::

    eol = aged_params(load_params())          # end of life: 2 x resistance, 80 % capacity
    eol.battery["capacity_ah"]                # 1.76 (from 2.2)
    """
    if not (resistance_factor >= 1.0 and 0.0 < capacity_factor <= 1.0):
        raise InputError(
            "aged_params: expected resistance_factor >= 1 and 0 < capacity_factor <= 1, got "
            f"{resistance_factor:g}, {capacity_factor:g}"
        )
    b = params.battery
    r0 = b["r0_ohm"]
    if isinstance(r0, dict):  # R0(SOC) table
        r0 = {**r0, "ohm": [resistance_factor * float(v) for v in r0["ohm"]]}
    else:
        r0 = resistance_factor * float(r0)
    rc = [{**pair, "r_ohm": resistance_factor * float(pair["r_ohm"])} for pair in b.get("rc", [])]
    capacity_ah = round(capacity_factor * b["capacity_ah"], 9)
    changes = {"battery.r0_ohm": r0, "battery.capacity_ah": capacity_ah}
    if rc:
        changes["battery.rc"] = rc
    out = params.replace(**changes)
    src = b.get("source", "")
    note = (f"aged: resistances x {resistance_factor:g}, capacity x {capacity_factor:g} "
            f"(energympc.vehicle.ageing) of: {src}")  # fmt: skip
    return out.replace(**{"battery.source": note}) if "source" in b else out
