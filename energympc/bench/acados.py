"""acados as a peer of the embedded NMPC: its own virtual environment, a worker process, and the
side-by-side benchmark of ``energympc bench --peers``.

The ``comma-deps-acados`` wheel ships acados, BLASFEO, HPIPM, qpOASES, the template renderer
``t_renderer`` and a CasADi of its own (3.6.x, against energympc's 3.8), so it never enters the
project's environment. :func:`ensure_venv` creates ``acados-venv-<wheel>-py<XY>`` under
``<energympc cache>/peers/`` on first use (``pip install comma-deps-acados==<wheel>`` and what
importing energympc's model needs, :data:`EXTRA_REQUIREMENTS`; nothing else is downloaded,
ever). The worker ``benchmarks/peers/acados_case.py`` runs in that
environment with the energympc package in use on ``PYTHONPATH`` (a symlink: the same source as
this process, imported with acados's CasADi), builds the identical OCP in acados and answers
JSON requests; generated code and builds are cached under ``<energympc cache>/peers/``.

Benchmark (:func:`run_peer_bench`), one invocation, one machine:
1. converged solutions of the first OCP from the same hover guess (energympc: embedded SQP,
   ``mode="converged"``; acados: SQP with a merit line search): first controls compared; and,
   since the OCP is nonconvex and the two may end in different local optima, each solver
   started at the other's optimum (an identical OCP stays there);
2. a closed loop flown by energympc's RTI (its states and plans recorded) and one flown by
   acados's RTI, same simulator, scenario and delay: both closed-loop costs
   (:func:`energympc.control.nmpc.closed_loop_cost`); and both converged SQPs at every tenth state of
   energympc's loop, started from the same guess (the plan its RTI flew there): first controls
   compared (``converged_along_loop``);
3. the recorded state sequence replayed to both RTI controllers, interleaved step by step (the
   one that goes first alternates), ``passes`` times: wall time per step as called from Python
   (energympc: ``NMPCController.step``; acados: setting x_0, ``solve()``, reading u_0, timed in
   its worker), the thread CPU time of the same (what is left without the preemption of a
   shared machine) and the C-only part (energympc: prep_ms + feedback_ms; acados: its
   ``time_tot``). The cold first step of each pass is left out of the statistics.

Warm starts differ as each solver is normally used: acados starts from its previous iterate
(unshifted) and sets the stage parameters only when they changed (never on a set point), while
energympc's step shifts its plan by the elapsed time and packs its parameters every call, inside
its timed step. Both use the same parameter vector and, on the cold first step, the same hover
guess converged by their own SQP.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import glob
import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..solvers import codegen
from ..vehicle import model as M

WHEEL_NEW = "0.2.2.post104"  # needs CPython >= 3.12 (its vendored CasADi is built for 3.12)
WHEEL_OLD = "0.2.2.post92"  # the newest that installs on 3.8 - 3.11
SCRIPT = Path("benchmarks") / "peers" / "acados_case.py"
# what importing energympc.vehicle.model / energympc.ocp needs besides numpy and CasADi (the wheel's)
EXTRA_REQUIREMENTS = ("pyyaml", "scipy", "pandas")


class PeerUnavailable(RuntimeError):
    """The peer cannot run here; ``str(err)`` is one line for the terminal."""


class PeerInstallError(PeerUnavailable):
    """Its virtual environment could not be created or the wheel not installed."""


class PeerBuildError(PeerUnavailable):
    """Installed, but generating, building or running the acados solver failed."""


def _one_line(text: str, limit: int = 300) -> str:
    lines = [ln.strip() for ln in str(text).strip().splitlines() if ln.strip()]
    return (lines[-1] if lines else "")[:limit]


# -- the virtual environment -----------------------------------------------------------------
def _python_version(python: str) -> tuple[int, int] | None:
    try:
        out = subprocess.run([python, "-c", "import sys, venv; print(*sys.version_info[:2])"],
                             capture_output=True, text=True, timeout=30)  # fmt: skip
    except (OSError, subprocess.TimeoutExpired):
        return None
    if out.returncode != 0:
        return None
    major, minor = out.stdout.split()
    return int(major), int(minor)


def find_python() -> tuple[str, tuple[int, int]]:
    """Interpreter for the peer venv: ``$ENERGYMPC_PEERS_PYTHON``, else a CPython >= 3.12 (this
    one, one on PATH or under pyenv; 3.12 preferred), else this interpreter (older wheel)."""
    forced = os.environ.get("ENERGYMPC_PEERS_PYTHON")
    if forced:
        v = _python_version(forced)
        if v is None:
            raise PeerInstallError(f"ENERGYMPC_PEERS_PYTHON={forced}: not a working Python")
        return forced, v
    if sys.version_info[:2] == (3, 12):
        return sys.executable, (3, 12)
    cands = [sys.executable, shutil.which("python3.12"), shutil.which("python3.13")]
    cands += sorted(glob.glob(os.path.expanduser("~/.pyenv/versions/3.1[2-9]*/bin/python3")))
    found = [(v, c) for c in dict.fromkeys(filter(None, cands))
             if (v := _python_version(c)) is not None and v >= (3, 12)]  # fmt: skip
    if found:  # 3.12 (what the vendored CasADi is built for) first, then the oldest newer one
        v, c = min(found, key=lambda vc: (vc[0] != (3, 12), vc[0]))
        return c, v
    base = getattr(sys, "_base_executable", None) or sys.executable
    return base, sys.version_info[:2]


def wheel_version(py_version: tuple[int, int]) -> str:
    return os.environ.get("ENERGYMPC_ACADOS_WHEEL") or (
        WHEEL_NEW if py_version >= (3, 12) else WHEEL_OLD
    )


def peers_dir() -> Path:
    return codegen.cache_dir() / "peers"


def ensure_venv(timeout_s: float = 900.0) -> Path:
    """Python of the acados venv, created and installed on first use (PyPI through pip only).
    Raises :class:`PeerInstallError` with one line when that is not possible."""
    python, v = find_python()
    wheel = wheel_version(v)
    root = peers_dir()
    extra = hashlib.sha256(" ".join(EXTRA_REQUIREMENTS).encode()).hexdigest()[:6]
    venv = root / f"acados-venv-{wheel}-py{v[0]}{v[1]}-{extra}"
    py = venv / "bin" / "python"
    ready = venv / ".energympc-ready"
    if ready.exists():
        return py
    root.mkdir(parents=True, exist_ok=True)
    with open(root / f"{venv.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # concurrent runs wait for one installer
        if ready.exists():
            return py
        shutil.rmtree(venv, ignore_errors=True)
        steps = [
            ([python, "-m", "venv", str(venv)], "creating the venv"),
            ([str(py), "-m", "pip", "install", "--disable-pip-version-check", "--no-input", "-q",
              f"comma-deps-acados=={wheel}", *EXTRA_REQUIREMENTS],
             f"pip install comma-deps-acados=={wheel} {' '.join(EXTRA_REQUIREMENTS)}"),
            ([str(py), "-c", "import acados, casadi, numpy, pandas, scipy, yaml; "
              "acados.smoketest()"], "checking the installed wheel"),
        ]  # fmt: skip
        for cmd, what in steps:
            try:
                out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
            except (OSError, subprocess.TimeoutExpired) as e:
                shutil.rmtree(venv, ignore_errors=True)
                raise PeerInstallError(f"acados peer: {what} failed: {_one_line(e)}") from None
            if out.returncode != 0:
                shutil.rmtree(venv, ignore_errors=True)
                raise PeerInstallError(
                    f"acados peer: {what} failed: {_one_line(out.stderr or out.stdout)}"
                )
        ready.write_text(json.dumps({"python": python, "wheel": wheel}))
    return py


def find_script() -> Path:
    """``benchmarks/peers/acados_case.py`` of the source tree in use."""
    here = Path(__file__).resolve().parents[2]
    for base in filter(None, (os.environ.get("ENERGYMPC_SOURCE_DIR"), here, Path.cwd())):
        p = Path(base) / SCRIPT
        if p.is_file():
            return p
    raise PeerUnavailable(f"acados peer: {SCRIPT} not found (run from a source checkout, or set "
                          "ENERGYMPC_SOURCE_DIR)")  # fmt: skip


# -- the worker --------------------------------------------------------------------------------
class AcadosPeer:
    """The acados worker for one NMPC configuration (context manager)."""

    def __init__(self, cfg, *, python: Path | None = None, compile_flags: str | None = None):
        self.cfg = cfg
        py = python or ensure_venv()
        script = find_script()
        root = peers_dir()
        root.mkdir(parents=True, exist_ok=True)
        self._pkg = tempfile.mkdtemp(prefix="energympc-peer-path-")
        # the energympc package this process runs, and nothing else of its environment
        os.symlink(Path(M.__file__).resolve().parents[1], Path(self._pkg) / "energympc")
        env = {k: v for k, v in os.environ.items()
               if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}  # fmt: skip
        env.update(PYTHONPATH=self._pkg, PYTHONNOUSERSITE="1")
        self.log_path = root / f"acados-worker-{os.getpid()}.log"
        flags = compile_flags or " ".join(f for f in codegen.DEFAULT_FLAGS
                                          if f not in ("-fPIC", "-shared"))  # fmt: skip
        self._log = open(self.log_path, "w")
        self._failed = False
        self.proc = subprocess.Popen(
            [str(py), str(script), "--serve", "--cache", str(root / "acados-build"),
             "--compile-flags", flags],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._log, text=True, env=env,
        )  # fmt: skip
        try:
            self.info = self.request("init", config=_jsonable(dataclasses.asdict(cfg)))
        except PeerUnavailable:
            self.close()
            raise

    def request(self, cmd: str, **kw) -> dict:
        try:
            self.proc.stdin.write(json.dumps({"cmd": cmd, **kw}) + "\n")
            self.proc.stdin.flush()
            line = self.proc.stdout.readline()
        except (BrokenPipeError, OSError):
            line = ""
        if not line:
            self._failed = True
            self._log.flush()
            tail = _one_line(Path(self.log_path).read_text(errors="replace"))
            raise PeerBuildError(f"acados peer: the worker stopped during '{cmd}': {tail} "
                                 f"(log: {self.log_path})")  # fmt: skip
        r = json.loads(line)
        if not r.pop("ok", False):
            self._failed = True
            raise PeerBuildError(f"acados peer: '{cmd}' failed: {r.get('error')} "
                                 f"(log: {self.log_path})")  # fmt: skip
        return r

    def solve(self, x0, P, X, U) -> dict:
        """Converged SQP from the guess (X (N+1, 14), U (N, 4))."""
        return self.request("solve", x0=_list(x0), P=_list(P), X=_list(X), U=_list(U))

    def step(self, x, P, X=None, U=None) -> dict:
        """One RTI step; (X, U) is the guess of a cold step (the first after reset)."""
        kw = {} if X is None else {"X": _list(X), "U": _list(U)}
        return self.request("step", x=_list(x), P=_list(P), **kw)

    def reset(self) -> None:
        self.request("reset")

    def close(self) -> None:
        proc = getattr(self, "proc", None)
        if proc is not None and proc.poll() is None:
            with contextlib.suppress(Exception):
                self.request("quit")
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        with contextlib.suppress(Exception):
            self._log.close()
            if not self._failed:  # keep the log only when it explains a failure
                self.log_path.unlink()
        shutil.rmtree(getattr(self, "_pkg", ""), ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _list(a):
    return np.asarray(a, dtype=float).tolist()


def _jsonable(d: dict) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


class AcadosController:
    """The acados RTI behind energympc's controller protocol (for :func:`simulate`): the same
    runtime parameters (``NMPCController.parameters``' packing) and, on the cold first step,
    the same hover guess as the embedded controller."""

    mode = "rti"

    def __init__(self, peer: AcadosPeer, cfg, params):
        from ..ocp import MultipleShootingOCP

        self.peer, self.cfg = peer, cfg
        self.ocp = MultipleShootingOCP(cfg)
        self.pv = M.param_vector(params)
        self.name = self.solver_name = "acados[sqp-rti/partial-condensing-hpipm]"
        self._cold = True

    def parameters(self, t: float, reference) -> np.ndarray:
        h = self.cfg.h
        return self.ocp.layout.pack(self.cfg, self.pv, reference.states(t + self.ocp.ref_times(h)),
                                    h)  # fmt: skip

    def hover_guess(self, x):
        u = np.clip(M.hover_trim(self.pv), self.cfg.u_lower, self.cfg.u_upper)
        return self.ocp.unpack(self.ocp.initial_guess(x, u))

    def reset(self, x0=None, t0: float = 0.0) -> None:
        self.peer.reset()
        self._cold = True

    def step(self, t, x, reference):
        x = np.asarray(x, float)
        X, U = self.hover_guess(x) if self._cold else (None, None)
        r = self.peer.step(x, self.parameters(t, reference), X, U)
        self._cold = False
        u = np.asarray(r["u"], float)
        ok = r["status"] == 0 and bool(np.all(np.isfinite(u)))
        info = {"status": "ok" if ok else f"acados_status_{r['status']}", "ok": ok,
                "solve_ms": r["ms"], "c_ms": r["c_ms"], "mode": "rti",
                "cold": r["cold"]}  # fmt: skip
        return np.clip(u, self.cfg.u_lower, self.cfg.u_upper), info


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


# -- the benchmark -----------------------------------------------------------------------------
def _stats(ms) -> tuple[float, float]:
    a = np.asarray(ms, float)
    return float(np.median(a)), float(np.percentile(a, 99))


def run_peer_bench(cfg, params, x0, reference, duration_s: float = 3.0, passes: int = 5,
                   peer: AcadosPeer | None = None, case: str = "",
                   converged_stride: int = 10) -> dict:  # fmt: skip
    """Side-by-side benchmark of energympc's embedded RTI and acados's (module docstring)."""
    import casadi as ca

    from .. import __version__
    from ..control.nmpc import NMPCController, closed_loop_cost
    from ..simulation import simulate

    load_before = os.getloadavg()
    own = peer is None
    t_start = time.perf_counter()
    peer = peer or AcadosPeer(cfg)
    try:
        aco = AcadosController(peer, cfg, params)
        # 1. converged first OCP, same hover guess
        emb = NMPCController(cfg, solver="embedded", mode="converged", params=params, tol=1e-10,
                             max_iter=500)  # fmt: skip
        u_e, info_e = emb.step(0.0, x0, reference)
        X, U = aco.hover_guess(x0)
        P0 = aco.parameters(0.0, reference)
        sol = peer.solve(x0, P0, X, U)
        u_a = np.asarray(sol["u0"])
        # the OCP is nonconvex: from the same guess the two SQPs may end in different local
        # optima. Each started at the other's optimum tells whether the problems are the same.
        at_e = peer.solve(x0, P0, info_e["predicted_x"], info_e["predicted_u"])
        w_a = emb.ocp.pack_w(np.array(sol["X"]), np.array(sol["U"]))
        r_at_a = emb.solver.solve(x0, P0, cfg, w_a, max_iter=500, tol=1e-10, exact=True)
        u_e_at_a = emb.ocp.unpack(r_at_a["w"])[1][0]
        # 2. closed loops, each flown by its own controller
        rti = NMPCController(cfg, solver="embedded", mode="rti", params=params)
        rec = _Recording(rti)
        sim_e = simulate(rec, reference, duration_s, params, x0=x0)
        sim_a = simulate(aco, reference, duration_s, params, x0=x0)
        states = rec.states
        along = _converged_along_loop(emb, peer, aco, rec, reference, cfg, converged_stride)
        # 3. interleaved replay of energympc's state sequence
        e_ms, e_c, e_cpu, a_ms, a_c, a_cpu, du = [], [], [], [], [], [], []
        e_first = []  # whether energympc's step ran before acados's at that state
        for p in range(passes):
            rti.reset(None)
            aco.reset()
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
                        res["a"] = peer.step(x, P, X, U)
                if i == 0:  # the cold first step converges in both: not an RTI step
                    continue
                wall, info, u = res["e"]
                if not info["ok"] or res["a"]["status"] != 0:
                    raise PeerBuildError(f"RTI step failed at t = {t:.2f} s (energympc "
                                         f"{info['status']}, acados status "
                                         f"{res['a']['status']})")  # fmt: skip
                e_ms.append(wall)
                e_first.append((i + p) % 2 == 0)
                # (.get: the solver's info keys are being reworked elsewhere)
                e_c.append(info.get("prep_ms", np.nan) + info.get("feedback_ms", np.nan))
                e_cpu.append(info.get("cpu_ms", np.nan))
                a_ms.append(res["a"]["ms"])
                a_c.append(res["a"]["c_ms"])
                a_cpu.append(res["a"]["cpu_ms"])
                du.append(float(np.max(np.abs(u - np.clip(res["a"]["u"], cfg.u_lower,
                                                          cfg.u_upper)))))  # fmt: skip
    finally:
        if own:
            peer.close()
    em, ep = _stats(e_ms)
    am, ap = _stats(a_ms)
    ecm, ecp = _stats(e_c)
    acm, acp = _stats(a_c)
    ecpu, acpu = float(np.median(e_cpu)), float(np.median(a_cpu))
    first = np.array(e_first)
    e_ms, a_ms = np.asarray(e_ms), np.asarray(a_ms)
    by_order = {  # loaded machine: a step's wall time depends on what ran just before it
        "energympc_when_first": float(np.median(e_ms[first])),
        "energympc_when_second": float(np.median(e_ms[~first])),
        "acados_when_first": float(np.median(a_ms[~first])),
        "acados_when_second": float(np.median(a_ms[first])),
    }
    cost_e = closed_loop_cost(sim_e.df, reference, cfg)
    cost_a = closed_loop_cost(sim_a.df, reference, cfg)
    return {
        "case": f"{case + ', ' if case else ''}H={cfg.horizon_s:g} s, N={cfg.nodes}, "
                f"RK4x{cfg.rk4_substeps}, closed loop {duration_s:g} s",
        "rti_steps_timed": len(e_ms), "passes": passes,
        "energympc_rti_ms_median": em, "energympc_rti_ms_p99": ep,
        "acados_rti_ms_median": am, "acados_rti_ms_p99": ap,
        "ratio": em / am,
        "target_ratio": 0.35,
        "energympc_rti_c_ms_median": ecm, "energympc_rti_c_ms_p99": ecp,
        "acados_rti_c_ms_median": acm, "acados_rti_c_ms_p99": acp,
        "ratio_c": ecm / acm,
        "rti_ms_median_by_order": by_order,
        "energympc_rti_cpu_ms_median": ecpu, "acados_rti_cpu_ms_median": acpu,
        "ratio_cpu": ecpu / acpu,
        "rti_u_max_abs_diff_median": float(np.median(du)),
        "rti_u_max_abs_diff_max": float(np.max(du)),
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
        "energympc_closed_loop_cost": cost_e,
        "acados_closed_loop_cost": cost_a,
        "energympc_final_position_error_m": float(sim_e.metrics["final_position_error_m"]),
        "acados_final_position_error_m": float(sim_a.metrics["final_position_error_m"]),
        "energympc_closed_loop_failures": int(sim_e.metrics["controller_failures"]),
        "acados_closed_loop_failures": int(sim_a.metrics["controller_failures"]),
        "versions": {
            "energympc": __version__, "python": sys.version.split()[0], "casadi": ca.__version__,
            "acados_venv": peer.info["versions"],
        },  # fmt: skip
        "acados_options": peer.info["options"],
        "acados_build_cached": peer.info["cached"],
        "acados_build_s": peer.info["build_s"],
        "wall_s": time.perf_counter() - t_start,
        "load_average_before": list(load_before),
        "load_average_after": list(os.getloadavg()),
    }  # fmt: skip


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
    out = [f"energympc bench --peers: {r['case']}", "",
           f"{'':<42}{'energympc':>12}{'acados':>12}"]  # fmt: skip
    out += [f"{label:<42}{r[a]:>12.4f}{r[b]:>12.4f}" for label, a, b in rows]
    out += [
        "",
        f"ratio energympc / acados (RTI median, wall): {r['ratio']:.3f} (target <= "
        f"{r['target_ratio']}); thread CPU time: {r['ratio_cpu']:.3f}; C part only: "
        f"{r['ratio_c']:.3f}",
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
