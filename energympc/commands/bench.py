"""Benchmark the NMPC solvers on the report's case (3.1 / Fig. 13), in one process and one run.

Case: x0 at (0, 0, -1) m at rest, pitched -30 deg; reference: same position, upright, at rest;
H = 2 s, N = 25, RK4 with 4 substeps, Q, R, mayer 10, u_s from constraints.yaml; closed loop at
50 Hz for 3 s on the simulator (200 Hz plant, identified 28 ms delay) with IPOPT warm,
the embedded SQP converged and the embedded RTI (IPOPT cold: solves timed at every 10th state of
the warm loop, or a full closed loop with ``--full``); then an RTI horizon sweep N in
{10, 25, 50, 100} (H = 2 s); then the RTI step with the OCP on the full battery state (16
states) beside the 14-state OCP, interleaved step by step (energympc.bench.case.
state_count_comparison; alone with ``--battery-states``). Closed-loop cost, the same for every
solver: sum over plant samples of dt * l(x, u) plus mayer_factor * l_nc(x_end)
(energympc.control.nmpc.closed_loop_cost). Times are wall times of the controller's step (Python
included), measured side by side on this machine.
"""

from __future__ import annotations

import os
import time

import numpy as np

from ..bench.case import (
    benchmark_case,
    recovery_time_s,
    state_count_comparison,
    supervisor_overhead,
)
from ._common import positive_float, positive_int, print_json

HELP = "benchmark the NMPC solvers (IPOPT vs embedded RTI) on the report's -30 deg recovery"
SWEEP = (10, 25, 50, 100)


def add_arguments(p):
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="short smoke run (CI): 0.5 s loops")
    p.add_argument("--duration", type=positive_float, default=None, help="closed-loop seconds")
    p.add_argument("--emit-c", metavar="DIR", help="also write the embedded solver's C sources")
    p.add_argument("--full", action="store_true",
                   help="also run IPOPT cold as a full closed loop (default: cold solves timed "
                        "at every 10th state of the warm IPOPT loop; ~1.5 min more)")  # fmt: skip
    p.add_argument("--battery-states", action="store_true",
                   help="only the RTI step with the full battery state (16 states) beside the "
                        "14-state OCP, side by side on the benchmark case")  # fmt: skip
    p.add_argument("--rounds", type=positive_int, default=None,
                   help="closed-loop rounds of the state-count comparison (default 2; "
                        "--quick: 1)")  # fmt: skip
    p.add_argument("--peers", action="store_true",
                   help="only the side-by-side run against acados (SQP-RTI + HPIPM) on the "
                        "identical OCP (acados: a venv of its own, made on first use)")  # fmt: skip


def open_loop_check(cfg, params, x0, reference) -> dict:
    """Report 3.3 sanity check: first OCP solved converged by the embedded SQP and by IPOPT
    (both from the hover guess), and by IPOPT on Radau collocation (N=6, D=4)."""
    from ..control.nmpc import NMPCController
    from ..ocp import RadauOCP
    from ..solvers.ipopt import IpoptSolver
    from ..vehicle.model import hover_trim, param_vector

    emb = NMPCController(cfg, solver="embedded", mode="converged", params=params, tol=1e-10,
                         max_iter=500)  # fmt: skip
    u_e, info_e = emb.step(0.0, x0, reference)
    o = emb.ocp
    P = emb.parameters(0.0, reference)
    ip = IpoptSolver(o)
    guess = o.initial_guess(x0, hover_trim(param_vector(params)))
    r_cold = ip.solve(x0, P, cfg, guess)
    _, U_cold = o.unpack(r_cold["w"])
    out = {
        "embedded_status": info_e["status"],
        "embedded_iterations": info_e["iterations"],
        "open_loop_cost": info_e["cost"],
        "open_loop_u0": [float(v) for v in u_e],
        "ipopt_from_hover": {
            "cost": r_cold["cost"],
            "u0": U_cold[0].tolist(),
            "status": r_cold["status"],
        },  # fmt: skip
    }
    d = out["ipopt_from_hover"]
    d["u0_max_abs_diff"] = float(np.max(np.abs(np.array(d["u0"]) - u_e)))
    d["cost_rel_diff"] = abs(d["cost"] - info_e["cost"]) / abs(info_e["cost"])
    rcfg = cfg.replace(transcription="radau", nodes=6, radau_degree=4)
    ro = RadauOCP(rcfg)
    rip = IpoptSolver(ro)
    Pr = ro.layout.pack(rcfg, param_vector(params), reference.states(ro.ref_times(rcfg.h)),
                        rcfg.h)  # fmt: skip
    rr = rip.solve(x0, Pr, rcfg, ro.initial_guess(x0, hover_trim(param_vector(params))))
    Xr, Ur = ro.unpack(rr["w"])
    Xe = info_e["predicted_x"]
    te = o.node_times(cfg.h)
    tr = ro.node_times(rcfg.h)
    Xe_at = np.column_stack([np.interp(tr, te, Xe[:, i]) for i in range(14)])
    out["radau"] = {
        "segments": 6, "degree": 4, "status": rr["status"], "cost": rr["cost"],
        "u0": Ur[0].tolist(), "u0_max_abs_diff": float(np.max(np.abs(Ur[0] - u_e))),
        "position_max_diff_m": float(np.max(np.abs(Xr[:, 6:9] - Xe_at[:, 6:9]))),
        "quaternion_max_diff": float(np.max(np.abs(Xr[:, 9:13] - Xe_at[:, 9:13]))),
    }  # fmt: skip
    return out


def closed_loop(ctrl, params, x0, reference, duration, cfg) -> dict:
    from ..control.nmpc import closed_loop_cost
    from ..simulation import simulate

    t0 = time.perf_counter()
    res = simulate(ctrl, reference, duration, params, x0=x0)
    wall = time.perf_counter() - t0
    ms = res.controls["solve_ms"].to_numpy()
    steps = res.steps
    out = {
        "solver": ctrl.solver_name,
        "steps": len(ms),
        "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(np.max(ms)),
        "p99_ms_after_first": float(np.percentile(ms[1:], 99)) if len(ms) > 1 else float("nan"),
        "closed_loop_cost": closed_loop_cost(res.df, reference, cfg),
        "final_position_error_m": res.metrics["final_position_error_m"],
        "final_attitude_error_deg": res.metrics["final_attitude_error_deg"],
        "recovery_time_s": recovery_time_s(res.df),
        "failures": res.metrics["controller_failures"],
        "wall_s": wall,
    }
    cpu = np.array([s.get("cpu_ms", np.nan) for s in steps])
    out["cpu_median_ms"] = float(np.nanmedian(cpu))
    out["cpu_p99_ms"] = float(np.nanpercentile(cpu, 99))
    prep = [s.get("prep_ms") for s in steps[1:] if s.get("prep_ms") is not None]
    fb = [s.get("feedback_ms") for s in steps[1:] if s.get("feedback_ms") is not None]
    if prep:
        out["prep_median_ms"] = float(np.median(prep))
        out["feedback_median_ms"] = float(np.median(fb))
    return out, res


def cold_samples(cfg, params, sim, reference, every: int = 10) -> dict:
    """IPOPT cold (hover guess every solve) at every ``every``-th control step's state of a
    closed-loop run: its solve time without paying for a whole cold closed loop."""
    from ..control.nmpc import NMPCController
    from ..vehicle.model import STATE_NAMES

    ctrl = NMPCController(cfg, solver="ipopt", warm=False, params=params)
    df = sim.df
    ms, its = [], []
    for t in sim.controls["t_s"].to_numpy()[::every]:
        i = int(np.argmin(np.abs(df["t_s"].to_numpy() - t)))
        x = df.iloc[i][list(STATE_NAMES)]
        _, info = ctrl.step(float(t), x.to_numpy(dtype=float), reference)
        ms.append(info["solve_ms"])
        its.append(info["iterations"])
    return {"solves": len(ms), "median_ms": float(np.median(ms)), "max_ms": float(np.max(ms)),
            "median_iterations": float(np.median(its))}  # fmt: skip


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


def run_bench(quick: bool = False, duration: float | None = None, full: bool = False,
              rounds: int | None = None) -> dict:  # fmt: skip
    from ..control.nmpc import NMPCConfig, NMPCController
    from ..vehicle.parameters import load_params

    t_start = time.perf_counter()
    params = load_params()
    cfg = NMPCConfig.from_constraints()
    x0, ref = benchmark_case()
    T = duration or (0.5 if quick else 3.0)
    result = {"case": "pitch -30 deg recovery, H=2 s, N=25, RK4x4, 50 Hz", "duration_s": T}
    result.update(open_loop_check(cfg, params, x0, ref))
    runs = {}
    variants = [("ipopt_warm", "ipopt", "converged", True),
                ("embedded_converged", "embedded", "converged", True),
                ("embedded_rti", "embedded", "rti", True)]  # fmt: skip
    if full:
        variants.insert(0, ("ipopt_cold", "ipopt", "converged", False))
    sims = {}
    for key, solver, mode, warm in variants:
        ctrl = NMPCController(cfg, solver=solver, mode=mode, warm=warm, params=params)
        runs[key], sims[key] = closed_loop(ctrl, params, x0, ref, T, cfg)
    result["closed_loop"] = runs
    if not full:
        result["ipopt_cold_sampled"] = cold_samples(cfg, params, sims["ipopt_warm"], ref,
                                                    every=10 if not quick else 25)  # fmt: skip
    rti, ipw = runs["embedded_rti"], runs["ipopt_warm"]
    result.update(
        solver=rti["solver"],
        ipopt_median_ms=ipw["median_ms"],
        ipopt_cold_median_ms=runs["ipopt_cold"]["median_ms"]
        if full
        else result["ipopt_cold_sampled"]["median_ms"],
        embedded_rti_median_ms=rti["median_ms"],
        embedded_rti_p99_ms=rti["p99_ms"],
        embedded_rti_p99_ms_after_first=rti["p99_ms_after_first"],
        embedded_rti_cpu_median_ms=rti["cpu_median_ms"],
        embedded_rti_cpu_p99_ms=rti["cpu_p99_ms"],
        embedded_rti_prep_median_ms=rti.get("prep_median_ms"),
        embedded_rti_feedback_median_ms=rti.get("feedback_median_ms"),
        embedded_converged_median_ms=runs["embedded_converged"]["median_ms"],
        speedup_rti_vs_ipopt=ipw["median_ms"] / rti["median_ms"],
        closed_loop_cost_gap=(rti["closed_loop_cost"] - ipw["closed_loop_cost"])
        / ipw["closed_loop_cost"],
    )
    scaling = {}
    for n in (10, 25) if quick else SWEEP:
        ctrl = NMPCController(cfg.replace(nodes=n), solver="embedded", mode="rti", params=params)
        r, _ = closed_loop(ctrl, params, x0, ref, T, cfg.replace(nodes=n))
        scaling[str(n)] = r["median_ms"]
    result["horizon_scaling"] = scaling
    if "100" in scaling:
        result["horizon_ratio_100_vs_25"] = scaling["100"] / scaling["25"]
    result.update(state_count_section(quick, duration, rounds))
    result["supervisor"] = supervisor_overhead(params, T)
    result["supervisor_own_median_ms"] = result["supervisor"]["supervisor_own"]["median_ms"]
    result["wall_s"] = time.perf_counter() - t_start
    # the machine may be shared: the load tells how much the wall-clock tails can be trusted
    result["load_average_1min"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return result


def format_table(r: dict) -> str:
    lines = [f"energympc bench: {r['case']}, closed loop {r['duration_s']:g} s", ""]
    lines.append(f"{'solver':<28}{'median ms':>10}{'p99 ms':>9}{'cost':>9}{'final err m':>13}"
                 f"{'recovery s':>12}{'fails':>7}")  # fmt: skip
    for v in r["closed_loop"].values():
        lines.append(f"{v['solver']:<28}{v['median_ms']:>10.3f}{v['p99_ms']:>9.3f}"
                     f"{v['closed_loop_cost']:>9.4f}{v['final_position_error_m']:>13.4f}"
                     f"{v['recovery_time_s']:>12.2f}{v['failures']:>7d}")  # fmt: skip
    lines += [
        "",
        f"IPOPT cold (median): {r['ipopt_cold_median_ms']:.1f} ms"
        + (
            ""
            if "ipopt_cold_sampled" not in r
            else f" ({r['ipopt_cold_sampled']['solves']} cold solves on the warm loop's states)"
        ),
        f"speedup RTI vs IPOPT (warm, median): {r['speedup_rti_vs_ipopt']:.0f}x; closed-loop "
        f"cost gap RTI vs IPOPT: {100 * r['closed_loop_cost_gap']:+.2f}%",
        f"RTI phases (median): preparation {r['embedded_rti_prep_median_ms']:.3f} ms, feedback "
        f"{r['embedded_rti_feedback_median_ms']:.3f} ms; p99 after the cold first step "
        f"{r['embedded_rti_p99_ms_after_first']:.3f} ms; CPU time median "
        f"{r['embedded_rti_cpu_median_ms']:.3f} ms, p99 {r['embedded_rti_cpu_p99_ms']:.3f} ms",
        f"open loop (first OCP): cost {r['open_loop_cost']:.6f}, u0 "
        f"{np.round(r['open_loop_u0'], 5).tolist()}; IPOPT: du0 "
        f"{r['ipopt_from_hover']['u0_max_abs_diff']:.1e}, relative dcost "
        f"{r['ipopt_from_hover']['cost_rel_diff']:.1e}",
        f"Radau N=6 D=4: du0 {r['radau']['u0_max_abs_diff']:.3f}, position "
        f"{r['radau']['position_max_diff_m']:.4f} m, quaternion "
        f"{r['radau']['quaternion_max_diff']:.4f} from multiple shooting",
        "horizon sweep (RTI median ms): "
        + ", ".join(f"N={k}: {v:.3f}" for k, v in r["horizon_scaling"].items()),
        "",
        format_state_count(r["battery_state_count"]),
        "",
        format_supervisor(r["supervisor"]),
        "",
        f"wall {r['wall_s']:.1f} s, load average {r['load_average_1min']} (on 2 cores, above 2 "
        "the wall-clock tails include preemption by other processes)",
    ]
    return "\n".join(lines)


def format_supervisor(sv: dict) -> str:
    o, n = sv["supervisor_own"], sv["nmpc_step"]
    return (f"supervisor's own work per step ({sv['steps']} steps, supervised RTI): median "
            f"{o['median_ms']:.3f} ms, p90 {o['p90_ms']:.3f}, p99 {o['p99_ms']:.3f} (target "
            f"{sv['target_own_median_ms']:g} ms); the NMPC step {n['median_ms']:.3f} ms median, "
            f"ratio {sv['ratio_own_to_nmpc_median']:.2f}")  # fmt: skip


def format_state_count(c: dict) -> str:
    """The side-by-side table of the state-count comparison."""
    lines = [
        f"RTI step by OCP state count ({c['rounds']} round(s) of 2 closed loops of "
        f"{c['duration_s']:g} s, {c['interleaving']}; wall ms called from Python, cold first "
        "steps excluded):",
        f"{'states':>6}{'steps':>7}{'median':>9}{'p90':>9}{'p99':>9}{'prep':>8}{'feedback':>10}"
        f"{'C total':>9}{'final err m':>13}{'cost':>9}",
    ]  # fmt: skip
    for v in c["variants"].values():
        lines.append(f"{v['nx']:>6d}{v['steps']:>7d}{v['median_ms']:>9.3f}{v['p90_ms']:>9.3f}"
                     f"{v['p99_ms']:>9.3f}{v['prep_median_ms']:>8.3f}"
                     f"{v['feedback_median_ms']:>10.3f}{v['c_median_ms']:>9.3f}"
                     f"{v['final_position_error_m']:>13.4f}"
                     f"{v['closed_loop_cost']:>9.4f}")  # fmt: skip
    q = c["ratio"]
    lines.append(f"{'ratio':>6}{'':>7}{q['median']:>9.3f}{q['p90']:>9.3f}{q['p99']:>9.3f}"
                 f"{q['prep_median']:>8.3f}{q['feedback_median']:>10.3f}{q['c_median']:>9.3f}"
                 f"   ({c['nx_full']}-state / {c['nx_reduced']}-state; load average "
                 f"{c['load_average_1min']})")  # fmt: skip
    return "\n".join(lines)


def run_peers(args) -> int:
    """``--peers``: energympc's RTI and acados's side by side (energympc.bench.acados)."""
    import sys

    from ..bench.acados import PeerUnavailable, format_peer_table, run_peer_bench
    from ..control.nmpc import NMPCConfig
    from ..vehicle.parameters import load_params

    x0, ref = benchmark_case()
    T = args.duration or (0.5 if args.quick else 3.0)
    try:
        r = run_peer_bench(NMPCConfig.from_constraints(), load_params(), x0, ref, T,
                           case="pitch -30 deg recovery, 50 Hz")  # fmt: skip
    except PeerUnavailable as e:
        print(f"energympc bench --peers: {e}", file=sys.stderr)
        return 2
    print_json(r) if args.json else print(format_peer_table(r))
    return 0


def run(args) -> int:
    if args.peers:
        return run_peers(args)
    if args.emit_c:
        from ..report.outputs import check_output_dir
        from ..solvers.embedded import export_c

        check_output_dir(args.emit_c, "--emit-c")

        for path in export_c(args.emit_c):
            if not args.json:
                print(f"wrote {path}")
    if args.battery_states:
        r = state_count_section(args.quick, args.duration, args.rounds)
        print_json(r) if args.json else print(format_state_count(r["battery_state_count"]))
        return 0
    r = run_bench(quick=args.quick, duration=args.duration, full=args.full, rounds=args.rounds)
    if args.json:
        print_json(r)
    else:
        print(format_table(r))
    return 0
