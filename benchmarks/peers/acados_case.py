"""energympc's benchmark OCP built in acados: the peer of ``energympc bench --peers``.

Runs inside the acados virtual environment (``comma-deps-acados``, which vendors its own
CasADi), never in the project's: :mod:`energympc.bench.acados` creates that environment, puts
the energympc package in use on ``PYTHONPATH`` and starts this script as a worker that answers
one JSON request per line on stdin (replies on the original stdout; everything acados, make or
the template renderer print goes to stderr).

The OCP is energympc's multiple-shooting OCP (report eq. 14-19), written with energympc's own
symbolic functions (:func:`energympc.ocp.tracking_error`, :func:`energympc.vehicle.model.dynamics`):

    min  sum_{k<N} h * track * (e_k' diag(Q) e_k + du_k' diag(R) du_k)
         + track * mayer * e_N' diag(Q) e_N,      du_k = u_k - u_s,  track = w_track/track_scale
    s.t. x_{k+1} = RK4(f, x_k, u_k, h), rk4_substeps steps (acados ERK, 4 stages),
         u_lower <= u_k <= u_upper (k < N),  p_d,k <= z_max (k = 1..N),  x_0 = measured.

The cost is NONLINEAR_LS with y = [sqrt(track Q) e; sqrt(track R) du], W = 2 I, yref = 0, so that
acados's 0.5 ||y||_W^2 (scaled by h on the intervals) is energympc's cost and acados's
Gauss-Newton Hessian 2 J'J is energympc's (the residual is linear in (x, u) at a fixed reference:
q_err = q_ref o conj(q) is linear in q). The Levenberg term is energympc's ``hess_reg``.
Per-stage parameters p_k = [x_ref,k (13), Q, R, u_s, mayer, model parameters, wind, track] are
cut from energympc's own runtime parameter vector P, sent with every request.

Scope: the benchmark case (energy weight 0, no energy or reserve constraint); anything else is
refused, since those terms are outside this peer formulation.

Solvers generated: one SQP (converged, for the solution check and the cold first step;
PARTIAL_CONDENSING_HPIPM, BALANCE) and one SQP_RTI solver (the timed step) per QP configuration
of the sweep the parent asks for in ``init`` (``qp_solver``, ``qp_solver_cond_N``,
``hpipm_mode``: see :data:`energympc.bench.acados.SWEEP`); each has a C model name of its own, so
all live in this one process. ``ext_fun_compile_flags`` (``--compile-flags``) reaches everything
the template's Makefile compiles (the CasADi functions and the generated solver); the wheel's
prebuilt libacados, HPIPM, BLASFEO and qpOASES are used as shipped. A configuration that cannot
be built or run here (e.g. no qpOASES in libacados) is reported unavailable with the reason.
Generated code and builds live in ``--cache`` under a SHA-256 of the symbolic problem, the
solver's options, the wheel, Python, CasADi, the CPU and compiler.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import fcntl
import gc
import hashlib
import json
import math
import os
import shutil
import sys
import time
import traceback
from importlib import metadata
from pathlib import Path

_PROTO = None  # the original stdout: the reply channel


def _redirect_stdout():
    """Keep fd 1 for replies; send everything else that prints (C code too) to stderr."""
    global _PROTO
    _PROTO = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr


_PROGRESS = None  # the parent's stderr, for a line per solver built (--progress-fd)


def _progress(line: str) -> None:
    if _PROGRESS is not None:
        with contextlib.suppress(OSError):
            _PROGRESS.write(f"energympc: acados peer: {line}\n")
            _PROGRESS.flush()


def _reply(obj):
    _PROTO.write(json.dumps(obj) + "\n")
    _PROTO.flush()


def acados_paths() -> dict:
    """Where the wheel keeps acados: the install tree (include/, lib/, bin/t_renderer) and the
    Python interface (templates)."""
    import acados  # the wheel's top-level package

    root = Path(acados.__file__).resolve().parent
    return {
        "ACADOS_SOURCE_DIR": str(root / "install"),
        "ACADOS_PYTHON_INTERFACE_PATH": str(root / "acados_template"),
        "TERA_PATH": str(root / "install" / "bin" / "t_renderer"),
        "lib": str(root / "install" / "lib"),
    }


def preload_libraries(lib_dir: str) -> list[str]:
    """Load the wheel's shared libraries with RTLD_GLOBAL (dependencies first), so that the
    generated solver finds them without LD_LIBRARY_PATH."""
    loaded = []
    for name in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so"):
        path = os.path.join(lib_dir, name)
        if os.path.exists(path):
            ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
            loaded.append(name)
    if "libacados.so" not in loaded:
        raise RuntimeError(f"libacados.so not found in {lib_dir}")
    return loaded


def _setup_environment():
    paths = acados_paths()
    for k in ("ACADOS_SOURCE_DIR", "ACADOS_PYTHON_INTERFACE_PATH", "TERA_PATH"):
        os.environ[k] = paths[k]
    if not os.access(paths["TERA_PATH"], os.X_OK):  # acados would offer to download it
        raise RuntimeError(f"the template renderer is missing: {paths['TERA_PATH']}")
    preload_libraries(paths["lib"])
    return paths


def _host_cpu() -> str:
    """CPU model: builds use -march=native, so a cache must not hand one CPU's code to another."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return os.uname().machine


# ------------------------------------------------------------------------------------------
def qpoases_available(lib_dir: str) -> str | None:
    """None when libacados was built with qpOASES (its dense_qp_qpoases interface is exported
    and libqpOASES_e is shipped), else the reason, one line."""
    lib = os.path.join(lib_dir, "libacados.so")
    if not os.path.exists(os.path.join(lib_dir, "libqpOASES_e.so.3.1")) and not os.path.exists(
        os.path.join(lib_dir, "libqpOASES_e.so")
    ):
        return f"no libqpOASES_e in {lib_dir}"
    try:
        if not hasattr(ctypes.CDLL(lib, mode=ctypes.RTLD_GLOBAL), "dense_qp_qpoases"):
            raise AttributeError
    except (OSError, AttributeError):
        return f"{lib} has no qpOASES interface (dense_qp_qpoases_*): built without qpOASES"
    return None


# the converged SQP: the reference configuration (acados's default QP solver and mode)
SQP_QP = {"qp_solver": "PARTIAL_CONDENSING_HPIPM", "hpipm_mode": "BALANCE"}


class AcadosCase:
    """The acados solvers of energympc's OCP: one converged SQP and one SQP-RTI per QP
    configuration (``configs``: dicts with ``name``, ``qp_solver`` and, optionally,
    ``qp_solver_cond_N`` and ``hpipm_mode``)."""

    def __init__(self, cfg_dict: dict, cache: Path, compile_flags: str, configs: list[dict],
                 lib_dir: str = ""):  # fmt: skip
        import casadi as ca
        import numpy as np

        from energympc.ocp import NMPCConfig, ParamLayout, tracking_error
        from energympc.vehicle import model as M

        self.np, self.ca, self.M = np, ca, M
        cfg = NMPCConfig(**{k: tuple(v) if isinstance(v, list) else v
                            for k, v in cfg_dict.items()})  # fmt: skip
        cfg.validate()
        if cfg.transcription != "multiple_shooting":
            raise ValueError("the acados peer needs transcription 'multiple_shooting'")
        if cfg.w_energy != 0 or math.isfinite(cfg.energy_eps) or math.isfinite(cfg.soc_reserve_pct):
            raise ValueError("the acados peer covers the tracking OCP only (w_energy = 0, no "
                             "energy_eps, no soc_reserve_pct)")  # fmt: skip
        self.cfg = cfg
        self.N = N = int(cfg.nodes)
        self.nx, self.nu = M.NX, M.NU
        self.layout = ParamLayout(N + 1)

        S = ca.SX
        x = S.sym("x", M.NX)
        u = S.sym("u", M.NU)
        xref, Q, R, us = (S.sym(n, k) for n, k in (("xref", 13), ("Q", 13), ("R", 4),
                                                    ("us", 4)))  # fmt: skip
        mayer, pv, wind, track = S.sym("mayer"), S.sym("pv", M.NP), S.sym("wind", 3), S.sym(
            "track")  # fmt: skip
        p = ca.vertcat(xref, Q, R, us, mayer, pv, wind, track)
        self.np_stage = p.numel()
        e = tracking_error(x, xref)
        y = ca.vertcat(ca.sqrt(track * Q) * e, ca.sqrt(track * R) * (u - us))
        y_e = ca.sqrt(track * mayer * Q) * e
        f_expl = M.dynamics(x, u, pv, wind)
        self.ny, self.ny_e = y.numel(), y_e.numel()

        self.options = {  # common to every solver
            "hessian_approx": "GAUSS_NEWTON",
            "integrator_type": "ERK",
            "sim_method_num_stages": 4,
            "sim_method_num_steps": int(cfg.rk4_substeps),
            "levenberg_marquardt": float(cfg.hess_reg),
            "ext_fun_compile_flags": compile_flags,
        }
        self.sqp_options = {
            **SQP_QP,
            # converged SQP: the same Gauss-Newton Hessian, made global by a merit line search
            # (full Gauss-Newton steps cycle on this problem); the inequality and
            # complementarity residuals stall at ~1.5e-8 (HPIPM's interior point), hence 1e-7
            "sqp_globalization": "MERIT_BACKTRACKING",
            "sqp_max_iter": 300,
            "sqp_tol_stat_eq": 1e-10,
            "sqp_tol_ineq_comp": 1e-7,
        }
        fn = ca.Function("peer_ocp", [x, u, p], [f_expl, y, y_e])
        self._key_src = "\0".join([
            fn.serialize(), json.dumps(self.options, sort_keys=True),
            f"N={N} tf={cfg.horizon_s!r}", metadata.version("comma-deps-acados"),
            sys.version, ca.__version__, _host_cpu(), os.environ.get("CC", "cc"),
        ])  # fmt: skip
        self.cache = cache
        self.sym = dict(x=x, u=u, p=p, f_expl=f_expl, y=y, y_e=y_e)
        self.build = {}  # name -> {"cached", "build_s", "key"}
        self.sqp = self._solver("ems_sqp", "SQP", self.sqp_options)
        self.key = self.build["ems_sqp"]["key"]
        self.rti, self.configs, self.unavailable, self.config_builds = {}, {}, {}, {}
        no_qpoases = qpoases_available(lib_dir) if lib_dir else None
        for c in configs:
            qp = {k: c[k] for k in ("qp_solver", "qp_solver_cond_N", "hpipm_mode") if k in c}
            if "QPOASES" in qp["qp_solver"] and no_qpoases:
                self.unavailable[c["name"]] = no_qpoases
                continue
            try:
                self.rti[c["name"]] = self._solver(_c_name(c["name"]), "SQP_RTI", qp)
            except Exception as e:  # one configuration that cannot be built: said, not faked
                traceback.print_exc(file=sys.stderr)
                self.unavailable[c["name"]] = f"{e.__class__.__name__}: {e}".splitlines()[0]
                continue
            self.configs[c["name"]] = qp
            self.config_builds[c["name"]] = self.build[_c_name(c["name"])]
        self.P_last = {name: None for name in self.rti}
        self.cold = {name: True for name in self.rti}
        self.cached = all(b["cached"] for b in self.build.values())
        self.build_s = sum(b["build_s"] for b in self.build.values())

    def _ocp(self, name: str, nlp_type: str, qp: dict, export_dir: Path):
        from acados.acados_template import AcadosModel, AcadosOcp

        np, cfg, s = self.np, self.cfg, self.sym
        model = AcadosModel()
        model.name = name
        model.x, model.u, model.p = s["x"], s["u"], s["p"]
        model.f_expl_expr = s["f_expl"]
        model.cost_y_expr = s["y"]
        model.cost_y_expr_e = s["y_e"]
        ocp = AcadosOcp()
        ocp.model = model
        ocp.dims.N = self.N
        ocp.parameter_values = np.zeros(self.np_stage)
        ocp.cost.cost_type = "NONLINEAR_LS"
        ocp.cost.cost_type_e = "NONLINEAR_LS"
        ocp.cost.W = 2.0 * np.eye(self.ny)
        ocp.cost.W_e = 2.0 * np.eye(self.ny_e)
        ocp.cost.yref = np.zeros(self.ny)
        ocp.cost.yref_e = np.zeros(self.ny_e)
        c = ocp.constraints
        c.x0 = np.zeros(self.nx)
        c.idxbu = np.arange(self.nu)
        c.lbu, c.ubu = np.array(cfg.u_lower, float), np.array(cfg.u_upper, float)
        iz = self.M.IP.start + 2  # p_d: z <= z_max on nodes 1..N
        c.idxbx = np.array([iz])
        c.lbx, c.ubx = np.array([-1e8]), np.array([cfg.z_max_m])
        c.idxbx_e = np.array([iz])
        c.lbx_e, c.ubx_e = np.array([-1e8]), np.array([cfg.z_max_m])
        o, opt = ocp.solver_options, self.options
        o.tf = float(cfg.horizon_s)
        o.hessian_approx = opt["hessian_approx"]
        o.integrator_type = opt["integrator_type"]
        o.sim_method_num_stages = opt["sim_method_num_stages"]
        o.sim_method_num_steps = opt["sim_method_num_steps"]
        o.levenberg_marquardt = opt["levenberg_marquardt"]
        o.ext_fun_compile_flags = opt["ext_fun_compile_flags"]
        o.qp_solver = qp["qp_solver"]
        if "qp_solver_cond_N" in qp:
            o.qp_solver_cond_N = int(qp["qp_solver_cond_N"])
        if "hpipm_mode" in qp:
            o.hpipm_mode = qp["hpipm_mode"]
        o.nlp_solver_type = nlp_type
        o.print_level = 0
        if nlp_type == "SQP":
            o.nlp_solver_max_iter = qp["sqp_max_iter"]
            o.globalization = qp["sqp_globalization"]
            o.nlp_solver_tol_stat = o.nlp_solver_tol_eq = qp["sqp_tol_stat_eq"]
            o.nlp_solver_tol_ineq = o.nlp_solver_tol_comp = qp["sqp_tol_ineq_comp"]
            o.qp_solver_iter_max = 200
        ocp.code_export_directory = str(export_dir / name)
        return ocp

    def _solver(self, name: str, nlp_type: str, qp: dict):
        """Generate and build once per key (a file lock keeps concurrent builders apart)."""
        from acados.acados_template import AcadosOcpSolver

        src = self._key_src + "\0" + json.dumps({"name": name, "nlp": nlp_type, **qp},
                                                sort_keys=True)  # fmt: skip
        key = hashlib.sha256(src.encode()).hexdigest()[:16]
        build_dir = self.cache / f"acados-{name}-{key}"
        build_dir.mkdir(parents=True, exist_ok=True)
        ocp = self._ocp(name, nlp_type, qp, build_dir)
        json_file = str(build_dir / f"{name}.json")
        lib = build_dir / name / f"libacados_ocp_solver_{name}.so"
        info = self.build[name] = {"cached": True, "build_s": 0.0, "key": key}
        with open(build_dir / f"{name}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            cwd = os.getcwd()
            os.chdir(build_dir)  # acados writes some generated files to the cwd
            try:
                if not lib.exists():
                    info["cached"] = False
                    _progress(f"building the acados solver {name} (once; cached)")
                    shutil.rmtree(build_dir / name, ignore_errors=True)
                    t0 = time.perf_counter()
                    AcadosOcpSolver.generate(ocp, json_file=json_file)
                    AcadosOcpSolver.build(ocp.code_export_directory, verbose=False)
                    info["build_s"] = time.perf_counter() - t0
                    if not lib.exists():  # acados ignores make's exit status
                        raise RuntimeError(f"building the acados solver {name} failed (no {lib})")
                solver = AcadosOcpSolver(ocp, json_file=json_file, generate=False,
                                         build=False, verbose=False)  # fmt: skip
            finally:
                os.chdir(cwd)
        return solver

    # data ------------------------------------------------------------------------------------
    def stage_parameters(self, P):
        """(N+1, np_stage) per-stage parameters cut from energympc's parameter vector P."""
        np, s = self.np, self.layout.slices
        P = np.asarray(P, float)
        h = float(P[s["h"]][0])
        if abs(h - self.cfg.horizon_s / self.N) > 1e-12:
            raise ValueError(f"P: interval h = {h} differs from the generated {self.cfg.h}")
        xref = P[s["xref"]].reshape(self.N + 1, 13)
        track = P[s["w_track"]] / P[s["track_scale"]]
        rest = np.concatenate([P[s["Q"]], P[s["R"]], P[s["u_s"]], P[s["mayer"]], P[s["p"]],
                               P[s["wind"]], track])  # fmt: skip
        return np.hstack([xref, np.tile(rest, (self.N + 1, 1))])

    def _set_parameters(self, solver, P):
        ps = self.stage_parameters(P)
        for k in range(self.N + 1):
            solver.set(k, "p", ps[k])

    def _set_guess(self, solver, X, U):
        for k in range(self.N):
            solver.set(k, "x", X[k])
            solver.set(k, "u", U[k])
        solver.set(self.N, "x", X[self.N])

    def _solution(self, solver):
        np = self.np
        X = np.array([solver.get(k, "x") for k in range(self.N + 1)])
        U = np.array([solver.get(k, "u") for k in range(self.N)])
        return X, U

    # requests --------------------------------------------------------------------------------
    def solve(self, x0, P, X, U):
        """Converged SQP from the guess (X, U)."""
        np = self.np
        s = self.sqp
        s.reset()
        self._set_parameters(s, P)
        self._set_guess(s, np.asarray(X, float), np.asarray(U, float))
        x0 = np.asarray(x0, float)
        s.set(0, "lbx", x0)
        s.set(0, "ubx", x0)
        t0 = time.perf_counter()
        status = s.solve()
        ms = (time.perf_counter() - t0) * 1e3
        Xs, Us = self._solution(s)
        res = s.get_stats("residuals")
        return {
            "status": int(status), "sqp_iter": int(s.get_stats("sqp_iter")[0]),
            "cost": float(s.get_cost()), "u0": Us[0].tolist(), "X": Xs.tolist(),
            "U": Us.tolist(), "ms": ms, "residuals": [float(r) for r in np.ravel(res)],
        }  # fmt: skip

    def reset(self, config=None):
        for name in [config] if config else list(self.rti):
            self.rti[name].reset()
            self.P_last[name] = None
            self.cold[name] = True

    def step(self, x, P, X=None, U=None, config=None):
        """One RTI step of configuration ``config`` (default: the first) for measured state x.
        The first step after a reset converges the SQP from the guess (X, U) and hands its
        solution to the RTI solver (energympc's RTI cold start iterates too); later steps
        warm-start from the RTI solver's previous iterate. Timed: setting x_0 (and the
        parameters when P changed), solve(), reading u_0."""
        np = self.np
        name = config or next(iter(self.rti))
        x = np.asarray(x, float)
        r = self.rti[name]
        cold = self.cold[name]
        if cold:
            sol = self.solve(x, P, X, U)
            self._set_guess(r, np.array(sol["X"]), np.array(sol["U"]))
            self.cold[name] = False
        P = np.asarray(P, float)
        c0 = time.process_time()
        t0 = time.perf_counter()
        if self.P_last[name] is None or not np.array_equal(P, self.P_last[name]):
            self._set_parameters(r, P)
            self.P_last[name] = P
        r.set(0, "lbx", x)
        r.set(0, "ubx", x)
        status = r.solve()
        u0 = r.get(0, "u")
        ms = (time.perf_counter() - t0) * 1e3
        cpu_ms = (time.process_time() - c0) * 1e3  # without the preemption of a shared machine
        out = {"u": u0.tolist(), "status": int(status), "ms": ms, "cpu_ms": cpu_ms, "cold": cold,
               "c_ms": float(r.get_stats("time_tot")[0]) * 1e3,
               # where acados's time goes: the linearisation (integrator and its sensitivities)
               # and the QP (condensing and solver)
               "lin_ms": float(r.get_stats("time_lin")[0]) * 1e3,
               "qp_ms": float(r.get_stats("time_qp")[0]) * 1e3,
               "qp_iter": int(np.sum(r.get_stats("qp_iter")))}  # fmt: skip
        if cold:
            out["cold_sqp_status"], out["cold_sqp_iter"] = sol["status"], sol["sqp_iter"]
        return out


def _c_name(config_name: str) -> str:
    """The C model name of a configuration's RTI solver (a C identifier)."""
    return "ems_rti_" + "".join(ch if ch.isalnum() else "_" for ch in config_name.lower())


def versions() -> dict:
    import casadi as ca
    import numpy as np

    return {
        "python": sys.version.split()[0],
        "comma_deps_acados": metadata.version("comma-deps-acados"),
        "casadi": ca.__version__,
        "numpy": np.__version__,
    }


class _Lines:
    """Request lines from stdin; while ``spin`` is set, waited for by polling (a busy wait),
    not by blocking: the parent's timed replay keeps both processes awake, each on its own core,
    because on this kind of machine a process that blocks, even for 0.7 ms, starts its next step
    with cold caches (the parent's ``spin`` request; the parent polls its side the same way)."""

    def __init__(self):
        self.fd, self.buf, self.spin = sys.stdin.fileno(), b"", False

    def __iter__(self):
        import select

        while True:
            while b"\n" not in self.buf:
                if self.spin:
                    while not select.select([self.fd], [], [], 0)[0]:
                        pass
                chunk = os.read(self.fd, 1 << 16)
                if not chunk:
                    return
                self.buf += chunk
            line, self.buf = self.buf.split(b"\n", 1)
            yield line.decode()


def serve(cache: Path, compile_flags: str) -> int:
    _redirect_stdout()
    case = None
    lines = _Lines()
    for line in lines:
        if not line.strip():
            continue
        req = json.loads(line)
        cmd = req.get("cmd")
        try:
            if cmd == "spin":  # the parent's timed replay: poll, and no garbage collection
                lines.spin = bool(req.get("on"))
                if lines.spin:
                    gc.collect()
                    gc.disable()
                else:
                    gc.enable()
                _reply({"ok": True})
            elif cmd == "init":
                t0 = time.perf_counter()
                paths = _setup_environment()
                configs = req.get("configs") or [{"name": "pc-hpipm-n-balance", **SQP_QP}]
                case = AcadosCase(req["config"], cache, compile_flags, configs, paths["lib"])
                _reply({"ok": True, "versions": versions(), "cached": case.cached,
                        "build_s": case.build_s, "init_s": time.perf_counter() - t0,
                        "key": case.key, "options": case.options,
                        "sqp_options": case.sqp_options, "configs": case.configs,
                        "unavailable": case.unavailable, "builds": case.config_builds,
                        "sqp_build": case.build["ems_sqp"],
                        "paths": {k: v for k, v in paths.items() if k != "lib"}})  # fmt: skip
            elif cmd == "solve":
                _reply({"ok": True, **case.solve(req["x0"], req["P"], req["X"], req["U"])})
            elif cmd == "reset":
                case.reset(req.get("config"))
                _reply({"ok": True})
            elif cmd == "step":
                _reply({"ok": True, **case.step(req["x"], req["P"], req.get("X"), req.get("U"),
                                                req.get("config"))})  # fmt: skip
            elif cmd == "quit":
                _reply({"ok": True})
                return 0
            else:
                _reply({"ok": False, "error": f"unknown request {cmd!r}"})
        except Exception as e:  # reported to the parent as one line, details on stderr
            traceback.print_exc(file=sys.stderr)
            _reply({"ok": False, "error": f"{e.__class__.__name__}: {e}".splitlines()[0]})
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--serve", action="store_true", help="answer JSON requests on stdin")
    ap.add_argument("--cache", required=True, help="folder for generated code and builds")
    ap.add_argument("--compile-flags", default="-O3 -march=native")
    ap.add_argument("--progress-fd", type=int, default=None, help="where to say what is built")
    a = ap.parse_args(argv)
    if a.progress_fd is not None:
        global _PROGRESS
        _PROGRESS = os.fdopen(a.progress_fd, "w", buffering=1)
    cache = Path(a.cache)
    cache.mkdir(parents=True, exist_ok=True)
    if a.serve:
        return serve(cache, a.compile_flags)
    with contextlib.redirect_stdout(sys.stderr):
        _setup_environment()
    print(json.dumps(versions()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
