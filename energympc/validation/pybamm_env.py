"""PyBaMM in a virtual environment of its own, created on demand and cached.

PyBaMM 26.10 needs pybammsolvers 0.11, which pins casadi 3.8.1, while energympc pins casadi 3.8.2,
so PyBaMM cannot live in energympc's environment. The reference runs in a separate venv under
``$ENERGYMPC_CACHE`` (default ``~/.cache/energympc``), named by a hash of the requirement and the
interpreter, built once and reused. The build happens in a temporary folder next to the target
and is renamed onto it only after ``import pybamm`` succeeded there, so a killed or failed install
never leaves a half venv behind (a file lock serialises concurrent builds).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from ..errors import InputError

#: The PyBaMM release the reference is pinned to (`pip index versions pybamm`, 2026-12-16).
PYBAMM_REQUIREMENT = "pybamm==26.10.1.1"
#: Upper bound [s] of the first-run install (download and unpack of PyBaMM and its solvers).
INSTALL_TIMEOUT_S = 900.0
_MARKER = "energympc-pybamm.json"


class PyBaMMUnavailable(InputError):
    """The PyBaMM venv could not be created or used (one line, exit status 2 in the CLI)."""


def _base_python() -> str:
    """The interpreter the venv is based on (the base of energympc's own venv)."""
    return getattr(sys, "_base_executable", None) or sys.executable


def venv_path(requirement: str = PYBAMM_REQUIREMENT) -> Path:
    """``<cache>/pybamm-venv-<hash>``, the hash over requirement, interpreter and platform."""
    from ..solvers.codegen import cache_dir

    key = f"{requirement}|{sys.version_info[:2]}|{sys.platform}|{_base_python()}"
    digest = hashlib.sha256(key.encode()).hexdigest()[:12]
    return cache_dir() / f"pybamm-venv-{digest}"


def _python_of(venv: Path) -> Path:
    return venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def _ready(venv: Path, requirement: str) -> bool:
    try:
        info = json.loads((venv / _MARKER).read_text())
    except (OSError, ValueError):
        return False
    return info.get("requirement") == requirement and _python_of(venv).exists()


def _progress(line: str) -> None:
    """One line of first-use progress on stderr (stdout stays the command's answer)."""
    print(f"energympc: PyBaMM venv: {line}", file=sys.stderr, flush=True)


def _run(cmd, timeout_s, what, *, echo=None):
    """Run ``cmd``; what ``echo`` makes of an output line (text, or None to skip) is progress.
    Raises :class:`PyBaMMUnavailable` with the last output line on failure or timeout."""
    try:
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
        )
    except OSError as e:
        raise PyBaMMUnavailable(f"PyBaMM venv: {what} could not start ({e})") from None
    # a reader blocked on a silent child cannot watch the clock: a timer kills the child instead
    timed_out = threading.Event()
    timer = threading.Timer(timeout_s, lambda: (timed_out.set(), proc.kill()))
    timer.start()
    lines = []
    try:
        for raw in proc.stdout:
            line = raw.rstrip()
            if line.strip():
                lines.append(line)
                shown = echo(line) if echo is not None else None
                if shown:
                    _progress(f"  {shown}")
        proc.wait()
    finally:
        timer.cancel()
        if proc.poll() is None:  # interrupted (Ctrl-C): no orphan pip left running
            proc.kill()
            proc.wait()
        proc.stdout.close()
    if timed_out.is_set():
        raise PyBaMMUnavailable(f"PyBaMM venv: {what} did not finish within {timeout_s:g} s")
    if proc.returncode != 0:
        last = lines[-1].strip() if lines else f"exit status {proc.returncode}"
        raise PyBaMMUnavailable(f"PyBaMM venv: {what} failed: {last}")
    return "\n".join(lines)


def _pip_step(line: str) -> str | None:
    """pip's lines that name what is fetched (one per package, without its "(from ...)" chain),
    shortened lines for the install itself; None for the others."""
    if line.startswith("Collecting "):
        return line.split(" (from ", 1)[0].strip()
    if line.startswith("Successfully installed"):
        return f"installed {len(line.split()) - 2} packages"
    return "installing the collected packages" if line.startswith("Installing collected") else None


def ensure_venv(
    requirement: str = PYBAMM_REQUIREMENT, timeout_s: float = INSTALL_TIMEOUT_S
) -> tuple[Path, bool]:
    """(python of the PyBaMM venv, whether it was created now). Creates it when missing."""
    venv = venv_path(requirement)
    if _ready(venv, requirement):
        return _python_of(venv), False
    try:
        venv.parent.mkdir(parents=True, exist_ok=True)
        lock = open(venv.parent / f".{venv.name}.lock", "w")  # noqa: SIM115 (held until done)
    except OSError as e:
        raise PyBaMMUnavailable(
            f"PyBaMM venv: cannot write the cache folder {venv.parent} ({e})"
        ) from None
    with lock:
        try:
            import fcntl

            fcntl.flock(lock, fcntl.LOCK_EX)
        except ImportError:  # no fcntl (Windows): no cross-process lock, the rename stays atomic
            pass
        if _ready(venv, requirement):  # another process built it while we waited
            return _python_of(venv), False
        # Build folders of a killed build (SIGKILL skips the clean-up below); with the lock
        # held, no build is running.
        for stale in venv.parent.glob(f".{venv.name}.build-*"):
            shutil.rmtree(stale, ignore_errors=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{venv.name}.build-", dir=venv.parent))
        t0 = time.perf_counter()
        _progress(f"first use: building {venv} (once; a few minutes: PyBaMM and its solvers)")
        try:
            _progress(f"[1/3] python -m venv ({_base_python()})")
            _run([_base_python(), "-m", "venv", str(tmp)], 120.0, "python -m venv")
            py = _python_of(tmp)
            _progress(f"[2/3] pip install {requirement} (it pins its own casadi)")
            _run(
                [str(py), "-m", "pip", "install", "--no-input", "--progress-bar=off", requirement],
                timeout_s,
                f"pip install {requirement}",
                echo=_pip_step,
            )
            _progress("[3/3] import pybamm")
            version = (
                _run(
                    [str(py), "-c", "import pybamm; print(pybamm.__version__)"],
                    300.0,
                    "import pybamm",
                )
                .strip()
                .splitlines()[-1]
            )
            (tmp / _MARKER).write_text(
                json.dumps({"requirement": requirement, "pybamm_version": version}) + "\n"
            )
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it 0700
            if venv.exists():  # an incomplete or outdated one (no marker): replace it
                shutil.rmtree(venv)
            os.replace(tmp, venv)
            _progress(f"ready: PyBaMM {version} in {time.perf_counter() - t0:.0f} s")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return _python_of(venv), True
