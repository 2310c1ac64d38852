"""Resumable result store of a study: one JSON line per finished run, appended as it finishes.

Layout: ``<out>/<study_id>/runs.jsonl`` (one row per task, keyed by ``task_id``) and
``<out>/<study_id>/study.json`` (the study's definition, so that resuming a study id with other
settings is refused instead of silently mixing results).

Why JSON lines: a row is written with one ``write`` on a file opened ``O_APPEND`` and then
``fsync``-ed, so concurrent or interrupted writers never interleave rows, and a row torn by a kill
(no trailing newline, bad JSON) is simply ignored on the next read: that task runs again.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

from ..errors import InputError
from ..io.atomic import _json_default, write_json

STUDY_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")


def check_study_id(study_id: str) -> str:
    if not isinstance(study_id, str) or not STUDY_ID.match(study_id):
        raise InputError(
            f"--study-id: expected letters, digits, '_', '-' or '.' (<= 100 chars), got "
            f"{study_id!r}"
        )
    return study_id


def _clean(obj):
    """JSON has no NaN/inf: store them as null (read back as NaN by the study layer)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj


class ResultStore:
    """Append-only store of finished rows of study ``study_id`` under folder ``root``."""

    def __init__(self, root: str | Path, study_id: str, definition: dict | None = None):
        self.study_id = check_study_id(study_id)
        self.folder = Path(root) / study_id
        self.path = self.folder / "runs.jsonl"
        self.definition = definition
        self._checked = False

    # -- definition guard ---------------------------------------------------------------
    def open(self) -> ResultStore:
        """Create the folder and the definition file, or check it matches (resume)."""
        if self._checked:
            return self
        meta = self.folder / "study.json"
        if self.definition is not None:
            wanted = json.loads(json.dumps(_clean(self.definition), default=_json_default))
            if meta.exists():
                try:
                    have = json.loads(meta.read_text(encoding="utf-8"))
                except (OSError, json.JSONDecodeError):
                    raise InputError(f"{meta}: unreadable study definition") from None
                if have != wanted:
                    raise InputError(
                        f"{meta}: study id '{self.study_id}' exists with other settings; "
                        "pass a new --study-id (or delete the folder) to start afresh"
                    )
            else:
                write_json(meta, wanted)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._checked = True
        return self

    # -- rows ---------------------------------------------------------------------------
    def rows(self) -> dict[str, dict]:
        """Finished rows by task id (last one wins; torn or invalid lines are ignored)."""
        out: dict[str, dict] = {}
        if not self.path.exists():
            return out
        with open(self.path, "rb") as fh:
            data = fh.read()
        for line in data.split(b"\n"):
            # A line without its newline is the torn tail of a killed writer: split() leaves it
            # last, and it fails to parse or is complete JSON of a finished write (both fine).
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(row, dict) and isinstance(row.get("task_id"), str):
                out[row["task_id"]] = row
        return out

    def done(self) -> set[str]:
        return set(self.rows())

    def append(self, row: dict) -> None:
        """Write one finished row durably (single O_APPEND write + fsync)."""
        self.open()
        line = json.dumps(_clean(row), default=_json_default, separators=(",", ":")) + "\n"
        data = line.encode("utf-8")
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            # A torn tail from a killed run must not glue onto this row: start on a new line.
            if os.fstat(fd).st_size > 0:
                with open(self.path, "rb") as fh:
                    fh.seek(-1, os.SEEK_END)
                    if fh.read(1) != b"\n":
                        data = b"\n" + data
            os.write(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
