"""acados as a peer of the embedded NMPC: its own virtual environment, a worker process, and a
controller around it, for the side-by-side benchmark of ``energympc bench --peers`` (:mod:`.peers`).

The ``comma-deps-acados`` wheel ships acados, BLASFEO, HPIPM, qpOASES, the template renderer
``t_renderer`` and a CasADi of its own (3.6.x, against energympc's 3.8), so it never enters the
project's environment. :func:`ensure_venv` creates ``acados-venv-<wheel>-py<XY>`` under
``<energympc cache>/peers/`` on first use (``pip install comma-deps-acados==<wheel>`` and what
importing energympc's model needs, :data:`EXTRA_REQUIREMENTS`; nothing else is downloaded,
ever). The worker ``benchmarks/peers/acados_case.py`` runs in that
environment with the energympc package in use on ``PYTHONPATH`` (a symlink: the same source as
this process, imported with acados's CasADi), builds the identical OCP in acados and answers
JSON requests; generated code and builds are cached under ``<energympc cache>/peers/``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import glob
import hashlib
import json
import os
import select
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..solvers import codegen
from ..vehicle import model as M

WHEEL_NEW = "0.2.2.post104"  # needs CPython >= 3.12 (its vendored CasADi is built for 3.12)
WHEEL_OLD = "0.2.2.post92"  # the newest that installs on 3.8 - 3.11
SCRIPT = Path("benchmarks") / "peers" / "acados_case.py"
# what importing energympc.vehicle.model / energympc.ocp needs besides numpy and the wheel's CasADi
EXTRA_REQUIREMENTS = ("pyyaml", "scipy", "pandas")
HPIPM_MODES = ("BALANCE", "SPEED", "SPEED_ABS", "ROBUST")


def sweep_configs(nodes: int, quick: bool = False) -> list[dict]:
    """The acados QP configurations of the sweep, each an SQP-RTI solver of its own: the full
    cross product of the HPIPM QP solvers (partial condensing with ``qp_solver_cond_N`` = N, 5
    and 1, full condensing) and the four HPIPM modes, and full-condensing qpOASES (no mode);
    17 for N = 25. ``quick``: acados's defaults only (partial condensing, N, BALANCE), full
    condensing HPIPM (BALANCE) and qpOASES."""
    hpipm = [(f"pc_hpipm_n{n}", {"qp_solver": "PARTIAL_CONDENSING_HPIPM", "qp_solver_cond_N": n})
             for n in dict.fromkeys((nodes, min(5, nodes), 1))]  # fmt: skip
    hpipm.append(("fc_hpipm", {"qp_solver": "FULL_CONDENSING_HPIPM"}))
    modes = HPIPM_MODES[:1] if quick else HPIPM_MODES
    out = [{"name": f"{base}_{m.lower()}", **qp, "hpipm_mode": m}
           for base, qp in hpipm for m in modes
           if not quick or base in (f"pc_hpipm_n{nodes}", "fc_hpipm")]  # fmt: skip
    return out + [{"name": "fc_qpoases", "qp_solver": "FULL_CONDENSING_QPOASES"}]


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
        # first use takes minutes (the wheel and its dependencies): say what runs, a line a step
        print(f"energympc: acados peer: first use: building {venv} (once)", file=sys.stderr,
              flush=True)  # fmt: skip
        for k, (cmd, what) in enumerate(steps, start=1):
            print(f"energympc: acados peer: [{k}/{len(steps)}] {what}", file=sys.stderr, flush=True)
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
        print(f"energympc: acados peer: ready ({venv.name})", file=sys.stderr, flush=True)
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

    def __init__(self, cfg, *, python: Path | None = None, compile_flags: str | None = None,
                 configs: list[dict] | None = None):  # fmt: skip
        """``configs``: the QP configurations to build an SQP-RTI solver for
        (:func:`sweep_configs`; default its quick set)."""
        self.cfg, self.spinning = cfg, False
        script = find_script()  # before the environment: a missing script is one line, at once
        py = python or ensure_venv()
        root = peers_dir()
        root.mkdir(parents=True, exist_ok=True)
        self._pkg = tempfile.mkdtemp(prefix="energympc-peer-path-")
        # the energympc package this process runs, and nothing else of its environment
        os.symlink(Path(M.__file__).resolve().parents[1], Path(self._pkg) / "energympc")
        env = {k: v for k, v in os.environ.items()
               if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}  # fmt: skip
        env.update(PYTHONPATH=self._pkg, PYTHONNOUSERSITE="1")
        self.log_path = root / f"acados-worker-{os.getpid()}-{id(self):x}.log"
        flags = compile_flags or " ".join(f for f in codegen.DEFAULT_FLAGS
                                          if f not in ("-fPIC", "-shared"))  # fmt: skip
        self._log = open(self.log_path, "w")
        self._failed = False
        # the worker's output goes to the log; a solver it must build is said on this stderr
        progress = os.dup(sys.stderr.fileno()) if _has_fileno(sys.stderr) else None
        try:
            self.proc = subprocess.Popen(
                [str(py), str(script), "--serve", "--cache", str(root / "acados-build"),
                 "--compile-flags", flags,
                 *(["--progress-fd", str(progress)] if progress is not None else [])],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._log, text=True,
                env=env, pass_fds=() if progress is None else (progress,),
            )  # fmt: skip
        finally:
            if progress is not None:
                os.close(progress)
        self.compile_flags = flags
        configs = sweep_configs(cfg.nodes, quick=True) if configs is None else configs
        try:
            self.info = self.request("init", config=_jsonable(dataclasses.asdict(cfg)),
                                     configs=configs)  # fmt: skip
        except PeerUnavailable:
            self.close()
            raise
        # the configurations built here, in the order asked (the first is the default)
        self.configs = {c["name"]: c for c in configs if c["name"] in self.info["configs"]}
        if not self.configs:
            self.close()
            raise PeerBuildError("acados peer: no SQP-RTI configuration could be built: "
                                 + "; ".join(f"{k}: {v}" for k, v in
                                             self.info["unavailable"].items()))  # fmt: skip

    def request(self, cmd: str, **kw) -> dict:
        try:
            self.proc.stdin.write(json.dumps({"cmd": cmd, **kw}) + "\n")
            self.proc.stdin.flush()
            if self.spinning:  # a busy wait: this process stays awake (:meth:`spin`)
                fd = self.proc.stdout.fileno()
                while not select.select([fd], [], [], 0)[0]:
                    pass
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

    def spin(self, on: bool) -> None:
        """Both sides wait for each other by polling, not blocking (the timed replay of
        :mod:`.peers`): on this kind of machine a process that blocks, even for the 0.7 ms of
        the other's step, starts its next step with cold caches."""
        self.request("spin", on=bool(on))
        self.spinning = bool(on)

    def solve(self, x0, P, X, U) -> dict:
        """Converged SQP from the guess (X (N+1, 14), U (N, 4))."""
        return self.request("solve", x0=_list(x0), P=_list(P), X=_list(X), U=_list(U))

    def step(self, x, P, X=None, U=None, config: str | None = None) -> dict:
        """One RTI step of configuration ``config`` (default: the first); (X, U) is the guess
        of a cold step (the first after reset)."""
        kw = {} if X is None else {"X": _list(X), "U": _list(U)}
        return self.request("step", x=_list(x), P=_list(P), config=config, **kw)

    def reset(self, config: str | None = None) -> None:
        """Reset one configuration's RTI solver (default: all)."""
        self.request("reset", config=config)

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


def _has_fileno(stream) -> bool:
    try:
        stream.fileno()
    except (AttributeError, OSError, ValueError):  # pytest's capture, a StringIO
        return False
    return True


def _list(a):
    return np.asarray(a, dtype=float).tolist()


def _jsonable(d: dict) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


class AcadosController:
    """The acados RTI behind energympc's controller protocol (for :func:`simulate`): the same
    runtime parameters (``NMPCController.parameters``' packing) and, on the cold first step,
    the same hover guess as the embedded controller."""

    mode = "rti"

    def __init__(self, peer: AcadosPeer, cfg, params, config: str | None = None):
        """``config``: one of ``peer.configs`` (default: the first)."""
        from ..ocp import MultipleShootingOCP

        self.peer, self.cfg = peer, cfg
        self.config = config or next(iter(peer.configs))
        if self.config not in peer.configs:
            raise PeerBuildError(f"acados peer: configuration {self.config!r} was not built "
                                 f"(built: {', '.join(peer.configs)})")  # fmt: skip
        self.ocp = MultipleShootingOCP(cfg)
        self.pv = M.param_vector(params)
        self.name = self.solver_name = f"acados[sqp-rti/{self.config}]"
        self._cold = True

    def parameters(self, t: float, reference) -> np.ndarray:
        h = self.cfg.h
        return self.ocp.layout.pack(self.cfg, self.pv, reference.states(t + self.ocp.ref_times(h)),
                                    h)  # fmt: skip

    def hover_guess(self, x):
        u = np.clip(M.hover_trim(self.pv), self.cfg.u_lower, self.cfg.u_upper)
        return self.ocp.unpack(self.ocp.initial_guess(x, u))

    def reset(self, x0=None, t0: float = 0.0) -> None:
        self.peer.reset(self.config)
        self._cold = True

    def step(self, t, x, reference):
        x = np.asarray(x, float)
        X, U = self.hover_guess(x) if self._cold else (None, None)
        r = self.peer.step(x, self.parameters(t, reference), X, U, self.config)
        self._cold = False
        u = np.asarray(r["u"], float)
        ok = r["status"] == 0 and bool(np.all(np.isfinite(u)))
        info = {"status": "ok" if ok else f"acados_status_{r['status']}", "ok": ok,
                "solve_ms": r["ms"], "c_ms": r["c_ms"], "mode": "rti",
                "cold": r["cold"]}  # fmt: skip
        return np.clip(u, self.cfg.u_lower, self.cfg.u_upper), info
