"""The package diagram of docs/architecture.md and README.md, generated from the import graph.

The layers are those of pyproject.toml's ``[tool.importlinter]`` layers contract (the architecture
as declared); the arrows are the imports the code really makes (grimp, function-local imports
included: the graph ``lint-imports`` checks); "what lives there" is the first sentence of each
package's docstring. The text between the ``generated: NAME`` markers of both files is this
script's output, and tests/test_architecture_page.py fails when it is not, so the page cannot
drift from the code::

    python scripts/architecture.py            # rewrite the generated blocks
    python scripts/architecture.py --check    # exit 1 (and name the block) when one is stale
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
import textwrap
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "energympc"
WIDTH = 100
#: which generated blocks each page holds
PAGES = {"README.md": ("diagram",), "docs/architecture.md": ("diagram", "packages", "modules")}


def begin_marker(name: str) -> str:
    return f"<!-- generated: {name} (scripts/architecture.py, from the code; do not edit) -->"


def end_marker(name: str) -> str:
    return f"<!-- end generated: {name} -->"


def declared_layers(root: Path = ROOT) -> list[list[str]]:
    """The layers contract of pyproject.toml, top to bottom; siblings of one layer in a list."""
    config = tomllib.loads((root / "pyproject.toml").read_text())
    contracts = config["tool"]["importlinter"]["contracts"]
    (layers,) = [c["layers"] for c in contracts if c["type"] == "layers"]
    return [[m.strip().removeprefix(f"{PACKAGE}.") for m in layer.split("|")] for layer in layers]


def top_level_edges() -> dict[str, set[str]]:
    """``{package: packages it imports}`` over energympc's top-level packages and modules. The
    root (the API face, whose lazy ``__getattr__`` reaches everything) is left out."""
    import grimp

    graph = grimp.build_graph(PACKAGE, cache_dir=None)
    edges: dict[str, set[str]] = {}
    for module in graph.modules:
        parts = module.split(".")
        if len(parts) < 2:
            continue
        src = parts[1]
        edges.setdefault(src, set())
        for target in graph.find_modules_directly_imported_by(module):
            t = target.split(".")
            if len(t) >= 2 and t[1] != src:
                edges[src].add(t[1])
    return edges


def _first_sentence(doc: str | None) -> str:
    """The docstring's first sentence, Sphinx roles reduced to their text."""
    if not doc:
        return ""
    text = " ".join(doc.split("\n\n")[0].split())
    text = re.sub(r":\w+:`~?\.?([^`]+)`", r"`\1`", text).replace("``", "`")
    # a period ends the sentence when a capital follows ("eq. 14-19" and "Fig. 13" do not)
    match = re.match(r"(.+?)\.(?=\s+[A-Z]|$)", text)
    return match.group(1) if match else text.rstrip(".")


def _docstring(path: Path) -> str | None:
    return ast.get_docstring(ast.parse(path.read_text(encoding="utf-8")))


def _source(name: str) -> Path:
    """``energympc/NAME/`` for a package, ``energympc/NAME.py`` for a module."""
    pkg = ROOT / PACKAGE / name
    return pkg if pkg.is_dir() else pkg.with_suffix(".py")


def _where(name: str) -> str:
    p = _source(name)
    return f"`{PACKAGE}/{name}/`" if p.is_dir() else f"`{PACKAGE}/{name}.py`"


def _summary(name: str) -> str:
    p = _source(name)
    return _first_sentence(_docstring(p / "__init__.py" if p.is_dir() else p))


def render_diagram(layers: list[list[str]], edges: dict[str, set[str]]) -> str:
    """The stack of layers, top to bottom, with each package's direct imports."""
    order = [name for layer in layers for name in layer]
    undeclared = sorted(set(edges) - set(order))  # a package outside the contract shows last
    rank = {name: i for i, name in enumerate(order + undeclared)}
    lines = ["```text", "layer  package          imports directly (lower layers only)"]
    for k, layer in enumerate(layers + ([undeclared] if undeclared else []), start=1):
        for j, name in enumerate(layer):
            uses = " ".join(sorted(edges.get(name, ()), key=rank.__getitem__)) or "-"
            head = f"{k if j == 0 else '':<7}{name:<17}"
            wrapped = textwrap.wrap(uses, WIDTH - len(head) - 2) or ["-"]
            lines.append(head + "→ " + wrapped[0])
            lines += [" " * len(head) + "  " + w for w in wrapped[1:]]
        if len(layer) > 1:
            lines.append(f"{'':7}({', '.join(layer)}: side by side, none imports another)")
    return "\n".join(lines + ["```"])


def render_packages(layers: list[list[str]]) -> str:
    """A table of the packages: what lives there (the package docstring) and where."""
    lines = ["| layer | package | what lives there | where |", "|---|---|---|---|"]
    for k, layer in enumerate(layers, start=1):
        for name in layer:
            lines.append(f"| {k} | {name} | {_summary(name)} | {_where(name)} |")
    return "\n".join(lines)


def render_modules(layers: list[list[str]]) -> str:
    """Every module of every package, top layer first, with its docstring's first sentence."""
    lines = []
    for name in (n for layer in layers for n in layer):
        p = _source(name)
        if not p.is_dir():
            continue
        lines += ["", f"**{name}** ({_where(name)})", ""]
        for f in sorted(p.glob("*.py")):
            if f.name != "__init__.py":
                lines.append(f"- `{f.name}`: {_summary_of_file(f)}")
        for f in sorted(p.glob("*.c")):
            lines.append(f"- `{f.name}`: C source")
    return "\n".join(lines).lstrip("\n")


def _summary_of_file(path: Path) -> str:
    return _first_sentence(_docstring(path)) or "(no docstring)"


def blocks() -> dict[str, str]:
    """The generated text of each block, from the code as it is now."""
    layers = declared_layers()
    return {
        "diagram": render_diagram(layers, top_level_edges()),
        "packages": render_packages(layers),
        "modules": render_modules(layers),
    }


def replace_block(text: str, name: str, body: str, where: str = "") -> str:
    """``text`` with the block ``name`` (between its markers) set to ``body``."""
    begin, end = begin_marker(name), end_marker(name)
    if text.count(begin) != 1 or text.count(end) != 1:
        raise SystemExit(f"{where}: expected one '{begin}' and one '{end}' line")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{begin}\n{body}\n{end}{tail}"


def stale_pages(root: Path = ROOT, generated: dict[str, str] | None = None) -> list[str]:
    """``["FILE: block NAME", ...]`` whose text differs from what the code generates."""
    generated = generated or blocks()
    stale = []
    for page, names in PAGES.items():
        text = (root / page).read_text(encoding="utf-8")
        for name in names:
            if replace_block(text, name, generated[name], page) != text:
                stale.append(f"{page}: block {name}")
    return stale


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 when a block is stale")
    args = ap.parse_args(argv)
    generated = blocks()
    if args.check:
        stale = stale_pages(generated=generated)
        for s in stale:
            print(f"stale: {s} (run python scripts/architecture.py)", file=sys.stderr)
        return 1 if stale else 0
    for page, names in PAGES.items():
        path = ROOT / page
        text = path.read_text(encoding="utf-8")
        for name in names:
            text = replace_block(text, name, generated[name], page)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)  # atomic: a page is never half written
    return 0


if __name__ == "__main__":
    sys.exit(main())
