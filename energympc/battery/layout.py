"""The battery and propulsion entries of the model's parameter vector.

The rigid-body model (:mod:`energympc.vehicle.model`) appends :data:`PARAM_NAMES` to its own
names, so a perturbed pack, another OCV curve or a bench fit is a runtime number, never a rebuild.
:func:`symbols` turns the vector (symbolic or numeric) back into the named pieces the equations of
:mod:`energympc.battery.thevenin` and :mod:`energympc.battery.propulsion` read.
"""

from __future__ import annotations

import numpy as np

from .ocv import OCV, R0
from .parameters import MAX_RC, BatteryParams

# the OCV and R0 curves enter as the knot weights of their B-splines (energympc.battery.ocv)
_OCV = tuple(f"ocv_e{i:02d}" for i in range(OCV.knots.size))
_R0 = tuple(f"r0_e{i:02d}" for i in range(R0.knots.size))
_RC = tuple(n for i in range(1, MAX_RC + 1) for n in (f"rc{i}_r_ohm", f"rc{i}_tau_s"))
PARAM_NAMES = (
    "cells_series", "cells_parallel", "capacity_ah", *_OCV, *_R0, *_RC,
    "v_ref_v", "voltage_exponent", "cur_a0", "cur_a1", "cur_a2", "cur_a3", "cur_a_diff",
)  # fmt: skip


def values(bp: BatteryParams, current: dict, propulsion: dict) -> dict:
    """Name -> number for :data:`PARAM_NAMES` from a pack, the bench current curve
    (``battery.current_a``: I(dF) [A] at the bench voltage) and ``propulsion``."""
    a = list(current["a"]) + [0.0] * (4 - len(current["a"]))
    out = {"cells_series": bp.n_series, "cells_parallel": bp.n_parallel,
           "capacity_ah": bp.capacity_ah}  # fmt: skip
    out.update(zip(_OCV, OCV.knot_weights(bp.ocv_coefficients), strict=True))
    out.update(zip(_R0, R0.knot_weights(bp.r0_coefficients), strict=True))
    for i, (r, tau) in enumerate(bp.rc_padded, start=1):
        out[f"rc{i}_r_ohm"], out[f"rc{i}_tau_s"] = r, tau
    out.update(v_ref_v=propulsion["v_ref_v"], voltage_exponent=propulsion["voltage_exponent"],
               cur_a0=a[0], cur_a1=a[1], cur_a2=a[2], cur_a3=a[3],
               cur_a_diff=current["a_diff"])  # fmt: skip
    return {k: float(v) for k, v in out.items()}


def symbols(p, index: dict) -> dict:
    """Named battery pieces of the parameter vector ``p`` (``index``: name -> position)."""
    import casadi as ca

    def vec(names):
        items = [p[index[n]] for n in names]
        return ca.vertcat(*items) if isinstance(p, ca.SX | ca.MX) else np.array(items)

    bs = {n: p[index[n]] for n in PARAM_NAMES if n not in _OCV + _R0 + _RC}
    bs["ocv_e"], bs["r0_e"] = vec(_OCV), vec(_R0)
    bs["rc_r_ohm"] = [p[index[f"rc{i}_r_ohm"]] for i in range(1, MAX_RC + 1)]
    bs["rc_tau_s"] = [p[index[f"rc{i}_tau_s"]] for i in range(1, MAX_RC + 1)]
    return bs
