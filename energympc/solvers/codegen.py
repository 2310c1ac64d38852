"""Compile CasADi functions to C, build a shared library with gcc, load it back (cached).

The library is keyed by a SHA-256 of the generated C source, the compiler and its flags and the
CasADi version, and cached under ``$ENERGYMPC_CACHE`` or ``~/.cache/energympc`` (never in the
repository). When no compiler is available, or the build fails, or ``ENERGYMPC_NO_CODEGEN=1``, the
in-memory function is returned with a warning: slower, same results.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

DEFAULT_FLAGS = ("-O3", "-march=native", "-fPIC", "-shared")


def cache_dir() -> Path:
    root = os.environ.get("ENERGYMPC_CACHE") or os.path.join(Path.home(), ".cache", "energympc")
    return Path(root)


def c_source(functions: list[ca.Function], name: str) -> str:
    """Generated C source (one translation unit) of ``functions``."""
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False, "casadi_real": "double"})
        for f in functions:
            gen.add(f)
        gen.generate(tmp + os.sep)
        return Path(tmp, f"{name}.c").read_text()


def export_c(functions: list[ca.Function], directory: str | Path, name: str) -> list[Path]:
    """Write ``name.c`` and ``name.h`` (for on-board builds) into ``directory``."""
    from ..io.atomic import write_text

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": True})
        for f in functions:
            gen.add(f)
        gen.generate(tmp + os.sep)
        out = []
        for ext in ("c", "h"):
            target = d / f"{name}.{ext}"
            write_text(target, Path(tmp, f"{name}.{ext}").read_text())
            out.append(target)
    return out


def _compiler() -> str | None:
    cc = os.environ.get("CC") or "gcc"
    return shutil.which(cc)


def _host_cpu() -> str:
    """Machine and CPU model (from /proc/cpuinfo where there is one)."""
    import platform

    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith(("model name", "cpu model", "hardware")):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{platform.machine()} {model or platform.processor()}"


def compile_shared(source: str, name: str, flags: tuple[str, ...] = DEFAULT_FLAGS) -> Path | None:
    """Path of the cached shared library built from C ``source``; None (with a warning) when no
    compiler is available or the build fails."""
    if os.environ.get("ENERGYMPC_NO_CODEGEN") == "1":
        return None
    cc = _compiler()
    if cc is None:
        warnings.warn("energympc: no C compiler found; falling back to the (slower) in-memory "
                      "CasADi functions", RuntimeWarning, stacklevel=3)  # fmt: skip
        return None
    # -march=native: the host CPU is an input too (a cache shared between machines must not
    # hand one CPU's binary to another)
    key = hashlib.sha256(
        "\0".join([source, cc, " ".join(flags), ca.__version__, _host_cpu()]).encode()
    ).hexdigest()[:16]
    d = cache_dir()
    so = d / f"{name}_{key}.so"
    if so.exists():
        return so
    try:
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=d) as tmp:
            c_file = Path(tmp, f"{name}.c")
            c_file.write_text(source)
            tmp_so = Path(tmp, so.name)
            subprocess.run([cc, *flags, str(c_file), "-o", str(tmp_so), "-lm"],
                           check=True, capture_output=True, text=True)  # fmt: skip
            os.replace(tmp_so, so)  # atomic: concurrent builders never see half a library
    except (OSError, subprocess.CalledProcessError) as e:
        detail = (getattr(e, "stderr", "") or str(e)).strip()[:300]
        warnings.warn(f"energympc: compiling {name} failed ({detail}); falling back to the "
                      "in-memory CasADi functions", RuntimeWarning, stacklevel=3)  # fmt: skip
        return None
    return so


def compile_functions(
    functions: list[ca.Function], name: str, flags: tuple[str, ...] = DEFAULT_FLAGS
) -> dict[str, ca.Function]:
    """Compiled versions of ``functions`` (by name); the in-memory ones if compiling fails."""
    so = compile_shared(c_source(functions, name), name, flags)
    if so is None:
        return {f.name(): f for f in functions}
    return {f.name(): ca.external(f.name(), str(so)) for f in functions}
