"""The supervisor's own work per control step beside the NMPC's, on the benchmark case
(:mod:`.case`): the supervisor row of ``energympc bench``.
"""

from __future__ import annotations

import numpy as np

from .case import benchmark_case, quantiles_ms


def supervisor_overhead(params=None, duration_s: float = 3.0) -> dict:
    """The supervisor's own work per control step (checks, delay prediction, voltage and SOC
    predictions, mode logic; ``info["supervisor_ms"]``: the primary's and the fallback's steps
    excluded), flying the supervised embedded NMPC on the benchmark case, beside the NMPC's
    step in the same run. Wall times [ms]; the first step (pre-flight) excluded. ``compiled``:
    whether the supervisor's numeric work ran through its compiled calls
    (:mod:`energympc.supervisor.kernels`; False without a C compiler)."""
    import os

    from ..simulation import simulate
    from ..supervisor.build import build_nmpc, build_supervised
    from ..vehicle.parameters import load_constraints, load_params

    params = params or load_params()
    c = load_constraints()
    x0, ref = benchmark_case(params)
    ctrl = build_supervised(params, c, build_nmpc(params, c))
    res = simulate(ctrl, ref, duration_s, params, x0=x0)
    steps = res.steps[1:]
    own = [s["supervisor_ms"] for s in steps if "supervisor_ms" in s]
    nmpc = [s["solve_ms"] for s in steps if "solve_ms" in s]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {"supervisor_own": quantiles_ms(own), "nmpc_step": quantiles_ms(nmpc),
            "steps": len(own), "ratio_own_to_nmpc_median": float(np.median(own) / np.median(nmpc)),
            "target_own_median_ms": 0.1, "compiled": bool(ctrl.kernels.pre.compiled),
            "load_average_1min": load}  # fmt: skip
