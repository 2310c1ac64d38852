"""The side-by-side benchmark of ``energympc bench --peers``: energympc's embedded RTI beside
acados's (:mod:`.acados`: the peer's environment, worker and controller), on the identical OCP.

:func:`run_peer_bench`, one invocation, one machine:
1. converged solutions of the first OCP from the same hover guess (energympc: embedded SQP,
   ``mode="converged"``; acados: SQP with a merit line search): first controls compared; and,
   since the OCP is nonconvex and the two may end in different local optima, each solver
   started at the other's optimum (an identical OCP stays there);
2. a closed loop flown by energympc's RTI (its states and plans recorded) and one flown by
   acados's RTI, same simulator, scenario and delay: both closed-loop costs
   (:func:`energympc.control.nmpc.closed_loop_cost`); and both converged SQPs at every tenth state
   of energympc's loop, started from the same guess (the plan its RTI flew there): first controls
   compared (``converged_along_loop``);
3. acados's QP configurations swept (:mod:`.peer_sweep`): each flies the closed loop and is
   timed round robin with energympc's RTI on the recorded states; the fastest one whose
   closed-loop cost is within 1 % of energympc's is chosen (``acados.fastest``);
4. the recorded state sequence replayed to energympc's RTI and that fastest configuration,
   interleaved step by step (the one that goes first alternates), ``passes`` times: wall time
   per step as called from Python (energympc: ``NMPCController.step``; acados: setting x_0,
   ``solve()``, reading u_0, timed in its worker), the thread CPU time of the same (what is left
   without the preemption of a shared machine) and the C-only part (energympc: prep_ms +
   feedback_ms; acados: its ``time_tot``). The cold first step of each pass is left out of the
   statistics. ``ratio_vs_fastest`` (= ``ratio``) is energympc's median over acados's here.

Warm starts differ as each solver is normally used: acados starts from its previous iterate
(unshifted) and sets the stage parameters only when they changed (never on a set point), while
energympc's step shifts its plan by the elapsed time and packs its parameters every call, inside
its timed step. Both use the same parameter vector and, on the cold first step, the same hover
guess converged by their own SQP.
"""

from __future__ import annotations

import gc
import math
import os
import sys
import time

import numpy as np

from .acados import AcadosController, AcadosPeer, PeerBuildError, sweep_configs
from .peer_sweep import format_sweep, sweep_closed_loops, sweep_figures, sweep_replay

TARGET_RATIO = 0.2  # issue 18, must-show 5: <= 0.2x acados's fastest configuration


class _Recording:
    """Wraps a controller and records the (t, x) it is asked for, and the plan it returned."""

    def __init__(self, ctrl):
        self.ctrl, self.name, self.states, self.plans = ctrl, ctrl.name, [], []

    def reset(self, x0=None, t0: float = 0.0):
        self.states, self.plans = [], []
        self.ctrl.reset(x0, t0)

    def step(self, t, x, reference):
        self.states.append((float(t), np.array(x, float)))
        u, info = self.ctrl.step(t, x, reference)
        self.plans.append((info.get("predicted_x"), info.get("predicted_u")))
        return u, info


def _converged_along_loop(emb, peer, aco, rec, reference, cfg, stride: int) -> dict:
    """Both converged SQPs at every ``stride``-th state of energympc's closed loop (the cold
    first one left out), each started from the same guess: the plan energympc's RTI flew at
    that state (the warm start a converged MPC has in flight). First controls compared."""
    rows = []
    for i in range(stride, len(rec.states), stride):
        (t, x), (X, U) = rec.states[i], rec.plans[i]
        if X is None or U is None:
            continue
        X = np.asarray(X, float)[:, : emb.ocp.nx]
        P = aco.parameters(t, reference)
        r = emb.solver.solve(x, P, cfg, emb.ocp.pack_w(X, U), max_iter=500, tol=1e-10,
                             exact=True)  # fmt: skip
        u_e = emb.ocp.unpack(r["w"])[1][0]
        a = peer.solve(x, P, X, U)
        rows.append({"t_s": t, "u0_max_abs_diff": float(np.max(np.abs(np.asarray(a["u0"]) - u_e))),
                     "energympc_cost": float(r["cost"]), "acados_cost": float(a["cost"]),
                     "energympc_status": r["status"], "acados_status": int(a["status"]),
                     "energympc_iterations": int(r["iterations"]),
                     "acados_iterations": int(a["sqp_iter"])})  # fmt: skip
    du = [row["u0_max_abs_diff"] for row in rows]
    return {"states": len(rows), "u0_max_abs_diff_max": float(max(du)) if du else math.nan,
            "u0_max_abs_diff_median": float(np.median(du)) if du else math.nan,
            "all_converged": all(r["energympc_status"] == "ok" and r["acados_status"] == 0
                                 for r in rows),
            "per_state": rows}  # fmt: skip


def _stats(ms) -> tuple[float, float]:
    a = np.asarray(ms, float)
    return float(np.median(a)), float(np.percentile(a, 99))


def run_peer_bench(cfg, params, x0, reference, duration_s: float = 3.0, passes: int = 5,
                   peer: AcadosPeer | None = None, case: str = "",
                   converged_stride: int = 10, quick: bool = False,
                   sweep_passes: int = 2) -> dict:  # fmt: skip
    """Side-by-side benchmark of energympc's embedded RTI and acados's (module docstring):
    1. :func:`_first_ocp`, 2. :func:`_closed_loops`, 3. the sweep (:mod:`.peer_sweep`,
    ``sweep_passes`` round-robin passes), 4. :func:`_replay` against the fastest; ``peer``: a
    running acados worker whose configurations are swept (default: one started here with
    :func:`.acados.sweep_configs` (``quick``: its quick set) and closed at the end)."""
    load_before = os.getloadavg()
    own = peer is None
    t_start = time.perf_counter()
    peer = peer or AcadosPeer(cfg, configs=sweep_configs(cfg.nodes, quick=quick))
    own_cpus = _affinity(0)
    try:
        placement = _place(peer)
        aco = AcadosController(peer, cfg, params)
        first = _first_ocp(cfg, params, x0, reference, peer, aco)
        loops = _closed_loops(cfg, params, x0, reference, duration_s, peer, aco, first["emb"],
                              converged_stride)  # fmt: skip
        sweep = _sweep(cfg, params, x0, reference, duration_s, peer, aco, loops, sweep_passes,
                       spin=placement is not None)  # fmt: skip
        loops["sim_a"] = sweep["sims"][sweep["acados"]["fastest"]]
        fastest = sweep["acados"]["fastest"]
        replay = _replay(loops["rti"], peer, aco, loops["rec"].states, reference, cfg, passes,
                         fastest, spin=placement is not None)  # fmt: skip
        _restore(peer, own_cpus)  # the same replay as the OS places it, blocking waits
        blocking = _timing_figures(_replay(loops["rti"], peer, aco, loops["rec"].states,
                                           reference, cfg, passes, fastest))  # fmt: skip
    finally:
        _restore(peer, own_cpus)
        if own:
            peer.close()
    timing = _timing_figures(replay)
    return {
        "case": f"{case + ', ' if case else ''}H={cfg.horizon_s:g} s, N={cfg.nodes}, "
                f"RK4x{cfg.rk4_substeps}, closed loop {duration_s:g} s",
        "rti_steps_timed": len(replay["e_ms"]), "passes": passes,
        **timing,
        "ratio_vs_fastest": timing["ratio"],
        "placement": _placement_record(placement, blocking),
        "acados": {**sweep["acados"], "sweep": _sweep_design(peer, quick, sweep_passes)},
        "energympc_compile_flags": " ".join(_energympc_flags()),
        **_agreement_figures(first, loops["along"]),
        **_loop_figures(loops, reference, cfg),
        **_provenance(peer),
        "wall_s": time.perf_counter() - t_start,
        "load_average_before": list(load_before),
        "load_average_after": list(os.getloadavg()),
    }  # fmt: skip


def run_peer_case(duration_s: float = 3.0, quick: bool = False) -> dict:
    """:func:`run_peer_bench` on the report's benchmark case (:mod:`.case`) with the shipped
    parameters and NMPC configuration, closed loops of ``duration_s`` [s]; ``quick``: the quick
    set of acados configurations (:func:`.acados.sweep_configs`)."""
    from ..control.nmpc import NMPCConfig
    from ..vehicle.parameters import load_params
    from .case import benchmark_case

    x0, ref = benchmark_case()
    return run_peer_bench(NMPCConfig.from_constraints(), load_params(), x0, ref, duration_s,
                          case="pitch -30 deg recovery, 50 Hz", quick=quick)  # fmt: skip


def _first_ocp(cfg, params, x0, reference, peer, aco) -> dict:
    """1. The first OCP converged by both from the same hover guess, and each solver started at
    the other's optimum (the OCP is nonconvex: from the same guess the two SQPs may end in
    different local optima; an identical OCP stays at the other's)."""
    from ..control.nmpc import NMPCController

    emb = NMPCController(cfg, solver="embedded", mode="converged", params=params, tol=1e-10,
                         max_iter=500)  # fmt: skip
    u_e, info_e = emb.step(0.0, x0, reference)
    X, U = aco.hover_guess(x0)
    P0 = aco.parameters(0.0, reference)
    sol = peer.solve(x0, P0, X, U)
    at_e = peer.solve(x0, P0, info_e["predicted_x"], info_e["predicted_u"])
    w_a = emb.ocp.pack_w(np.array(sol["X"]), np.array(sol["U"]))
    r_at_a = emb.solver.solve(x0, P0, cfg, w_a, max_iter=500, tol=1e-10, exact=True)
    return {"emb": emb, "u_e": u_e, "info_e": info_e, "sol": sol, "u_a": np.asarray(sol["u0"]),
            "at_e": at_e, "r_at_a": r_at_a,
            "u_e_at_a": emb.ocp.unpack(r_at_a["w"])[1][0]}  # fmt: skip


def _closed_loops(cfg, params, x0, reference, duration_s, peer, aco, emb, stride) -> dict:
    """2. A closed loop flown by energympc's RTI (its states and plans recorded), one flown by
    acados's, same simulator and scenario; both converged SQPs along the first
    (:func:`_converged_along_loop`)."""
    from ..control.nmpc import NMPCController
    from ..simulation import simulate

    rti = NMPCController(cfg, solver="embedded", mode="rti", params=params)
    rec = _Recording(rti)
    sim_e = simulate(rec, reference, duration_s, params, x0=x0)
    along = _converged_along_loop(emb, peer, aco, rec, reference, cfg, stride)
    return {"rti": rti, "rec": rec, "sim_e": sim_e, "along": along}


def _sweep(cfg, params, x0, reference, duration_s, peer, aco, loops, passes,
           spin: bool = False) -> dict:  # fmt: skip
    """3. Every acados configuration's closed loop and round-robin timing; the fastest within
    1 % of energympc's closed-loop cost (:mod:`.peer_sweep`)."""
    from ..simulation.cost import closed_loop_cost

    sims = sweep_closed_loops(cfg, params, x0, reference, duration_s, peer)
    peer.spin(spin)  # as in the head-to-head replay (:func:`_place`)
    try:
        rep = sweep_replay(loops["rti"], peer, aco, loops["rec"].states, reference, cfg, passes)
    finally:
        peer.spin(False)
    cost_e = closed_loop_cost(loops["sim_e"].df, reference, cfg)
    return {"sims": sims, "acados": sweep_figures(peer, rep, sims, cost_e, reference, cfg)}


def _affinity(pid: int) -> set | None:
    try:
        return os.sched_getaffinity(pid)
    except (AttributeError, OSError):  # not Linux, or the process is gone
        return None


def _place(peer) -> dict | None:
    """Pins this process and acados's worker each on a core of its own, for the headline replay
    (both then wait for the other by polling: :meth:`.acados.AcadosPeer.spin`). On this kind of
    machine a process that blocks, even for the 0.7 ms of the other's step, starts its next step
    with cold caches: energympc's step, called from Python, measured 0.44 ms back to back,
    0.76 ms after a 0.7 ms sleep and 1.29 ms after 19 ms. Interleaved with blocking waits, acados
    always waits ~0.7 ms before its step and energympc 0 or ~3 ms before its own, alternately;
    awake and apart, each runs as a controller does on a flight computer that keeps its core
    (isolcpus, cpu_dma_latency). None when fewer than two CPUs are allowed or the platform
    cannot pin."""
    cpus = sorted(_affinity(0) or ())
    pid = getattr(getattr(peer, "proc", None), "pid", None)
    if len(cpus) < 2 or pid is None:
        return None
    try:
        _pin_process(os.getpid(), {cpus[0]})
        _pin_process(pid, {cpus[1]})
    except OSError:
        return None
    return {"energympc_cpu": cpus[0], "acados_cpu": cpus[1]}


def _pin_process(pid: int, cpus: set) -> None:
    """Every thread of ``pid`` on ``cpus`` (sched_setaffinity moves one thread: a process's
    BLAS or OpenMP threads, spinning after a call, would stay on the other's core)."""
    from pathlib import Path

    tids = [int(t.name) for t in Path(f"/proc/{pid}/task").iterdir()] if Path(
        f"/proc/{pid}/task").is_dir() else [pid]  # fmt: skip
    for tid in tids:
        try:
            os.sched_setaffinity(tid, cpus)
        except ProcessLookupError:  # a thread that has just ended
            pass


def _restore(peer, cpus: set | None) -> None:
    if cpus is None:
        return
    for pid in (os.getpid(), getattr(getattr(peer, "proc", None), "pid", None)):
        if pid is not None:
            try:
                _pin_process(pid, cpus)
            except OSError:  # the worker has exited
                pass


def _placement_record(placement: dict | None, blocking: dict) -> dict:
    """Where the two ran (:func:`_place`), and the same replay's figures as the OS places the
    two processes, each blocking while the other runs (``blocking``)."""
    keys = ("energympc_rti_ms_median", "acados_rti_ms_median", "ratio",
            "energympc_rti_c_ms_median", "acados_rti_c_ms_median", "ratio_c", "ratio_cpu",
            "rti_ms_median_by_order")  # fmt: skip
    rec = {"blocking_os_placed": {k: blocking[k] for k in keys}}
    if placement is None:
        return {"pinned": False, "why": "fewer than two CPUs allowed, or pinning unsupported: "
                                        "the OS placed both processes", **rec}  # fmt: skip
    return {"pinned": True, "awake": True, **placement,
            "headline": "each on its own core, both polling while the other runs (awake); "
                        "the same replay with blocking waits, placed by the OS, below",
            **rec}  # fmt: skip


def _sweep_design(peer, quick: bool, passes: int) -> dict:
    """What was swept, and what a quick run left out."""
    full = [c["name"] for c in sweep_configs(peer.cfg.nodes)]
    swept = list(peer.configs) + list(peer.info.get("unavailable", {}))
    return {"quick": quick, "configs_swept": swept,
            "not_swept": [n for n in full if n not in swept],
            "design": "cross product of the HPIPM QP solvers (partial condensing, "
                      "qp_solver_cond_N = N, 5, 1; full condensing) and hpipm_mode (BALANCE, "
                      "SPEED, SPEED_ABS, ROBUST), plus full-condensing qpOASES; each its own "
                      "generated SQP-RTI solver; closed loop each, then round-robin timing "
                      f"with energympc's RTI ({passes} pass(es)), then energympc head to head "
                      "with the fastest within 1 %",
            "round_robin_passes": passes}  # fmt: skip


def _energympc_flags() -> tuple[str, ...]:
    from ..solvers.library import LIBRARY_FLAGS

    return LIBRARY_FLAGS


def _replay(rti, peer, aco, states, reference, cfg, passes: int, config=None,
            spin: bool = False) -> dict:  # fmt: skip
    """4. The recorded state sequence replayed to energympc's RTI and acados's configuration
    ``config``, interleaved step by step (the one that goes first alternates), ``passes``
    times; per timed step: wall, C-only and thread CPU times [ms] of both, who went first, and
    the controls' largest difference."""
    rep = {k: [] for k in ("e_ms", "e_c", "e_cpu", "a_ms", "a_c", "a_cpu", "du", "e_first")}
    peer.spin(spin)  # ``spin``: both wait for each other by polling (:func:`_place`) ...
    if spin:  # ... and neither collects garbage meanwhile: here the garbage of parsing
        gc.collect()  # acados's replies would be collected inside energympc's timed steps
        gc.disable()  # (the worker stops its own collector with ``spin``)
    try:
        _replay_passes(rep, rti, peer, aco, states, reference, cfg, passes, config)
    finally:
        gc.enable()
        peer.spin(False)
    return rep


def _replay_passes(rep, rti, peer, aco, states, reference, cfg, passes, config) -> None:
    for p in range(passes):
        rti.reset(None)
        peer.reset(config)
        for i, (t, x) in enumerate(states):
            P = aco.parameters(t, reference)  # outside acados's timed part
            X, U = aco.hover_guess(x) if i == 0 else (None, None)
            res = {}
            for who in ("e", "a") if (i + p) % 2 == 0 else ("a", "e"):
                if who == "e":
                    t0 = time.perf_counter()
                    u, info = rti.step(t, x, reference)
                    res["e"] = ((time.perf_counter() - t0) * 1e3, info, u)
                else:
                    res["a"] = peer.step(x, P, X, U, config)
            if i == 0:  # the cold first step converges in both: not an RTI step
                continue
            wall, info, u = res["e"]
            if not info["ok"] or res["a"]["status"] != 0:
                raise PeerBuildError(f"RTI step failed at t = {t:.2f} s (energympc "
                                     f"{info['status']}, acados status "
                                     f"{res['a']['status']})")  # fmt: skip
            rep["e_ms"].append(wall)
            rep["e_first"].append((i + p) % 2 == 0)  # energympc's step ran before acados's
            # (.get: the solver's info keys are being reworked elsewhere)
            rep["e_c"].append(info.get("prep_ms", np.nan) + info.get("feedback_ms", np.nan))
            rep["e_cpu"].append(info.get("cpu_ms", np.nan))
            rep["a_ms"].append(res["a"]["ms"])
            rep["a_c"].append(res["a"]["c_ms"])
            rep["a_cpu"].append(res["a"]["cpu_ms"])
            rep["du"].append(float(np.max(np.abs(u - np.clip(res["a"]["u"], cfg.u_lower,
                                                             cfg.u_upper)))))  # fmt: skip


def _timing_figures(rep: dict) -> dict:
    """Median and p99 step times [ms] of both (wall, C part, thread CPU), their ratios, the
    medians by who went first, and the controls' agreement on the same states."""
    em, ep = _stats(rep["e_ms"])
    am, ap = _stats(rep["a_ms"])
    ecm, ecp = _stats(rep["e_c"])
    acm, acp = _stats(rep["a_c"])
    ecpu, acpu = float(np.median(rep["e_cpu"])), float(np.median(rep["a_cpu"]))
    first = np.array(rep["e_first"])
    e_ms, a_ms = np.asarray(rep["e_ms"]), np.asarray(rep["a_ms"])
    by_order = {  # loaded machine: a step's wall time depends on what ran just before it
        "energympc_when_first": float(np.median(e_ms[first])),
        "energympc_when_second": float(np.median(e_ms[~first])),
        "acados_when_first": float(np.median(a_ms[~first])),
        "acados_when_second": float(np.median(a_ms[first])),
    }
    du = rep["du"]
    return {
        "energympc_rti_ms_median": em, "energympc_rti_ms_p99": ep,
        "acados_rti_ms_median": am, "acados_rti_ms_p99": ap,
        "ratio": em / am,
        "target_ratio": TARGET_RATIO,
        "energympc_rti_c_ms_median": ecm, "energympc_rti_c_ms_p99": ecp,
        "acados_rti_c_ms_median": acm, "acados_rti_c_ms_p99": acp,
        "ratio_c": ecm / acm,
        "rti_ms_median_by_order": by_order,
        "energympc_rti_cpu_ms_median": ecpu, "acados_rti_cpu_ms_median": acpu,
        "ratio_cpu": ecpu / acpu,
        "rti_u_max_abs_diff_median": float(np.median(du)),
        "rti_u_max_abs_diff_max": float(np.max(du)),
    }  # fmt: skip


def _agreement_figures(first: dict, along: dict) -> dict:
    """The converged solutions compared: first controls from the same hover guess, at each
    other's optimum and along energympc's loop; costs, statuses and iterations."""
    u_e, u_a, at_e, r_at_a = first["u_e"], first["u_a"], first["at_e"], first["r_at_a"]
    u_e_at_a, info_e, sol = first["u_e_at_a"], first["info_e"], first["sol"]
    return {
        "energympc_u0_converged": [float(v) for v in u_e],
        "acados_u0_converged": u_a.tolist(),
        "u0_max_abs_diff": float(np.max(np.abs(u_a - u_e))),
        "u0_agree_1e-4": bool(np.max(np.abs(u_a - u_e)) <= 1e-4),
        "converged_along_loop": along,
        "u0_agree_1e-4_along_loop": bool(along["states"] > 0 and along["all_converged"]
                                         and along["u0_max_abs_diff_max"] <= 1e-4),
        "u0_agree_1e-4_at_each_others_optimum": bool(
            max(abs(np.asarray(at_e["u0"]) - u_e).max(), abs(u_e_at_a - u_a).max()) <= 1e-4),
        "acados_at_energympc_optimum": {
            "u0_max_abs_diff": float(np.max(np.abs(np.asarray(at_e["u0"]) - u_e))),
            "cost": float(at_e["cost"]), "status": int(at_e["status"]),
            "iterations": int(at_e["sqp_iter"])},
        "energympc_at_acados_optimum": {
            "u0_max_abs_diff": float(np.max(np.abs(u_e_at_a - u_a))),
            "cost": float(r_at_a["cost"]), "status": r_at_a["status"],
            "iterations": int(r_at_a["iterations"])},
        "energympc_converged_cost": float(info_e["cost"]),
        "acados_converged_cost": float(sol["cost"]),
        "energympc_converged_status": info_e["status"],
        "energympc_converged_iterations": int(info_e["iterations"]),
        "acados_converged_status": int(sol["status"]),
        "acados_converged_iterations": int(sol["sqp_iter"]),
    }  # fmt: skip


def _loop_figures(loops: dict, reference, cfg) -> dict:
    """Closed-loop cost (:func:`energympc.control.nmpc.closed_loop_cost`), final position error
    [m] and failures of the two closed loops."""
    from ..simulation.cost import closed_loop_cost

    sim_e, sim_a = loops["sim_e"], loops["sim_a"]
    return {
        "energympc_closed_loop_cost": closed_loop_cost(sim_e.df, reference, cfg),
        "acados_closed_loop_cost": closed_loop_cost(sim_a.df, reference, cfg),
        "energympc_final_position_error_m": float(sim_e.metrics["final_position_error_m"]),
        "acados_final_position_error_m": float(sim_a.metrics["final_position_error_m"]),
        "energympc_closed_loop_failures": int(sim_e.metrics["controller_failures"]),
        "acados_closed_loop_failures": int(sim_a.metrics["controller_failures"]),
    }


def _provenance(peer) -> dict:
    """Versions of both sides and the acados build's options and cache state."""
    import casadi as ca

    from .. import __version__

    return {
        "versions": {
            "energympc": __version__,
            "python": sys.version.split()[0],
            "casadi": ca.__version__,
            "acados_venv": peer.info["versions"],
        },
        "acados_options": peer.info["options"],
        "acados_build_cached": peer.info["cached"],
        "acados_build_s": peer.info["build_s"],
    }


def format_peer_table(r: dict) -> str:
    v = r["versions"]
    rows = [
        ("RTI step median [ms] (wall, from Python)", "energympc_rti_ms_median",
         "acados_rti_ms_median"),
        ("RTI step p99 [ms]", "energympc_rti_ms_p99", "acados_rti_ms_p99"),
        ("RTI step thread CPU median [ms]", "energympc_rti_cpu_ms_median",
         "acados_rti_cpu_ms_median"),
        ("RTI C part median [ms]", "energympc_rti_c_ms_median", "acados_rti_c_ms_median"),
        ("converged cost (first OCP)", "energympc_converged_cost", "acados_converged_cost"),
        ("closed-loop cost", "energympc_closed_loop_cost", "acados_closed_loop_cost"),
        ("final position error [m]", "energympc_final_position_error_m",
         "acados_final_position_error_m"),
    ]  # fmt: skip
    ac, sw = r["acados"], r["acados"]["sweep"]
    out = [f"energympc bench --peers: {r['case']}", "",
           format_sweep(ac, r["energympc_closed_loop_cost"]),
           f"swept {len(sw['configs_swept'])} configuration(s)"
           + (f" (--quick; not swept: {', '.join(sw['not_swept'])})" if sw["not_swept"] else ""),
           "", f"head to head with the fastest, {ac['fastest']} ({r['passes']} interleaved "
           "passes):", f"{'':<42}{'energympc':>12}{'acados':>12}"]  # fmt: skip
    out += [f"{label:<42}{r[a]:>12.4f}{r[b]:>12.4f}" for label, a, b in rows]
    out += [
        "",
        f"ratio energympc / acados's fastest (RTI median, wall): {r['ratio_vs_fastest']:.3f} "
        f"(target <= {r['target_ratio']}); thread CPU time: {r['ratio_cpu']:.3f}; C part only: "
        f"{r['ratio_c']:.3f}; energympc built with {r['energympc_compile_flags']}",
        _format_placement(r["placement"]),
        f"converged first control, both started from energympc's RTI plan at "
        f"{r['converged_along_loop']['states']} states of the closed loop: max |du0| = "
        f"{r['converged_along_loop']['u0_max_abs_diff_max']:.1e} (must be <= 1e-4), median "
        f"{r['converged_along_loop']['u0_max_abs_diff_median']:.1e}",
        f"converged first OCP from the same hover guess: max |du0| = "
        f"{r['u0_max_abs_diff']:.1e}, costs {r['energympc_converged_cost']:.6f} / "
        f"{r['acados_converged_cost']:.6f} (a nonconvex OCP: each SQP may end in another local "
        f"optimum); SQP iterations energympc {r['energympc_converged_iterations']}, acados "
        f"{r['acados_converged_iterations']}",
        f"each solver started at the other's optimum: acados at energympc's max |du0| "
        f"{r['acados_at_energympc_optimum']['u0_max_abs_diff']:.1e} (cost "
        f"{r['acados_at_energympc_optimum']['cost']:.6f}), energympc at acados's "
        f"{r['energympc_at_acados_optimum']['u0_max_abs_diff']:.1e} (cost "
        f"{r['energympc_at_acados_optimum']['cost']:.6f})",
        "RTI wall median by order [ms]: energympc first {energympc_when_first:.3f}, second "
        "{energympc_when_second:.3f}; acados first {acados_when_first:.3f}, second "
        "{acados_when_second:.3f}".format(**r["rti_ms_median_by_order"]),
        f"RTI controls on the same states: max |du| median {r['rti_u_max_abs_diff_median']:.1e}, "
        f"max {r['rti_u_max_abs_diff_max']:.1e} ({r['rti_steps_timed']} steps, {r['passes']} "
        "interleaved passes)",
        f"energympc {v['energympc']} (Python {v['python']}, CasADi {v['casadi']}); acados "
        f"comma-deps-acados {v['acados_venv']['comma_deps_acados']} (Python "
        f"{v['acados_venv']['python']}, CasADi {v['acados_venv']['casadi']})",
        "load average before "
        + ", ".join(f"{x:.2f}" for x in r["load_average_before"])
        + "; after "
        + ", ".join(f"{x:.2f}" for x in r["load_average_after"])
        + f" (2 cores); wall {r['wall_s']:.1f} s",
    ]
    return "\n".join(out)


def _format_placement(pl: dict) -> str:
    b = pl["blocking_os_placed"]
    where = (f"pinned and awake: energympc on CPU {pl['energympc_cpu']}, acados on CPU "
             f"{pl['acados_cpu']}" if pl["pinned"] else f"not pinned: {pl['why']}")  # fmt: skip
    return (
        f"{where}; the same replay with blocking waits, placed by the OS: "
        f"{b['energympc_rti_ms_median']:.3f} vs {b['acados_rti_ms_median']:.3f} ms, ratio "
        f"{b['ratio']:.3f} (C part {b['ratio_c']:.3f})"
    )
