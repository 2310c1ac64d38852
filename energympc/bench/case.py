"""The report's benchmark case (section 4.2): recovery from a -30 deg pitch at 1 m altitude.

Used by ``energympc bench`` (:mod:`energympc.bench`) and the solver tests: the same initial state
and set point for every controller, the recovery time of a run, the statistics of step times.
"""

from __future__ import annotations

import numpy as np


def benchmark_case(params=None):
    """(x0 (NX,), reference) of the report's -30 deg pitch recovery at 1 m [m, NED] (3.1 /
    Fig. 13), pack at rest at the initial SOC [%] of ``params`` (default: the shipped ones).

    Example::

        x0, ref = benchmark_case()
        res = simulate(NMPCController(), ref, 3.0, x0=x0)
        recovery_time_s(res.df)         # [s]
    """
    from ..control.reference import SetPoint
    from ..vehicle import quaternion as quat
    from ..vehicle.model import IP, IQ, ISOC, NX
    from ..vehicle.parameters import load_params

    x0 = np.zeros(NX)
    x0[IP] = (0.0, 0.0, -1.0)
    x0[IQ] = quat.from_euler(0.0, np.radians(-30.0), 0.0)
    x0[ISOC] = (params or load_params()).battery["initial_soc_pct"]
    return x0, SetPoint((0.0, 0.0, -1.0), 0.0)


def recovery_time_s(df, tilt_deg: float = 5.0) -> float:
    """First time after which the tilt stays below ``tilt_deg`` until the end (nan if never)."""
    from ..vehicle import quaternion as quat

    tilt = np.degrees(quat.tilt_rad(df[["qw", "qx", "qy", "qz"]].to_numpy()))
    bad = np.nonzero(tilt > tilt_deg)[0]
    t = df["t_s"].to_numpy()
    if bad.size == 0:
        return 0.0
    return float("nan") if bad[-1] == len(t) - 1 else float(t[bad[-1] + 1])


def quantiles_ms(v) -> dict:
    """Median, p90 and p99 [ms] of step times ``v`` [ms]."""
    v = np.asarray(v, float)
    return {"median_ms": float(np.median(v)), "p90_ms": float(np.percentile(v, 90)),
            "p99_ms": float(np.percentile(v, 99))}  # fmt: skip
