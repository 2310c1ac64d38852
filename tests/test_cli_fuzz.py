"""CLI fuzz suite: every sub-command, random argument vectors from its own argparse definition.

Each case builds an argument vector for one sub-command from the parser itself (so commands
added later are fuzzed without touching this file): every option is absent or present, with a
value drawn from valid values, extreme numbers (0, negative, nan, inf, 1e308), junk text, output
folders that cannot be written or are existing files, and input files that are valid, truncated,
random, empty, missing, a folder or under /proc (YAML parameter/constraints/manoeuvre/sweep/
experiment files, bench CSV, reference CSV, ULog, DataFlash). The case runs ``energympc.cli.main``
in-process in a fresh working folder and must end with

- exit 0, or exit 2 with exactly one line on stderr (and no warning), never a traceback;
- nothing half-written: after an exit 2 the working folder (inputs, outputs) is exactly as before,
  and no case leaves a temporary file behind.

Expensive work is made cheap after validation, never instead of it (:func:`cheap_runs`):

- the simulator runs at most 0.1 s of the requested duration, once the full duration has passed
  the resource check; and only in one case of ``REAL_RUN_EVERY`` (chosen by a hash of the
  argument vector, so deterministic): the others stop there with :class:`Validated`;
- the NMPC is built once per configuration in the session and handed out again with its
  configuration restored;
- a run's PNG plots are written as small files (atomically, like the real ones) without
  matplotlib;
- the Pareto sweep, the robustness runs, the benchmark, the C export, the convex bound, the
  endurance integrations and the PyBaMM cross-check stop with :class:`Validated` once their
  inputs have been checked (every input check happens before
  those calls). A case ending in ``Validated`` counts as a pass of validation.

How the cases are counted: ``test_fuzz_subcommand`` runs ``EXAMPLES_PER_COMMAND`` hypothesis
examples for every sub-command (``max(2000 // n_commands + 1, 150)``, so at least 2,000 over the
current 9 commands, more as commands are added), derandomised (deterministic in CI); the
corrupted-input test and the named cases of issue 12 come on top.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gzip
import io
import json
import os
import random
import shutil
import struct
import tempfile
import warnings
import zlib
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import energympc  # noqa: E402
from energympc.cli import build_parser, main  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(energympc.__file__).parent / "data"


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


COMMANDS = _subcommands()
EXAMPLES_PER_COMMAND = int(os.environ.get("ENERGYMPC_FUZZ_EXAMPLES", 0)) or max(
    2000 // len(COMMANDS) + 1, 150
)


class Validated(Exception):
    """Raised in place of an expensive computation, once its inputs have been validated."""


# ---- the files a case can point at --------------------------------------------------------
def _bench_csv() -> str:
    return (DATA / "current_tyto.csv").read_text()


VALID = {  # kind -> (file name, text or bytes) of a valid input
    "params": ("tvc2.yaml", lambda: (DATA / "tvc2.yaml").read_text()),
    "constraints": ("constraints.yaml", lambda: (DATA / "constraints.yaml").read_text()),
    "manoeuvres": ("manoeuvres.yaml", lambda: (DATA / "manoeuvres.yaml").read_text()),
    "sweep": ("sweep.yaml", lambda: "manoeuvres: [hover]\npoints: 3\nmethod: weights\n"),
    "experiment": (
        "delay.yaml",
        lambda: (ROOT / "identification/experiments/delay.yaml").read_text(),
    ),  # fmt: skip
    "bench": ("bench.csv", _bench_csv),
    "reference": ("ref.csv", lambda: "t,x,y,z,yaw\n0,0,0,-1,0\n1,0.5,0,-1,0\n2,1,0,-1.2,0.1\n"),
    # ULog: the file magic, version 1, a timestamp, then a truncated definition section
    "ulog": (
        "log.ulg",
        lambda: (
            b"ULog\x01\x12\x35\x01" + struct.pack("<Q", 123456) + b"\x10\x00B\x01\x00" + b"\x00" * 7
        ),
    ),  # fmt: skip
    # DataFlash (ArduPilot .bin): FMT messages start 0xA3 0x95 0x80
    "dataflash": (
        "log.bin",
        lambda: bytes([0xA3, 0x95, 0x80, 0x80, 89]) + b"FMT\x00BBnNZ" + b"\x00" * 40,
    ),  # fmt: skip
}
INPUT_KINDS = {  # option dest -> the kinds of file it reads
    "params": ("params",),
    "base": ("params",),
    "constraints": ("constraints",),
    "manoeuvres": ("manoeuvres",),
    "sweep": ("sweep",),
    "experiments": ("experiment",),
    "bench": ("bench",),
    "file": ("bench", "ulog", "dataflash"),
    "reference": ("reference",),
}
# Found by this suite in files its author may not change (another branch owns energympc/io/):
# the (input kind, corruption) pairs are xfail(strict) in test_corrupted_inputs (so the fix
# shows up as an XPASS that fails the run: then delete the entry) and left out of the random
# cases meanwhile.
KNOWN_BUGS: dict = {}  # (kind, corruption) -> (what, the seeds that show it); now empty:
# the ragged-row ParserError of io/tyto.py this suite found is fixed on main
CORRUPTIONS = ("valid", "truncated", "random_text", "random_bytes", "empty", "missing", "folder",
               "proc", "nan_cells", "gzip_garbage")  # fmt: skip
OUT_KINDS = ("new", "nested", "existing_dir", "existing_file", "under_file", "proc", "sys",
             "long_name", "empty")  # fmt: skip
NUMBERS = ("0", "-0", "-1", "-1e308", "1e308", "nan", "-nan", "inf", "-inf", "1e-308", "0.5",
           "1", "2", "3", "5", "10", "0.02", "200", "50", "1e9", "abc", "", "1,5",
           "0x10")  # fmt: skip
INTS = ("0", "-1", "1", "2", "3", "5", "10", "1000000000", "99999999999999999999", "1.5", "x")
TEXT = st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=12)


class InFile:
    def __init__(self, kind: str, corruption: str, seed: int):
        self.kind, self.corruption, self.seed = kind, corruption, seed

    def __repr__(self):
        return f"<{self.kind}:{self.corruption}:{self.seed}>"

    def make(self, ws: Path, i: int) -> str:
        name, content = VALID[self.kind]
        path = ws / "inputs" / f"{i}_{name}"
        rng = random.Random(self.seed)
        c = self.corruption
        if c == "missing":
            return str(path)
        if c == "proc":
            return f"/proc/energympc-none/{name}"
        if c == "folder":
            path.mkdir(parents=True)
            return str(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        data = content()
        data = data.encode() if isinstance(data, str) else data
        if c == "truncated":
            data = data[: rng.randrange(0, max(len(data), 1))]
        elif c == "random_text":
            alphabet = "abc:-[]{},.0123456789 \n\t#'\"!&*|>nanINF"
            data = "".join(rng.choice(alphabet) for _ in range(rng.randrange(1, 300))).encode()
        elif c == "random_bytes":
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        elif c == "empty":
            data = b""
        elif c == "nan_cells":  # numbers replaced by nan / inf / 1e308 / text
            out = []
            for tok in data.decode(errors="replace").split(","):
                if rng.random() < 0.3:
                    tok = rng.choice(["nan", "inf", "-inf", "1e308", "-1e308", "x", ""])
                out.append(tok)
            data = ",".join(out).encode()
        elif c == "gzip_garbage":
            data = gzip.compress(data)[: rng.randrange(1, 40)]
        path.write_bytes(data)
        return str(path)


class OutPath:
    def __init__(self, kind: str):
        self.kind = kind

    def __repr__(self):
        return f"<out:{self.kind}>"

    def make(self, ws: Path, i: int) -> str:
        k = self.kind
        if k == "new":
            return str(ws / f"out{i}")
        if k == "nested":
            return str(ws / f"a{i}" / "b" / "c")
        if k == "existing_dir":
            (ws / f"dir{i}").mkdir(exist_ok=True)
            (ws / f"dir{i}" / "keep.txt").write_text("keep")
            return str(ws / f"dir{i}")
        if k == "existing_file":
            (ws / f"file{i}.yaml").write_text("keep: me\n")
            return str(ws / f"file{i}.yaml")
        if k == "under_file":
            (ws / f"file{i}").write_text("keep")
            return str(ws / f"file{i}" / "sub")
        if k == "proc":
            return "/proc/x"
        if k == "sys":
            return "/sys/energympc-x/y"
        if k == "long_name":
            return str(ws / ("n" * 300))
        return ""


def _value(action: argparse.Action, command: str):
    """Strategy for the value(s) of one option, from its type, choices and destination."""
    dest, t = action.dest, action.type
    name = getattr(t, "__name__", "")
    if action.choices:
        v = st.one_of(st.sampled_from([str(c) for c in action.choices]), TEXT)
    elif dest in ("out", "emit_c") or action.metavar == "DIR":
        v = st.builds(OutPath, st.sampled_from(OUT_KINDS))
    elif dest in INPUT_KINDS or action.metavar in ("FILE", "CSV", "EXPERIMENT"):
        kinds = INPUT_KINDS.get(dest, tuple(VALID))
        v = st.builds(InFile, st.sampled_from(kinds), st.sampled_from(CORRUPTIONS),
                      st.integers(0, 2**16)).filter(
            lambda f: (f.kind, f.corruption) not in KNOWN_BUGS)  # fmt: skip
        if dest == "params" and command in ("fit-current", "identify"):
            v = st.one_of(v, st.builds(OutPath, st.sampled_from(OUT_KINDS)))  # an output file
    elif t is int or "int" in name:
        v = st.one_of(st.sampled_from(INTS), st.integers(-10, 10).map(str))
    elif t is float or "float" in name or name == "_fraction":
        v = st.one_of(st.sampled_from(NUMBERS),
                      st.floats(allow_nan=True, allow_infinity=True).map(repr))  # fmt: skip
    elif dest in ("manoeuvre",):
        v = st.one_of(st.sampled_from(["hover", "relocate_2m", "climb_1m", "nope"]), TEXT)
    elif dest == "mismatch":
        v = st.one_of(st.sampled_from(["mass=1.2", "mass=nan", "inertia=-1", "thrust=1e308",
                                       "x=1", "mass", "mass=1.1,inertia=0.9"]), TEXT)  # fmt: skip
    elif dest == "executor":
        v = st.one_of(st.sampled_from(["local", "serial", "dask-local", "nope"]), TEXT)
    elif dest == "controller":
        v = st.one_of(st.sampled_from(["pid", "nmpc", "supervised", "x"]), TEXT)
    else:
        v = TEXT
    n = action.nargs
    if isinstance(n, int) and n > 1:
        return st.lists(v, min_size=n, max_size=n)
    if n in ("+", "*"):
        return st.lists(v, min_size=1, max_size=3)
    return v.map(lambda x: [x])


def argv_strategy(name: str, sp: argparse.ArgumentParser):
    parts = []
    for a in sp._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        if not a.option_strings:  # positional: present almost always
            parts.append(st.one_of(_value(a, name), _value(a, name), st.just([])))
            continue
        flag = st.sampled_from(a.option_strings)
        if a.nargs == 0:
            body = flag.map(lambda f: [f])
        else:
            body = st.tuples(flag, _value(a, name)).map(lambda fv: [fv[0], *fv[1]])
        # about three options per vector, whatever the command's size: deep enough to pass
        # argparse often, varied enough to combine options
        skip = max(2, len(sp._actions) // 3)
        parts.append(st.one_of(*([st.just([])] * skip), body))
    junk = st.one_of(st.just([]), st.just([]), st.just([]), st.lists(TEXT, max_size=2))
    return st.tuples(st.permutations(parts).flatmap(lambda ps: st.tuples(*ps)), junk).map(
        lambda pj: [name] + [x for p in pj[0] for x in p] + pj[1]
    )


# ---- running one case -----------------------------------------------------------------------
_NMPCS: dict = {}  # NMPCs built in this session (see cheap_runs)
REAL_RUN_EVERY = 4
_REAL_RUN = [True]  # does the current case fly its closed loop (see run_case)?


@contextlib.contextmanager
def cheap_runs():
    """Expensive calls made cheap after validation (see the module docstring)."""
    import energympc.report.plots as plots
    import energympc.simulation as sim
    import energympc.studies.bound as bound
    import energympc.studies.executors as ex
    import energympc.studies.sweep as sweep
    import energympc.supervisor.build as builders
    from energympc.limits import check_run_size
    from energympc.vehicle.model import param_vector

    orig_sim = sim.simulate
    orig_build_nmpc = builders.build_nmpc

    def short_simulate(controller, reference, duration_s, *a, **k):
        check_run_size(duration_s, k.get("plant_rate_hz", 200.0), k.get("control_rate_hz", 50.0))
        if not _REAL_RUN[0]:
            raise Validated
        return orig_sim(controller, reference, min(duration_s, 0.1), *a, **k)

    def stop(*a, **k):
        raise Validated

    nmpcs = _NMPCS

    def reused_nmpc(params, constraints, *, solver="embedded", mode="rti", **overrides):
        """The NMPC of ``build_nmpc``, built once per (model, constraints, solver, mode,
        overrides) in the session and handed out again with its configuration restored
        (``update_tuning`` with every field of the original one; the simulator resets it)."""
        key = (
            param_vector(params).tobytes(),
            json.dumps(constraints.data, sort_keys=True, default=repr),
            solver,
            mode,
            json.dumps(overrides, sort_keys=True, default=repr),
        )
        if key not in nmpcs:
            ctrl = orig_build_nmpc(params, constraints, solver=solver, mode=mode, **overrides)
            nmpcs[key] = (
                ctrl,
                {f.name: getattr(ctrl.cfg, f.name) for f in dataclasses.fields(ctrl.cfg)},
            )
        ctrl, fields = nmpcs[key]
        ctrl.update_tuning(**fields)
        ctrl.reset(None)
        return ctrl

    def quick_plots(result, out_dir, capacity_ah=None, prefix="", title=""):
        """The run plots' files, written atomically as the real ones are, without matplotlib."""
        from energympc.io.atomic import write_text

        return [write_text(Path(out_dir) / f"{prefix}{k}.png", f"{len(result.df)} rows\n")
                for k in ("states", "inputs", "current", "soc")]  # fmt: skip

    patches = [(sim, "simulate", short_simulate), (sweep, "_sweep", stop),
               (sweep, "controller_for", lambda *a, **k: None), (ex, "run_tasks", stop),
               (ex, "executor_session", lambda *a, **k: contextlib.nullcontext()),
               (bound, "solve_bound", stop), (plots, "save_run_plots", quick_plots),
               (builders, "build_nmpc", reused_nmpc)]  # fmt: skip
    try:
        import energympc.bench.peers as peers
        import energympc.commands.bench as bench

        # the benchmarks themselves, once their options are parsed: minutes each (a fuzzed
        # --peers ran acados's whole sweep)
        patches += [(bench, "run_bench", stop), (bench, "state_count_section", stop),
                    (bench, "instructions_section", stop),
                    (peers, "run_peer_case", stop)]  # fmt: skip
    except ImportError:  # pragma: no cover
        pass
    try:
        import energympc.solvers.embedded as emb

        patches.append((emb, "export_c", stop))
    except ImportError:  # pragma: no cover
        pass
    # the endurance integrations, the PyBaMM cross-check and the C export: after their inputs
    # were checked (the SOC and reserve checks run first in every endurance entry point)
    # and the open-loop optimum's NLP, once the command checked its options (a fuzzed
    # `optimum --nodes 900` built and solved a 900-interval NLP: two minutes of the suite)
    import energympc.bench.export as export
    import energympc.studies.endurance as endurance
    import energympc.studies.optimum as optimum
    import energympc.validation.pybamm_reference as pybamm_ref

    patches += [(endurance, "_steady", stop), (endurance, "simulated_hover_endurance", stop),
                (pybamm_ref, "validate_against_pybamm", stop),
                (optimum, "OptimumNLP", stop), (optimum, "solve_optimum", stop),
                (export, "export_project", stop)]  # fmt: skip
    patches += _link_patches(stop)
    saved = [(m, n, getattr(m, n)) for m, n, _ in patches if hasattr(m, n)]
    for m, n, f in patches:
        if hasattr(m, n):
            setattr(m, n, f)
    try:
        yield
    finally:
        for m, n, f in saved:
            setattr(m, n, f)


def _link_patches(stop) -> list:
    """fly and sitl stop once their options and files are checked: the link itself waits for
    a peer in real time (and may change the process's scheduling)."""
    import energympc.link.fly as link_fly
    import energympc.link.sitl as link_sitl

    return [(link_fly, "run_flight", stop), (link_sitl, "run_vehicle", stop)]


def _snapshot(ws: Path) -> dict:
    out = {}
    for p in sorted(ws.rglob("*")):
        rel = str(p.relative_to(ws))
        if p.is_dir():
            out[rel] = "dir"
        else:
            out[rel] = (p.stat().st_size, p.read_bytes()[:4096])
    return out


_SHOWN = (UserWarning, RuntimeWarning, SyntaxWarning, UnicodeWarning, BytesWarning, FutureWarning)


def run_case(argv_spec: list, real_run: bool = False) -> tuple[int | str, str, str]:
    """Run one argument vector in a fresh working folder; checks the contract; returns
    (exit status or 'validated', stdout, stderr)."""
    ws = Path(tempfile.mkdtemp(prefix="energympc-fuzz-"))
    cwd = os.getcwd()
    try:
        argv = [a.make(ws, i) if hasattr(a, "make") else a for i, a in enumerate(argv_spec)]
        _REAL_RUN[0] = zlib.crc32(repr(argv_spec).encode()) % REAL_RUN_EVERY == 0 or real_run
        before = _snapshot(ws)
        out, err = io.StringIO(), io.StringIO()
        os.chdir(ws)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
                warnings.catch_warnings(record=True) as caught, cheap_runs():  # fmt: skip
            warnings.simplefilter("always")
            try:
                code = main(argv)
            except SystemExit as e:  # argparse (usage errors, --help, --version)
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
            except Validated:
                code = "validated"
        os.chdir(cwd)
        so, se = out.getvalue(), err.getvalue()
        where = f"argv={argv!r}\nstderr={se!r}"
        assert "Traceback" not in se and "Traceback" not in so, where
        assert code in (0, 2, "validated"), where
        shown = [w for w in caught if issubclass(w.category, _SHOWN)]
        leftovers = [p for p in ws.rglob("*") if p.name.endswith(".tmp")
                     or p.name.startswith(".energympc-probe-")]  # fmt: skip
        assert not leftovers, f"{where}\nleft behind: {leftovers}"
        if code == 2:
            lines = se.strip("\n").splitlines()
            assert len(lines) == 1 and lines[0].strip(), where
            assert not shown, f"{where}\nwarnings: {[str(w.message) for w in shown]}"
            assert _snapshot(ws) == before, f"{where}\nthe working folder changed on exit 2"
        return code, so, se
    finally:
        os.chdir(cwd)
        shutil.rmtree(ws, ignore_errors=True)


FUZZ = settings(max_examples=EXAMPLES_PER_COMMAND, derandomize=True, deadline=None,
                database=None, suppress_health_check=list(HealthCheck))  # fmt: skip


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_fuzz_subcommand(name):
    @FUZZ
    @given(argv_strategy(name, COMMANDS[name]))
    def case(argv):
        run_case(argv)

    case()


# ---- corrupted inputs, every kind, systematically ------------------------------------------
def _input_cases():
    base = {"params": ["bound", "--manoeuvre", "hover", "--params"],
            "constraints": ["simulate", "--duration", "0.05", "--constraints"],
            "manoeuvres": ["simulate", "--duration", "0.05", "--manoeuvres"],
            "sweep": ["pareto", "--sweep"],
            "experiment": ["identify"],
            "bench": ["fit-current"],
            "ulog": ["fit-current"],
            "dataflash": ["fit-current"],
            "reference": ["run", "--duration", "0.05", "--no-report", "--reference"]}  # fmt: skip
    for kind, prefix in base.items():
        for corruption in CORRUPTIONS:
            for seed in range(3 if corruption in ("truncated", "random_text", "random_bytes",
                                                  "nan_cells") else 1):  # fmt: skip
                marks = ()
                what, seeds = KNOWN_BUGS.get((kind, corruption), (None, ()))
                if seed in seeds:
                    marks = pytest.mark.xfail(strict=True, reason=what)
                yield pytest.param(prefix, InFile(kind, corruption, seed), marks=marks,
                                   id=f"{kind}-{corruption}-{seed}")  # fmt: skip


@pytest.mark.parametrize("prefix, infile", list(_input_cases()))
def test_corrupted_inputs(prefix, infile):
    run_case([*prefix, infile], real_run=True)


# ---- the three inputs named in issue 12 -------------------------------------------------------
@pytest.mark.parametrize(
    "argv, expect",
    [
        (["simulate", "--duration", "1e9"], "the limit is"),
        (["pareto", "--manoeuvre", "hover", "--out", "/proc/x"], "/proc/x"),
        (["simulate", "--duration", "0.1", "--out", "/proc/x/run"], "/proc/x/run"),
        (["simulate", "--duration", "0.1", "--out", OutPath("under_file")], "cannot write"),
        (["run", "--duration", "1e9"], "the limit is"),
        (["robustness", "--runs", "1000000000"], "limit"),
        (["simulate", "--plant-rate", "1e308", "--control-rate", "1e308"], "the limit is"),
    ],
)
def test_named_cases(argv, expect):
    code, _, err = run_case(argv, real_run=True)
    assert code == 2 and expect in err


@pytest.mark.parametrize("command", ["simulate", "run"])
def test_a_valid_run_exits_0_and_writes_everything(command):
    """The harness itself: a valid vector passes (and its outputs are complete)."""
    code, out, _ = run_case([command, "--duration", "0.1", "--out", OutPath("new"), "--json"],
                            real_run=True)  # fmt: skip
    assert code == 0 and '"duration_s"' in out
