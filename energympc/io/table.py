"""Delimited text tables as strings: header, sweeps split by blank lines, file line numbers."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from .csv_reader import norm_name, read_text


def _delimiter(line: str) -> str | None:
    for d in (",", "\t", ";"):
        if d in line:
            return d
    return None  # whitespace


def _split_line(line: str, delim: str | None) -> list[str]:
    if delim is None:
        return line.split()
    return [c.strip() for c in next(csv.reader([line], delimiter=delim))]


def _blocks(lines: list[str]) -> list[list[tuple[int, str]]]:
    """Data lines grouped by blank-line separation, with their 1-based file line numbers."""
    blocks, cur = [], []
    for i, ln in lines:
        if not ln.strip():
            if cur:
                blocks.append(cur)
                cur = []
            continue
        cur.append((i, ln))
    if cur:
        blocks.append(cur)
    return blocks


def read_table(path, *, no_header: bool = False, find_header=None):
    """All cells as strings, a ``sweep`` number per row and the file line of each row.

    Returns (raw DataFrame, header or None, delimiter). Comment lines ('#') are dropped, a
    repeated header line is skipped, blank lines separate sweeps. The header is the first
    non-blank line, or the one ``find_header(lines)`` picks (an export's own header finder).
    """
    p = Path(path)
    text = read_text(p)
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines())]
    lines = [(i, ln) for i, ln in lines if not ln.lstrip().startswith("#")]
    nonblank = [(i, ln) for i, ln in lines if ln.strip()]
    if not nonblank:
        raise InputError(f"{p}: file is empty (expected a header row and data rows)")
    header = None
    if no_header:
        body = lines
        delim = _delimiter(nonblank[0][1])
    else:
        h = find_header([ln for _, ln in nonblank]) if find_header else None
        h = 0 if h is None else h
        hline_no, header = nonblank[h]
        delim = _delimiter(header)
        body = [(i, ln) for i, ln in lines if i > hline_no]
    blocks = _blocks(body)
    hkey = norm_name(header) if header else None
    rows, sweeps, line_no = [], [], []
    for k, blk in enumerate(blocks):
        blk = [(i, ln) for i, ln in blk if hkey is None or norm_name(ln) != hkey]
        for i, ln in blk:
            rows.append(_split_line(ln, delim))
            sweeps.append(k + 1)
            line_no.append(i)
    if not rows:
        raise InputError(f"{p}: no data rows" + (" after the header" if header else ""))
    if header is not None:
        names = _split_line(header, delim)
        if delim == "," and names and names[-1] == "":  # trailing comma on every line
            names = names[:-1]
    else:
        names = [str(j + 1) for j in range(max(len(r) for r in rows))]
    width = len(names)
    fixed = []
    for r, i in zip(rows, line_no, strict=True):
        if len(r) > width and all(c == "" for c in r[width:]):
            r = r[:width]
        if len(r) > width:
            raise InputError(f"{p}: line {i}: {len(r)} cells, the header has {width}")
        fixed.append(r + [""] * (width - len(r)))
    # duplicate header names get pandas-like suffixes so that each stays addressable
    seen: dict[str, int] = {}
    uniq = []
    for n in names:
        seen[n] = seen.get(n, -1) + 1
        uniq.append(n if seen[n] == 0 else f"{n}.{seen[n]}")
    raw = pd.DataFrame(fixed, columns=uniq, dtype=str)
    raw.attrs["sweep"] = np.asarray(sweeps)
    raw.attrs["line"] = np.asarray(line_no)
    return raw, header, delim
