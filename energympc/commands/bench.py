"""Benchmark the NMPC solvers on the report's case (3.1 / Fig. 13), in one process and one run:
IPOPT warm and cold, the embedded SQP converged and the embedded RTI in closed loop, an RTI
horizon sweep, the OCP's state count and the supervisor's own work
(:func:`energympc.bench.solvers.run_bench`; ``--battery-states``: the state count alone,
:mod:`energympc.bench.state_count`; ``--peers``: beside acados, :mod:`energympc.bench.peers`;
``--instructions``: the exported controller's instructions per period alone, counted with
valgrind, :mod:`energympc.bench.instructions`).
Times are wall times of the controller's step (Python included), measured side by side on this
machine.
"""

from __future__ import annotations

import numpy as np

from ..bench.instructions import instructions_section
from ..bench.solvers import run_bench
from ..bench.state_count import state_count_section
from ._common import positive_float, positive_int, print_json

HELP = "benchmark the NMPC solvers (IPOPT vs embedded RTI) on the report's -30 deg recovery"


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
    p.add_argument("--instructions", action="store_true",
                   help="only the exported C controller's instructions per control period "
                        "(EKF + NMPC step; valgrind's callgrind) on the benchmark flight and a "
                        "faulted one")  # fmt: skip
    p.add_argument("--peers", action="store_true",
                   help="only the side-by-side run against acados SQP-RTI on the identical OCP: "
                        "17 QP configurations swept (--quick: 3), then head to head with the "
                        "fastest within 1 %% of energympc's closed-loop cost (acados: a venv of "
                        "its own, made on first use; builds cached)")  # fmt: skip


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
        format_instructions(r),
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


def format_instructions(r: dict) -> str:
    """The instruction counts per control period (one line without valgrind)."""
    c = r["controller_instructions"]
    if r["controller_instructions_max"] is None:
        return f"controller instructions per period: none ({c['note']})"
    lines = [f"exported controller's instructions per control period (EKF + NMPC step; "
             f"{c['build']}; {c['duration_s']:g} s flights):",
             f"{'flight':<9}{'periods':>8}{'median':>12}{'p99':>13}{'max':>14}{'warm max':>12}"
             f"{'cold starts':>12}"]  # fmt: skip
    for name, f in c["flights"].items():
        lines.append(
            f"{name:<9}{f['periods']:>8d}{f['median']:>12.4g}{f['p99']:>13.4g}"
            f"{f['max']:>14.4g}{(f['warm'] or {}).get('max', 0):>12.4g}{f['cold_starts']:>12d}"
        )
    lines.append(
        f"max {r['controller_instructions_max']:.4g} against the budget "
        f"{c['budget_instructions']:.0e} (20 ms at 1 GHz, 1 instruction/cycle, 4x "
        f"margin): {'within' if c['within_budget'] else 'OVER'}; the header's worst "
        f"case priced at the measured units {c['header_worst_case_estimate']:.3g}"
    )
    return "\n".join(lines)


def note_instructions(r: dict, json: bool) -> None:
    """Without a count (no valgrind), the reason in one line on stderr beside the JSON."""
    import sys

    if json and r["controller_instructions_max"] is None:
        print(f"energympc bench: {r['controller_instructions']['note']}", file=sys.stderr)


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
    if "battery_rows" in c:  # the full-state OCP with its battery rows active, alongside
        r, q = c["battery_rows"], c["battery_rows"]["ratio"]
        lines.append(f"{'+rows':>6}{r['steps']:>7d}{r['median_ms']:>9.3f}{r['p90_ms']:>9.3f}"
                     f"{r['p99_ms']:>9.3f}{r['prep_median_ms']:>8.3f}"
                     f"{r['feedback_median_ms']:>10.3f}{r['c_median_ms']:>9.3f}   (v >= "
                     f"{r['v_min_cell_v']:g} V, I <= {r['i_max_a']:g} A; rows active in "
                     f"{r['rows_active_steps']} steps; median {q['median']:.3f}x the "
                     f"{c['nx_reduced']}-state)")  # fmt: skip
    return "\n".join(lines)


def run_peers(args) -> int:
    """``--peers``: energympc's RTI and acados's side by side (energympc.bench.peers)."""
    import sys

    from ..bench.acados import PeerUnavailable
    from ..bench.peers import format_peer_table, run_peer_case

    try:
        r = run_peer_case(args.duration or (0.5 if args.quick else 3.0), quick=args.quick)
    except PeerUnavailable as e:
        print(f"energympc bench --peers: {e}", file=sys.stderr)
        return 2
    print_json(r) if args.json else print(format_peer_table(r))
    return 0


def run(args) -> int:
    if args.peers:
        return run_peers(args)
    if args.emit_c:
        from ..io.atomic import final_paths, staged_folder
        from ..report.outputs import check_output_dir
        from ..solvers.embedded import export_c

        check_output_dir(args.emit_c, "--emit-c")
        with staged_folder(args.emit_c) as tmp:
            paths = final_paths(export_c(tmp), tmp, args.emit_c)
        for path in paths:
            if not args.json:
                print(f"wrote {path}")
    if args.instructions:
        r = instructions_section(args.quick, args.duration)
        print_json(r) if args.json else print(format_instructions(r))
        note_instructions(r, args.json)
        return 0
    if args.battery_states:
        r = state_count_section(args.quick, args.duration, args.rounds)
        print_json(r) if args.json else print(format_state_count(r["battery_state_count"]))
        return 0
    r = run_bench(quick=args.quick, duration=args.duration, full=args.full, rounds=args.rounds)
    if args.json:
        print_json(r)
    else:
        print(format_table(r))
    note_instructions(r, args.json)
    return 0
