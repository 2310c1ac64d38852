"""The NMPC solvers on the report's benchmark case (3.1 / Fig. 13), in one process and one run:
the ``energympc bench`` table.

Case (:mod:`.case`): x0 at (0, 0, -1) m at rest, pitched -30 deg; reference: same position,
upright, at rest; H = 2 s, N = 25, RK4 with 2 substeps, Q, R, mayer 10, u_s from
constraints.yaml; closed loop at 50 Hz for 3 s on the simulator (200 Hz plant, identified 28 ms
delay) with IPOPT warm, the embedded SQP converged and the embedded RTI (IPOPT cold: solves
timed at every 10th state of the warm loop, or a full closed loop with ``full``); then an RTI
horizon sweep N in :data:`SWEEP` (H = 2 s); then the state-count comparison
(:mod:`.state_count`), the supervisor's own work (:mod:`.overhead`) and the exported
controller's instructions per period (:mod:`.instructions`). Closed-loop cost, the
same for every solver: sum over plant samples of dt * l(x, u) plus mayer_factor * l_nc(x_end)
(:func:`energympc.control.nmpc.closed_loop_cost`). Times are wall times of the controller's step
(Python included), measured side by side on this machine.
"""

from __future__ import annotations

import os
import time

import numpy as np

from ..vehicle.model import IP, IQ, NX_BASE
from .case import benchmark_case, recovery_time_s
from .instructions import instructions_section
from .overhead import supervisor_overhead
from .state_count import state_count_section

SWEEP = (10, 25, 50, 100)  # the RTI horizon sweep's node counts (H = 2 s)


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
    Xe_at = np.column_stack([np.interp(tr, te, Xe[:, i]) for i in range(NX_BASE)])
    out["radau"] = {
        "segments": 6, "degree": 4, "status": rr["status"], "cost": rr["cost"],
        "u0": Ur[0].tolist(), "u0_max_abs_diff": float(np.max(np.abs(Ur[0] - u_e))),
        "position_max_diff_m": float(np.max(np.abs(Xr[:, IP] - Xe_at[:, IP]))),
        "quaternion_max_diff": float(np.max(np.abs(Xr[:, IQ] - Xe_at[:, IQ]))),
    }  # fmt: skip
    return out


def closed_loop(ctrl, params, x0, reference, duration, cfg) -> tuple:
    """(figures, SimResult) of one closed loop of ``ctrl``: step times [ms] (wall, CPU, RTI
    phases), closed-loop cost, final errors, recovery time [s], failures."""
    from ..simulation import simulate
    from ..simulation.cost import closed_loop_cost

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


def run_bench(quick: bool = False, duration: float | None = None, full: bool = False,
              rounds: int | None = None) -> dict:  # fmt: skip
    """Everything of ``energympc bench`` (module docstring): ``quick`` 0.5 s loops and a short
    sweep, ``duration`` [s] of every closed loop, ``full`` IPOPT cold as a closed loop,
    ``rounds`` of the state-count comparison."""
    from ..control.nmpc import NMPCConfig, NMPCController
    from ..vehicle.parameters import load_params

    t_start = time.perf_counter()
    params = load_params()
    cfg = NMPCConfig.from_constraints()
    x0, ref = benchmark_case()
    T = duration or (0.5 if quick else 3.0)
    case = f"pitch -30 deg recovery, H={cfg.horizon_s:g} s, N={cfg.nodes}, RK4x{cfg.rk4_substeps}"
    result = {"case": f"{case}, 50 Hz", "duration_s": T}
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
    result.update(instructions_section(quick, duration))  # the exported controller's count
    result["wall_s"] = time.perf_counter() - t_start
    # the machine may be shared: the load tells how much the wall-clock tails can be trusted
    result["load_average_1min"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return result
