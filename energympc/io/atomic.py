"""Atomic output: write to a temporary file in the target folder, then ``os.replace``; a command's
output folder is assembled in a temporary folder and moved into place at the end
(:func:`staged_folder`).

A crash, Ctrl-C or a bad input never leaves a half-written file or folder behind: either the old
file (or none) or the complete new one exists.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

from ..errors import InputError


@contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path next to ``path``; on success it is renamed onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        # mkstemp creates 0600 files; give the result the permissions a plain open() would.
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextmanager
def staged_folder(dest: str | Path):
    """Yield a temporary folder in which to write the outputs of ``dest``; when the block ends
    without an exception they are moved into place, otherwise deleted, so that an interrupted
    command leaves ``dest`` complete or as it was, never half-written.

    A new ``dest`` is the temporary folder renamed (one rename). Into an existing folder the new
    files go one rename each, Ctrl-C held off until the last; files of other names stay (a
    study's resume store, other studies' outputs, whatever else a folder such as ``.`` holds).
    Paths written inside the block name the temporary folder: :func:`final_paths` maps them."""
    dest = Path(os.path.abspath(dest))
    # next to the destination (the same file system, so the moves are renames); inside it when
    # it exists, as its parent may not be writable
    home = dest if dest.is_dir() else dest.parent
    home.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".tmp", dir=home))
    try:
        yield tmp
        with _sigint_held():
            if dest.is_dir():
                _check_mergeable(tmp, dest)
                _merge(tmp, dest)
            else:
                os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it 0700
                os.rename(tmp, dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # gone already when it became dest


def final_paths(paths, staging: str | Path, dest: str | Path):
    """``paths`` written under ``staging`` (see :func:`staged_folder`), as they are in ``dest``:
    a list of paths, or a mapping of kind -> path (given as strings, as
    :func:`energympc.studies.report.write_outputs` returns it)."""
    if isinstance(paths, dict):
        return {k: str(Path(dest) / Path(p).relative_to(staging)) for k, p in paths.items()}
    return [Path(dest) / Path(p).relative_to(staging) for p in paths]


def _check_mergeable(src: Path, dest: Path) -> None:
    """A file cannot replace a folder, nor a folder a file: refuse before moving anything."""
    for entry in src.iterdir():
        target = dest / entry.name
        if entry.is_dir() and target.is_dir():
            _check_mergeable(entry, target)
        elif target.exists() and entry.is_dir() != target.is_dir():
            kind = "a folder" if target.is_dir() else "a file"
            raise InputError(f"{target}: is {kind}, cannot be replaced by an output of that name")


def _merge(src: Path, dest: Path) -> None:
    for entry in src.iterdir():
        target = dest / entry.name
        if entry.is_dir() and target.is_dir():
            _merge(entry, target)
        else:
            os.replace(entry, target)


@contextmanager
def _sigint_held():
    """Ctrl-C inside the block is delivered after it (the moves are not to be cut in two)."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signals reach the main thread only
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda _signum, frame: caught.append(frame))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        if callable(previous):
            previous(signal.SIGINT, caught[0])
        elif previous == signal.SIG_DFL:
            signal.raise_signal(signal.SIGINT)


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def write_text(path: str | Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_json(path: str | Path, obj) -> Path:
    return write_text(
        path, json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n"
    )


def write_csv(path: str | Path, df, **kwargs) -> Path:
    with atomic_path(path) as tmp:
        df.to_csv(tmp, index=False, **kwargs)
    return Path(path)


def save_figure(path: str | Path, fig, **kwargs) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=Path(path).suffix.lstrip(".") or "png", **kwargs)
    return Path(path)


def _json_default(o):
    import numpy as np

    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
