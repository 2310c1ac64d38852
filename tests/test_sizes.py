"""The size rules of the codebase (issue 17, item 4): no Python function over 100 lines, no
module over 600 lines, no command module over 250 lines. C sources and generated code are
exempt (none of the generated code lives in the tree: it is built on demand)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TREES = ("energympc", "identification", "studies", "benchmarks", "examples", "scripts", "tests")
MAX_FUNCTION, MAX_MODULE, MAX_COMMAND = 100, 600, 250


def _python_files():
    for tree in TREES:
        yield from sorted((ROOT / tree).rglob("*.py"))


def _too_long(path: Path, root: Path = ROOT) -> list[str]:
    """What in ``path`` breaks a size rule, one line each."""
    text, rel = path.read_text(), path.relative_to(root)
    out = []
    n = len(text.splitlines())
    limit = MAX_COMMAND if rel.parts[:2] == ("energympc", "commands") else MAX_MODULE
    if n > limit:
        out.append(f"{rel}: {n} lines (limit {limit})")
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            length = node.end_lineno - node.lineno + 1
            if length > MAX_FUNCTION:
                out.append(f"{rel}:{node.lineno} {node.name}: {length} lines")
    return out


def test_no_unit_over_its_size_limit():
    problems = [p for f in _python_files() for p in _too_long(f)]
    assert problems == [], "\n".join(problems)


@pytest.mark.parametrize("lines, hit", [(100, False), (101, True)])
def test_a_function_counts_from_def_to_its_last_line(tmp_path, lines, hit):
    f = tmp_path / "m.py"
    f.write_text("def f():\n" + "".join(f"    x{i} = {i}\n" for i in range(lines - 1)))
    assert bool(_too_long(f, tmp_path)) == hit


@pytest.mark.parametrize("folder, lines, hit", [("energympc/commands", 251, True),
                                                ("energympc/commands", 250, False),
                                                ("energympc/studies", 251, False),
                                                ("energympc/studies", 601, True)])  # fmt: skip
def test_command_modules_have_the_tighter_limit(tmp_path, folder, lines, hit):
    f = tmp_path / folder / "m.py"
    f.parent.mkdir(parents=True)
    f.write_text("x = 1\n" * lines)
    assert bool(_too_long(f, tmp_path)) == hit
