"""The RTI step with the OCP on the plant's full battery state (16 states) beside the report's
14-state OCP, interleaved step by step on the benchmark case (:mod:`.case`): ``energympc bench
--battery-states``.
"""

from __future__ import annotations

import numpy as np

from .case import benchmark_case, quantiles_ms, recovery_time_s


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

    from ..control.nmpc import NMPCConfig, NMPCController
    from ..simulation import simulate
    from ..simulation.cost import closed_loop_cost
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
        v.update(quantiles_ms(s["solve"]))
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


def state_count_section(quick: bool = False, duration: float | None = None,
                        rounds: int | None = None) -> dict:  # fmt: skip
    """The state-count comparison with the bench's durations, and its headline keys."""
    T = duration or (0.5 if quick else 3.0)
    r = state_count_comparison(duration_s=T, rounds=rounds or (1 if quick else 2))
    full, red = r["variants"][str(r["nx_full"])], r["variants"][str(r["nx_reduced"])]
    return {
        "battery_state_count": r,
        "embedded_rti_nx": r["nx_full"],
        "rti_full_state_median_ms": full["median_ms"],
        "rti_14_state_median_ms": red["median_ms"],
        "rti_state_ratio_median": r["ratio"]["median"],
    }
