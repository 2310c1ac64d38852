"""The RTI step with the OCP on the plant's full battery state (16 states) beside the report's
14-state OCP, interleaved step by step on the benchmark case (:mod:`.case`): ``energympc bench
--battery-states``. A third controller, the 16-state OCP with the battery rows set inside the
flight's range (:data:`ROWS_LIMITS`, so that they are active), is stepped alongside both.
"""

from __future__ import annotations

import numpy as np

from .case import benchmark_case, quantiles_ms, recovery_time_s

# the battery rows of the third variant: loaded cell voltage >= 3.85 V and pack current <= 50 A,
# inside the benchmark flight's range (its plans reach 3.67 V and 69 A without them), so that the
# rows are active in the QPs of the recovery's first second
ROWS_LIMITS = {"v_min_cell_v": 3.85, "i_max_a": 50.0}


class _Paired:
    """Controllers stepped on the same measurement at every control step, in rotating order
    (step k: the order [pilot, *shadows] rotated by k, so with one shadow ``pilot`` goes first
    when k is even); the pilot's command flies, each shadow's info is kept in ``shadow_steps``
    (one list per shadow). Side by side at the scale of one step: the machine's load at that
    moment falls on all of them."""

    def __init__(self, pilot, *shadows):
        self.pilot, self.shadows = pilot, shadows
        self.name = f"paired[{'|'.join(c.name for c in (pilot, *shadows))}]"
        self.shadow_steps: list[list[dict]] = [[] for _ in shadows]
        self._k = 0

    def reset(self, x0, t0: float = 0.0) -> None:
        for c in (self.pilot, *self.shadows):
            c.reset(x0, t0)
        self.shadow_steps, self._k = [[] for _ in self.shadows], 0

    def step(self, t, x, reference):
        n = len(self.shadows) + 1
        out = [None] * n
        for j in range(n):
            i = (j + self._k) % n  # 0: the pilot
            c = self.pilot if i == 0 else self.shadows[i - 1]
            out[i] = c.step(t, x.copy(), reference)
        self._k += 1
        for steps, (_, info_s) in zip(self.shadow_steps, out[1:], strict=True):
            steps.append(info_s)
        return out[0]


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

    ``battery_rows``: the third controller, the full-state OCP with the battery rows of
    :data:`ROWS_LIMITS` (stepped alongside in every closed loop, never in command: the flights
    and the two variants' figures are those without it), with the same statistics, the steps
    whose QP had a battery row active (the plan's lowest cell voltage on its limit, or a
    slack), and ``ratio``: its statistics over the reduced OCP's without rows.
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
    rows = NMPCController(cfg.replace(battery_rc_states=full, **ROWS_LIMITS), solver="embedded",
                          mode="rti", params=params)  # fmt: skip
    samples = {n: {"solve": [], "prep": [], "feedback": [], "c": []} for n in (*ctrls, "rows")}
    rows_steps: list[dict] = []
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
            pair = _Paired(ctrls[pilot], ctrls[other], rows)
            res = simulate(pair, ref, duration_s, params, x0=x0)
            collect(pilot, res.steps)
            collect(other, pair.shadow_steps[0])
            collect("rows", pair.shadow_steps[1])
            rows_steps += pair.shadow_steps[1][1:]
            flight[pilot] = {
                "final_position_error_m": float(res.metrics["final_position_error_m"]),
                "recovery_time_s": recovery_time_s(res.df),
                "closed_loop_cost": closed_loop_cost(res.df, ref, cfg),
                "failures": int(res.metrics["controller_failures"]),
            }
    out = {"case": f"pitch -30 deg recovery, H={cfg.horizon_s:g} s, N={cfg.nodes}, "
                   f"RK4x{cfg.rk4_substeps}, 50 Hz, 16-state plant",
           "duration_s": float(duration_s), "rounds": int(rounds),
           "interleaving": "both controllers stepped on each measurement, order alternating",
           "nx_full": NX_BASE + full, "nx_reduced": NX_BASE + reduced, "variants": {}}  # fmt: skip
    for n in (full, reduced):
        v = {"nx": NX_BASE + n, "battery_rc_states": n, **_timing(samples[n])}
        v.update(flight[n])
        out["variants"][str(NX_BASE + n)] = v
    a, b = out["variants"][str(NX_BASE + full)], out["variants"][str(NX_BASE + reduced)]
    out["ratio"] = _ratio(a, b)
    vmin = ROWS_LIMITS["v_min_cell_v"]
    active = [st for st in rows_steps if st.get("ok") and (
        st.get("v_cell_plan_min", np.nan) <= vmin + 1e-6 or st.get("battery_slack_v", 0) > 0
        or st.get("battery_slack_a", 0) > 0)]  # fmt: skip
    c = {"nx": NX_BASE + full, "battery_rc_states": full, **ROWS_LIMITS,
         **_timing(samples["rows"]), "rows_active_steps": len(active),
         "failures": sum(not st.get("ok") for st in rows_steps)}  # fmt: skip
    c["ratio"] = _ratio(c, b)
    out["battery_rows"] = c
    out["load_average_1min"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return out


def _timing(s: dict) -> dict:
    """Step-time statistics of one controller's samples (see :func:`state_count_comparison`)."""
    v = {"steps": len(s["solve"]), **quantiles_ms(s["solve"])}
    v["prep_median_ms"] = float(np.median(s["prep"]))
    v["feedback_median_ms"] = float(np.median(s["feedback"]))
    v["c_median_ms"] = float(np.median(s["c"]))
    return v


def _ratio(a: dict, b: dict) -> dict:
    return {k.removesuffix("_ms"): a[k] / b[k] for k in
            ("median_ms", "p90_ms", "p99_ms", "prep_median_ms", "feedback_median_ms",
             "c_median_ms")}  # fmt: skip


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
        "rti_battery_rows_median_ms": r["battery_rows"]["median_ms"],
        "rti_battery_rows_ratio_median": r["battery_rows"]["ratio"]["median"],
    }
