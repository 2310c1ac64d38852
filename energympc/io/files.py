"""Reading an input file's bytes with the one-line errors every reader gives."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError


def read_input_bytes(path: Path, src, size: int = -1, *, what: str = "") -> bytes:
    """The first ``size`` bytes of ``path`` (all: -1); a missing, unreadable or empty file is a
    one-line InputError naming ``src`` (``what``: the expected kind, said for an empty file)."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(size)
    except FileNotFoundError:
        raise InputError(f"{src}: file not found") from None
    except OSError as e:
        raise InputError(f"{src}: cannot read ({e.__class__.__name__})") from None
    if not data:
        raise InputError(f"{src}: file is empty" + (f" (expected {what})" if what else ""))
    return data
