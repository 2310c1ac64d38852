"""Results of deterministic, expensive computations (the open-loop optimum, the convex bound)
cached like the compiled solver: in the user cache (:func:`energympc.solvers.codegen.cache_dir`),
keyed by a hash of their inputs and of the source files of the code that computes them, so a
cached result is never reused by other code or other inputs. ``ENERGYMPC_CACHE`` moves it."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

PKG = Path(__file__).resolve().parents[1]


def code_hash(relative_paths: list[str]) -> str:
    """SHA-256 over the package files (relative to ``energympc/``, globs allowed)."""
    h = hashlib.sha256()
    for rel in relative_paths:
        files = sorted(PKG.glob(rel))
        if not files:  # a moved file would leave the key blind to the code it names
            raise FileNotFoundError(f"code_hash: no file matches energympc/{rel}")
        for f in files:
            h.update(f.read_bytes())
    return h.hexdigest()


def cached(kind: str, key_parts, code: list[str], compute: Callable[[], dict],
           folder=None, arrays: tuple[str, ...] = ()) -> dict:  # fmt: skip
    """``compute()`` once per (inputs, code): stored as JSON under ``folder`` (default: the user
    cache's ``kind/``), ``arrays`` (keys holding numpy arrays) read back as arrays. ``folder=
    False`` computes without the cache. A damaged file is computed again and overwritten."""
    from ..io.atomic import write_json
    from ..solvers.codegen import cache_dir

    if folder is False:
        return compute()
    key = json.dumps([key_parts, code_hash(code)], sort_keys=True, default=str)
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    path = Path(cache_dir() / kind if folder is None else folder) / f"{kind}-{digest}.json"
    if path.exists():
        try:
            out = json.loads(path.read_text())
            for k in arrays:
                if out.get(k) is not None:
                    out[k] = np.asarray(out[k], float)
            return out
        except (OSError, ValueError):
            pass
    out = compute()
    write_json(path, {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in out.items()})
    return out
