"""Output locations, checked before any work starts.

Every command that writes (``--out DIR``, an output ``--params FILE``) first checks that the
place can be written, so that a typo or a read-only location fails in a second with one line
naming the path, not after an hour of computation with a ``FileNotFoundError``; and nothing is
created by the check itself. The writes themselves go through :mod:`energympc.io.atomic`.
"""

from __future__ import annotations

import functools
import os
import shutil
import tempfile
from pathlib import Path

from ..errors import InputError


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and not p.is_symlink():
        if p.parent == p:
            break
        p = p.parent
    return p


def _probe(path: Path, option: str, leaf_is_dir: bool) -> None:
    """Create, inside the nearest existing ancestor, a throw-away copy of the missing part of
    ``path`` (so that permissions, read-only file systems, /proc, over-long names all fail here),
    write one byte in it, and remove it again."""
    anchor = _nearest_existing(path)
    if not anchor.is_dir():
        kind = "a file" if anchor.exists() else "missing"
        raise InputError(f"{option}: cannot write '{path}': '{anchor}' is {kind}, not a folder")
    missing = path.relative_to(anchor).parts if path != anchor else ()
    probe = None
    try:
        probe = Path(tempfile.mkdtemp(prefix=".energympc-probe-", dir=anchor))
        folder = probe
        dirs = missing if leaf_is_dir else missing[:-1]
        for part in dirs:
            folder = folder / part
            folder.mkdir()
        name = missing[-1] if (missing and not leaf_is_dir) else ".probe"
        with open(folder / name, "wb") as f:
            f.write(b"x")
    except OSError as e:
        raise InputError(
            f"{option}: cannot write '{path}': {e.strerror or e.__class__.__name__}"
        ) from None
    finally:
        if probe is not None:
            shutil.rmtree(probe, ignore_errors=True)


def _checked(fn):
    """OSError raised while looking at the path (over-long names, loops) -> InputError."""

    @functools.wraps(fn)
    def wrapper(path, option=None):
        option = option or fn.__defaults__[0]
        try:
            return fn(path, option)
        except OSError as e:
            raise InputError(
                f"{option}: cannot write '{path}': {e.strerror or e.__class__.__name__}"
            ) from None

    return wrapper


@_checked
def check_output_dir(path: str | os.PathLike, option: str = "--out") -> Path:
    """``path`` as a :class:`~pathlib.Path` once it is known that a folder can be created (or
    exists) there and files written into it; otherwise :class:`InputError` naming ``option`` and
    the path. Creates nothing.

    >>> check_output_dir(tempfile.gettempdir()).is_dir()
    True
    """
    if path is None or str(path).strip() == "":
        raise InputError(f"{option}: expected a folder path, got {path!r}")
    if "\0" in str(path):
        raise InputError(f"{option}: the path {str(path)!r} contains a NUL character")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"{option}: '{p}' exists and is not a directory")
    if p.exists():
        if not os.access(p, os.W_OK | os.X_OK):
            raise InputError(f"{option}: cannot write into '{p}': permission denied")
    _probe(p.absolute(), option, leaf_is_dir=True)
    return p


@_checked
def check_output_file(path: str | os.PathLike, option: str = "--params") -> Path:
    """``path`` once it is known that the file can be (re)written there (an existing regular
    file is replaced atomically); otherwise :class:`InputError` naming ``option`` and the path.
    Creates nothing."""
    if path is None or str(path).strip() == "":
        raise InputError(f"{option}: expected a file path, got {path!r}")
    if "\0" in str(path):
        raise InputError(f"{option}: the path {str(path)!r} contains a NUL character")
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{option}: '{p}' is a directory, expected a file")
    if p.exists() and not p.is_file():
        raise InputError(f"{option}: '{p}' exists and is not a regular file")
    if p.is_file():  # replaced through a temporary file next to it: its folder must be writable
        _probe(p.absolute().parent, option, leaf_is_dir=True)
    else:
        _probe(p.absolute(), option, leaf_is_dir=False)
    return p
