"""The report's benchmark case (section 4.2): recovery from a -30 deg pitch at 1 m altitude.

Used by ``energympc bench`` and the solver tests: the same initial state and set point for every
controller, and the recovery time of a run.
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
    from ..vehicle.model import NX
    from ..vehicle.parameters import load_params

    x0 = np.zeros(NX)
    x0[6:9] = (0.0, 0.0, -1.0)
    x0[9:13] = quat.from_euler(0.0, np.radians(-30.0), 0.0)
    x0[13] = (params or load_params()).battery["initial_soc_pct"]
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


def _quantiles(v) -> dict:
    v = np.asarray(v, float)
    return {"median_ms": float(np.median(v)), "p90_ms": float(np.percentile(v, 90)),
            "p99_ms": float(np.percentile(v, 99))}  # fmt: skip


class _Paired:
    """Two controllers stepped on the same measurement at every control step, in alternating
    order (step k: ``pilot`` first when k is even); the pilot's command flies, the other's info
    is kept in ``shadow_steps``. Side by side at the scale of one step: the machine's load at
    that moment falls on both."""

    def __init__(self, pilot, shadow):
        self.pilot, self.shadow = pilot, shadow
        self.name = f"paired[{pilot.name}|{shadow.name}]"
        self.shadow_steps: list[dict] = []
        self._k = 0

    def reset(self, x0, t0: float = 0.0) -> None:
        self.pilot.reset(x0, t0)
        self.shadow.reset(x0, t0)
        self.shadow_steps, self._k = [], 0

    def step(self, t, x, reference):
        if self._k % 2 == 0:
            u, info = self.pilot.step(t, x.copy(), reference)
            _, info_s = self.shadow.step(t, x.copy(), reference)
        else:
            _, info_s = self.shadow.step(t, x.copy(), reference)
            u, info = self.pilot.step(t, x.copy(), reference)
        self._k += 1
        self.shadow_steps.append(info_s)
        return u, info


def state_count_comparison(params=None, cfg=None, duration_s: float = 3.0, rounds: int = 2,
                           rc_states: tuple[int, int] | None = None) -> dict:  # fmt: skip
    """RTI step time with the OCP on the plant's full battery state beside the report's 14-state
    OCP (``NMPCConfig.battery_rc_states`` = 2 and 0), on the benchmark case, side by side in one
    run. Both controllers are built (their libraries compiled) before any timing. Every round
    flies two closed loops of ``duration_s`` against the same 16-state plant, one with each
    controller in command; at every control step both controllers are stepped on the same
    measurement, in alternating order (:class:`_Paired`), so each step of one is timed next to a
    step of the other.

    Per state count ``nx``: the step's wall time called from Python (``solve_ms``, the cold first
    step of every run excluded) as median/p90/p99 over all its steps (in command and alongside),
    the medians of the C phases (``prep_ms`` linearisation, ``feedback_ms`` QP, their sum
    ``c_median_ms``), and the flight of its last closed loop in command (final position error,
    recovery time, closed-loop cost). ``ratio``: full / reduced, per statistic.
    """
    import os

    from ..control.nmpc import NMPCConfig, NMPCController, closed_loop_cost
    from ..simulation import simulate
    from ..vehicle.model import MAX_RC, NX_BASE
    from ..vehicle.parameters import load_params

    params = params or load_params()
    cfg = cfg or NMPCConfig.from_constraints()
    full, reduced = rc_states or (MAX_RC, 0)
    if int(rounds) < 1:
        raise ValueError("state_count_comparison: rounds must be >= 1")
    x0, ref = benchmark_case(params)
    ctrls = {n: NMPCController(cfg.replace(battery_rc_states=n), solver="embedded", mode="rti",
                               params=params) for n in (full, reduced)}  # fmt: skip
    samples = {n: {"solve": [], "prep": [], "feedback": [], "c": []} for n in ctrls}
    flight = {}

    def collect(n, steps):
        s = samples[n]
        for st in steps[1:]:  # the first step is the cold start (up to 50 SQP iterations)
            s["solve"].append(st["solve_ms"])
            if "prep_ms" in st and "feedback_ms" in st:
                s["prep"].append(st["prep_ms"])
                s["feedback"].append(st["feedback_ms"])
                s["c"].append(st["prep_ms"] + st["feedback_ms"])

    for r in range(int(rounds)):
        for pilot in (full, reduced) if r % 2 == 0 else (reduced, full):
            other = reduced if pilot == full else full
            pair = _Paired(ctrls[pilot], ctrls[other])
            res = simulate(pair, ref, duration_s, params, x0=x0)
            collect(pilot, res.steps)
            collect(other, pair.shadow_steps)
            flight[pilot] = {
                "final_position_error_m": float(res.metrics["final_position_error_m"]),
                "recovery_time_s": recovery_time_s(res.df),
                "closed_loop_cost": closed_loop_cost(res.df, ref, cfg),
                "failures": int(res.metrics["controller_failures"]),
            }
    out = {"case": "pitch -30 deg recovery, H=2 s, N=25, RK4x4, 50 Hz, 16-state plant",
           "duration_s": float(duration_s), "rounds": int(rounds),
           "interleaving": "both controllers stepped on each measurement, order alternating",
           "nx_full": NX_BASE + full, "nx_reduced": NX_BASE + reduced, "variants": {}}  # fmt: skip
    for n in (full, reduced):
        s = samples[n]
        v = {"nx": NX_BASE + n, "battery_rc_states": n, "steps": len(s["solve"])}
        v.update(_quantiles(s["solve"]))
        v["prep_median_ms"] = float(np.median(s["prep"]))
        v["feedback_median_ms"] = float(np.median(s["feedback"]))
        v["c_median_ms"] = float(np.median(s["c"]))
        v.update(flight[n])
        out["variants"][str(NX_BASE + n)] = v
    a, b = out["variants"][str(NX_BASE + full)], out["variants"][str(NX_BASE + reduced)]
    out["ratio"] = {k.removesuffix("_ms"): a[k] / b[k] for k in
                    ("median_ms", "p90_ms", "p99_ms", "prep_median_ms", "feedback_median_ms",
                     "c_median_ms")}  # fmt: skip
    out["load_average_1min"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return out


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
    return {"supervisor_own": _quantiles(own), "nmpc_step": _quantiles(nmpc),
            "steps": len(own), "ratio_own_to_nmpc_median": float(np.median(own) / np.median(nmpc)),
            "target_own_median_ms": 0.1, "compiled": bool(ctrl.kernels.pre.compiled),
            "load_average_1min": load}  # fmt: skip
