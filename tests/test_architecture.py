"""The architecture holds: the import contracts of pyproject.toml (layers, independence, no
sibling cycle) and no import cycle between any two modules, function-local imports included."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import grimp
import pytest


def _module_cycles(graph) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = [0]
    for root in sorted(graph.modules):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.find_modules_directly_imported_by(root))))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph.find_modules_directly_imported_by(w)))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_no_import_cycle_between_modules():
    graph = grimp.build_graph("energympc", include_external_packages=False)
    assert _module_cycles(graph) == []


def test_cycle_finder_finds_a_cycle():
    g = grimp.ImportGraph()
    for m in ("p", "p.a", "p.b", "p.c"):
        g.add_module(m)
    g.add_import(importer="p.a", imported="p.b")
    g.add_import(importer="p.b", imported="p.a")
    g.add_import(importer="p.c", imported="p.a")
    assert _module_cycles(g) == [["p.a", "p.b"]]


def test_import_contracts_are_kept():
    exe = shutil.which("lint-imports")
    if exe is None:
        pytest.fail("lint-imports (import-linter, in the test extra) is not installed")
    r = subprocess.run([exe, "--no-cache"], capture_output=True, text=True,
                       cwd=Path(__file__).resolve().parents[1])  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "0 broken" in r.stdout


def test_no_dead_code_in_the_library():
    """The issue's vulture command (its whitelist is [tool.vulture] in pyproject.toml) reports
    nothing in energympc/."""
    exe = shutil.which("vulture")
    if exe is None:
        pytest.fail("vulture (in the test extra) is not installed")
    trees = ["energympc", "tests", "examples", "benchmarks", "scripts", "studies", "identification"]
    r = subprocess.run([exe, *trees, "--min-confidence", "60"], capture_output=True, text=True,
                       cwd=Path(__file__).resolve().parents[1])  # fmt: skip
    found = [ln for ln in r.stdout.splitlines() if ln.startswith("energympc/")]
    assert found == [], "\n".join(found)
