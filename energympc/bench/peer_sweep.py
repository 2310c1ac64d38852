"""The acados configuration sweep of ``energympc bench --peers``: every QP configuration of
:func:`.acados.sweep_configs` flown in closed loop and timed beside energympc's RTI, and the
fastest one whose closed-loop cost is within 1 % of energympc's (:mod:`.peers` then times it
head to head).

Design (one run, one machine, CPU shared with others):
1. each configuration flies the benchmark flight in closed loop (same simulator, scenario and
   delay as energympc's loop): its closed-loop cost (:func:`energympc.simulation.cost.
   closed_loop_cost`) against energympc's, ``|J_a / J_e - 1| <= 1 %``, and its failures;
2. the state sequence of energympc's closed loop replayed to energympc's RTI and to every
   configuration, round robin at each state (the order rotates by one every state, so no solver
   always follows the same one), ``passes`` times; per configuration the wall time of the step as
   called from Python (median, p90, p99), its C part (``time_tot``), thread CPU time, QP
   iterations and non-zero statuses; the cold first step of a pass is left out;
3. the fastest: the lowest median wall time among the configurations within 1 % with no failure
   in either (if none qualifies: the fastest without failures, and the output says so).
"""

from __future__ import annotations

import time

import numpy as np

WITHIN = 0.01  # the closed-loop cost tolerance of the comparison (issue 18, Build 6)


def sweep_closed_loops(cfg, params, x0, reference, duration_s, peer) -> dict:
    """1. Every configuration built in ``peer`` flies the closed loop: name -> simulation."""
    from ..simulation import simulate
    from .acados import AcadosController

    return {
        name: simulate(
            AcadosController(peer, cfg, params, name), reference, duration_s, params, x0=x0
        )
        for name in peer.configs
    }


def sweep_replay(rti, peer, aco, states, reference, cfg, passes: int) -> dict:
    """2. The recorded states replayed round robin to energympc's RTI (``"energympc"``) and every
    configuration: per solver the lists ``ms`` (wall), ``c_ms``, ``cpu_ms``, ``qp_iter``, ``lin_ms``
    and ``qp_ms`` (acados: time_lin, time_qp; energympc: preparation, feedback) and the count of
    failed steps."""
    names = list(peer.configs)
    solvers = ["energympc", *names]
    keys = ("ms", "c_ms", "cpu_ms", "qp_iter", "lin_ms", "qp_ms")
    rep = {s: {**{k: [] for k in keys}, "failures": 0} for s in solvers}
    for p in range(passes):
        rti.reset(None)
        peer.reset()
        for i, (t, x) in enumerate(states):
            P = aco.parameters(t, reference)  # outside acados's timed part
            X, U = aco.hover_guess(x) if i == 0 else (None, None)
            k = (i + p) % len(solvers)
            for who in solvers[k:] + solvers[:k]:
                if who == "energympc":
                    t0 = time.perf_counter()
                    _, info = rti.step(t, x, reference)
                    ms = (time.perf_counter() - t0) * 1e3
                    row = (ms, info.get("prep_ms", np.nan) + info.get("feedback_ms", np.nan),
                           info.get("cpu_ms", np.nan), info.get("qp_iterations", np.nan),
                           info.get("prep_ms", np.nan), info.get("feedback_ms", np.nan),
                           not info["ok"])  # fmt: skip
                else:
                    a = peer.step(x, P, X, U, who)
                    row = (a["ms"], a["c_ms"], a["cpu_ms"], a.get("qp_iter", np.nan),
                           a.get("lin_ms", np.nan), a.get("qp_ms", np.nan),
                           a["status"] != 0)  # fmt: skip
                if i == 0:  # the cold first step converges in all: not an RTI step
                    continue
                r = rep[who]
                for key, v in zip(keys, row[:-1], strict=True):
                    r[key].append(float(v))
                r["failures"] += int(row[-1])
    return rep


def _pct(a, q) -> float:
    a = np.asarray(a, float)
    return float(np.percentile(a, q)) if a.size else float("nan")


def _timing(r: dict) -> dict:
    return {"rti_ms_median": _pct(r["ms"], 50), "rti_ms_p90": _pct(r["ms"], 90),
            "rti_ms_p99": _pct(r["ms"], 99), "rti_c_ms_median": _pct(r["c_ms"], 50),
            "rti_cpu_ms_median": _pct(r["cpu_ms"], 50),
            "qp_iter_median": _pct(r["qp_iter"], 50), "steps_timed": len(r["ms"]),
            # acados: linearisation / QP (time_lin, time_qp); energympc: prep_ms / feedback_ms
            "rti_lin_ms_median": _pct(r["lin_ms"], 50), "rti_qp_ms_median": _pct(r["qp_ms"], 50),
            "failed_steps": int(r["failures"])}  # fmt: skip


def sweep_figures(peer, rep: dict, sims: dict, cost_e: float, reference, cfg) -> dict:
    """``peers.acados``: every configuration (options, timing, closed-loop cost and whether it is
    within 1 % of energympc's), the ones unavailable here with the reason, and the fastest."""
    from ..simulation.cost import closed_loop_cost

    configs = {}
    for name, c in peer.configs.items():
        cost = closed_loop_cost(sims[name].df, reference, cfg)
        rel = cost / cost_e - 1.0
        fails = int(sims[name].metrics["controller_failures"])
        configs[name] = {
            "qp_solver": c["qp_solver"], "qp_solver_cond_N": c.get("qp_solver_cond_N"),
            "hpipm_mode": c.get("hpipm_mode"), **_timing(rep[name]),
            "closed_loop_cost": cost, "closed_loop_cost_rel_diff": rel,
            "within_1pct": bool(abs(rel) <= WITHIN),
            "closed_loop_failures": fails,
            "final_position_error_m": float(sims[name].metrics["final_position_error_m"]),
            "build_cached": bool(peer.info["builds"][name]["cached"]),
            "build_s": float(peer.info["builds"][name]["build_s"]),
        }  # fmt: skip
    fastest, eligible = choose_fastest(configs)
    e = _timing(rep["energympc"])
    return {
        "configs": configs,
        "unavailable": dict(peer.info.get("unavailable", {})),
        "fastest": fastest,
        "fastest_within_1pct": eligible > 0,
        "fastest_basis": (f"lowest median wall time of the {eligible} configuration(s) within "
                          f"{100 * WITHIN:g} % of energympc's closed-loop cost, without "
                          "failures" if eligible else
                          "NO configuration is within 1 % of energympc's closed-loop cost: the "
                          "fastest without failures"),  # fmt: skip
        # a loaded machine stretches a long step's wall time more (preemption): the same rule
        # on thread CPU time, for comparison
        "fastest_by_cpu": choose_fastest(configs, "rti_cpu_ms_median")[0],
        "energympc_in_sweep": e,
        "ratio_in_sweep": e["rti_ms_median"] / configs[fastest]["rti_ms_median"],
        "compile_flags": peer.compile_flags,
        "prebuilt": "libacados, HPIPM, BLASFEO and qpOASES as shipped in the wheel (not "
                    "rebuilt: ext_fun_compile_flags reaches the generated code only)",
    }  # fmt: skip


def choose_fastest(configs: dict, key: str = "rti_ms_median") -> tuple[str, int]:
    """3. The configuration with the lowest ``key`` (median wall time) among those within 1 % and
    without a failed step or closed-loop failure (else among those without failures, else all),
    and how many were within 1 % without failures."""
    sound = {k: v for k, v in configs.items()
             if v["closed_loop_failures"] == 0 and v["failed_steps"] == 0}  # fmt: skip
    eligible = {k: v for k, v in sound.items() if v["within_1pct"]}
    pool = eligible or sound or configs
    return min(pool, key=lambda k: pool[k][key]), len(eligible)


def format_sweep(a: dict, cost_e: float) -> str:
    """The table of every configuration, fastest marked."""
    out = [f"acados configurations (closed-loop cost vs energympc's {cost_e:.4f}; ms of the RTI "
           "step called from Python, wall (median, p90, p99), its C part (acados: linearisation "
           "+ QP; energympc: preparation + feedback) and thread CPU, round robin with "
           "energympc's):",
           f"{'configuration':<26}{'median':>8}{'p90':>8}{'p99':>8}{'C part':>8}{'lin':>7}"
           f"{'QP':>7}{'CPU':>7}{'QP it':>7}{'cost':>10}{'diff %':>8}{'<=1%':>6}"
           f"{'fails':>6}"]  # fmt: skip
    for name, c in sorted(a["configs"].items(), key=lambda kv: kv[1]["rti_ms_median"]):
        mark = " *" if name == a["fastest"] else ""
        out.append(f"{name:<26}{c['rti_ms_median']:>8.3f}{c['rti_ms_p90']:>8.3f}"
                   f"{c['rti_ms_p99']:>8.3f}{c['rti_c_ms_median']:>8.3f}"
                   f"{c['rti_lin_ms_median']:>7.3f}{c['rti_qp_ms_median']:>7.3f}"
                   f"{c['rti_cpu_ms_median']:>7.3f}{c['qp_iter_median']:>7.0f}{c['closed_loop_cost']:>10.4f}"
                   f"{100 * c['closed_loop_cost_rel_diff']:>+8.2f}"
                   f"{'yes' if c['within_1pct'] else 'no':>6}"
                   f"{c['closed_loop_failures'] + c['failed_steps']:>6d}{mark}")  # fmt: skip
    e = a["energympc_in_sweep"]
    out.append(f"{'energympc (same replay)':<26}{e['rti_ms_median']:>8.3f}{e['rti_ms_p90']:>8.3f}"
               f"{e['rti_ms_p99']:>8.3f}{e['rti_c_ms_median']:>8.3f}"
               f"{e['rti_lin_ms_median']:>7.3f}{e['rti_qp_ms_median']:>7.3f}"
               f"{e['rti_cpu_ms_median']:>7.3f}")  # fmt: skip
    out += [f"{name:<26}unavailable: {why}" for name, why in a["unavailable"].items()]
    out.append(
        f"* fastest: {a['fastest']} ({a['fastest_basis']}; by thread CPU time: "
        f"{a['fastest_by_cpu']}); compile flags {a['compile_flags']}; {a['prebuilt']}"
    )
    return "\n".join(out)
