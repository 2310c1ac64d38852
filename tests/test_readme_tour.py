"""The README's tour runs as written (issue 17, Build 8 and must-show 6).

The commands are read from README.md itself, not copied here: every ``energympc ...`` code span
of the "A short tour" table and every line of the shell blocks after it, up to "## Architecture".
Each runs in-process through ``energympc.cli.main``, in order, in one temporary folder that holds
what a clone ships (``identification/``, ``studies/``, ``examples/``, ``tests/data/``), so a
command may use what an earlier one wrote. Each must exit 0, print one JSON object when it says
``--json``, and leave what it says it writes (``--out``, ``--params``, the ``export-c`` folder).
The part of a line after ``&&`` that is not energympc (``make -C c_nmpc run``) is left to
tests/test_export_c.py, which builds and runs the exported project.

Inline mentions in the prose (``energympc bench --battery-states``, ``energympc fit-battery LOG
--cells N``) describe measurements on data that is not shipped; they are checked to name a
command and options that exist.
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
from pathlib import Path

import pytest

from energympc.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: what a clone ships that the tour reads
SHIPPED = ("identification", "studies", "examples", "benchmarks", "tests/data")


def _tour_text(text: str) -> str:
    start = text.index("## A short tour")
    return text[start : text.index("\n## Architecture", start)]


def _table_rows(tour: str) -> list[str]:
    """The rows of the tour's table (the one headed "you want to | command")."""
    table = tour[tour.index("| you want to | command |") :].split("\n\n", 1)[0]
    return table.splitlines()[2:]


def tour_commands(text: str) -> list[str]:
    """The tour's ``energympc`` commands in README order: the table's code spans, then the shell
    blocks' lines (backslash continuations joined, ``#`` comments dropped)."""
    tour = _tour_text(text)
    commands = []
    for row in _table_rows(tour):
        spans = re.findall(r"`([^`]+)`", row.split(" | ")[-1])
        commands += [c for c in spans if c.startswith("energympc ")]
    for block in re.findall(r"```sh\n(.*?)```", tour, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                commands.append(" ".join(line.split()))
    return commands


def _energympc_part(command: str) -> list[str]:
    argv = shlex.split(command.split(" && ", 1)[0])
    assert argv[0] == "energympc", command
    return argv[1:]


COMMANDS = tour_commands(README.read_text(encoding="utf-8"))


def test_the_tour_is_read_from_the_readme():
    """Every row of the table gives a command, and every command is one energympc line."""
    tour = _tour_text(README.read_text(encoding="utf-8"))
    rows = _table_rows(tour)
    assert len(rows) >= 13
    for row in rows:
        assert "`energympc " in row.split(" | ")[-1], row
    assert len(COMMANDS) >= len(rows) + 5  # the table and the shell blocks after it
    subcommands = _subcommands()
    for command in COMMANDS:
        assert _energympc_part(command)[0] in subcommands, command
    # the files the old tour named and no clone has
    for missing in ("bench.csv", "flight.ulg", "flight.bin", "bench_3s.csv", "ref.csv"):
        assert not any(f" {missing}" in c for c in COMMANDS), missing


@pytest.fixture(scope="module")
def clone(tmp_path_factory):
    """A working folder with what a clone ships, shared by the tour's commands in order."""
    work = tmp_path_factory.mktemp("tour")
    for rel in SHIPPED:
        shutil.copytree(ROOT / rel, work / rel)
    return work


def _written(argv: list[str]) -> list[str]:
    """What the command says it writes: the values of --out and --params, export-c's folder."""
    paths = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a in ("--out", "--params")]
    if argv[0] == "export-c":
        paths.append(str(Path(argv[1]) / "Makefile"))
    return paths


@pytest.mark.parametrize("command", COMMANDS, ids=[f"{i:02d}" for i in range(len(COMMANDS))])
def test_tour_command_runs_as_written(command, clone, monkeypatch, capsys):
    monkeypatch.chdir(clone)
    argv = _energympc_part(command)
    rc = main(argv)
    out, err = capsys.readouterr()
    assert rc == 0, f"{command}: exit {rc}: {err.strip().splitlines()[-1:] or out[-300:]}"
    if "--json" in argv:
        assert isinstance(json.loads(out), dict), command
    for rel in _written(argv):
        p = clone / rel
        assert p.exists() and (p.is_file() or any(p.iterdir())), f"{command}: no {rel}"


def _subcommands() -> dict:
    parser = build_parser()
    (sub,) = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"]
    return sub.choices


def test_commands_named_in_the_prose_exist():
    """Every inline ``energympc CMD --option`` of the README names a command and its options."""
    subcommands = _subcommands()
    text = README.read_text(encoding="utf-8")
    spans = [" ".join(s.split()) for s in re.findall(r"`(energympc [a-z][^`]*)`", text)]
    assert len(spans) > 20
    for span in spans:
        words = span.split()
        assert words[1] in subcommands, span
        options = set(subcommands[words[1]]._option_string_actions)
        for w in words[2:]:
            if w.startswith("--"):
                assert w.split("=")[0] in options, f"{span}: {w} is not an option of {words[1]}"
