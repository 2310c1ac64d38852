"""The architecture page cannot drift (issue 17, Build 10).

The package diagram of docs/architecture.md and README.md is regenerated from the import graph
(scripts/architecture.py) and must equal the committed text; every module, object and path the
page and the README name must exist.
"""

from __future__ import annotations

import importlib
import importlib.util
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "architecture.md"
README = ROOT / "README.md"


@pytest.fixture(scope="module")
def arch():
    spec = importlib.util.spec_from_file_location("architecture", ROOT / "scripts/architecture.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def generated(arch):
    return arch.blocks()


def test_committed_diagram_is_the_generated_one(arch, generated):
    assert arch.stale_pages(generated=generated) == [], "run: python scripts/architecture.py"


def test_diagram_shows_every_import_between_packages(arch, generated):
    """Each package's line lists exactly the packages it imports, each in a lower layer."""
    edges = arch.top_level_edges()
    layers = arch.declared_layers()
    rank = {name: k for k, layer in enumerate(layers) for name in layer}
    assert set(edges) == set(rank)  # every top-level package is in the layers contract
    shown = {}
    current = None
    for line in generated["diagram"].splitlines()[2:-1]:
        m = re.match(r"^(\d+)?\s+([a-z_]+)\s+→ (.*)$", line)
        if m:
            current = m.group(2)
            shown[current] = set(m.group(3).split()) - {"-"}
        elif current and not line.lstrip().startswith("("):
            shown[current] |= set(line.split())  # a wrapped line
    assert shown == edges
    for src, targets in edges.items():
        for t in targets:
            assert rank[t] > rank[src], f"{src} imports {t}, which is not below it"
    # and the check would see a new import
    more = {k: set(v) for k, v in edges.items()}
    more["errors"].add("io")
    assert arch.render_diagram(layers, more) != generated["diagram"]


def test_stale_page_is_found(arch, generated, tmp_path):
    """A page whose block differs from the code is reported, by file and block."""
    for page in arch.PAGES:
        (tmp_path / page).parent.mkdir(parents=True, exist_ok=True)
        text = (ROOT / page).read_text(encoding="utf-8")
        (tmp_path / page).write_text(text.replace("→ commands", "→ studies", 1), encoding="utf-8")
    stale = arch.stale_pages(tmp_path, generated)
    assert stale == ["README.md: block diagram", "docs/architecture.md: block diagram"]


def _resolves(dotted: str) -> bool:
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ModuleNotFoundError:
            continue
        for attr in parts[k:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


@pytest.mark.parametrize("doc", [PAGE, README], ids=lambda p: p.name)
def test_every_name_on_the_page_exists(doc):
    text = doc.read_text(encoding="utf-8")
    names = set(re.findall(r"`(energympc(?:\.[A-Za-z_]\w*)+)`", text))
    paths = set(re.findall(r"`((?:energympc|identification|studies|examples|tests|scripts|docs|"
                           r"benchmarks)/[\w./-]*)`", text))  # fmt: skip
    if doc == PAGE:
        assert len(names) > 30
    assert [n for n in sorted(names) if not _resolves(n)] == []
    assert [p for p in sorted(paths) if "*" not in p and not (ROOT / p).exists()] == []


def test_page_is_in_the_docs_nav():
    nav = yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"]
    assert {"Architecture": "architecture.md"} in nav
    assert (ROOT / "docs" / "architecture.md").is_file()
