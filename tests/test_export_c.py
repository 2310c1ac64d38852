"""energympc export-c: the C99 project builds warning-free (-std=c99 -Wall -Wextra -Werror
-pedantic), its example flies the benchmark case to within 1 cm, and its CSV is the Python
controller's closed loop (the same C through the binding, the plant stepped by the simulator)
to 1e-9; cross-compiled for aarch64 and run under qemu-user, the same CSV to 1e-9. The
supervised controller's entry point, built from the exported files for x86-64 and for aarch64
(under qemu-user), replays flights of relocate_2m, yaw_90 and relocate_2m_wind with injected
latency, failed solves and NaN estimates: the commands, release times and modes to 1e-9; and
with the export's own config (ems_controller_defaults) a flight of the export's tuning."""

import shutil
import subprocess

import numpy as np
import pandas as pd
import pytest

from energympc.cli import main
from energympc.solvers.library import STRICT_FLAGS as STRICT
from energympc.vehicle.model import INPUT_NAMES, STATE_NAMES

COLS = ["t_s", *STATE_NAMES, *INPUT_NAMES, "current_a", "voltage_v"]
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    assert main(["export-c", str(d)]) == 0
    return d


@pytest.fixture(scope="module")
def x86_csv(project):
    build = subprocess.run(["make", "-C", str(project)], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr  # -Werror: any warning fails the build
    assert "warning" not in build.stderr.lower()
    _assert_supervisor_archive(project)
    run = subprocess.run(["./example_closed_loop", "x86.csv"], cwd=project, capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr  # 0: ended within 1 cm of the target
    return pd.read_csv(project / "x86.csv")


def _assert_supervisor_archive(d):
    """The supervisor's C parts, the battery check and the period's kernels among them, are in
    the built archive."""
    ar = subprocess.run(["ar", "t", str(d / "libenergympc_supervisor.a")], capture_output=True,
                        text=True)  # fmt: skip
    assert ar.returncode == 0, ar.stderr
    members = set(ar.stdout.split())
    for o in ("ems_supervisor.o", "ems_pid.o", "ems_shaping.o", "ems_delay.o", "ems_battery.o",
              "ems_battery_model.o", "ems_kernel_pre.o", "ems_kernel_post.o",
              "ems_controller.o", "energympc_controller_defaults.o"):  # fmt: skip
        assert o in members, o


def test_project_files_and_header(project):
    names = {p.name for p in project.iterdir()}
    for f in ("energympc_nmpc.h", "energympc_dims.h", "ems_model.c", "riccati.c", "qp.c",
              "rti.c", "ems_platform.c", "closed_loop.c", "example_closed_loop.c",
              "Makefile", "energympc_battery.h", "energympc_battery_dims.h", "ems_battery.c",
              "ems_battery_model.c"):  # fmt: skip
        assert f in names
    h = (project / "energympc_nmpc.h").read_text()
    tokens = ("EMS_OK", "EMS_MAX_ITER", "EMS_INFEASIBLE", "EMS_NONFINITE", "EMS_FACTORIZATION",
              "EMS_QP_MAX_ITER", "EMS_LINE_SEARCH", "ems_prepare", "ems_feedback",
              "ems_set_reference", "ems_set_clock", "ems_set_battery_limits")  # fmt: skip
    for token in tokens:
        assert token in h
    # the QP is reached only through its internal interface
    rti = (project / "rti.c").read_text()
    assert "emsqp_solve" in rti and "factorize(" not in rti
    # no allocation after init: the only allocations are ems_create's and emsqp_create's one
    # block; the core (riccati.c, qp.c, rti.c) makes no system call (time: the hook)
    for f, n in (("rti.c", 1), ("qp.c", 1), ("riccati.c", 0), ("closed_loop.c", 0)):
        assert (project / f).read_text().count("alloc(") == n, f
    for f in ("rti.c", "qp.c", "riccati.c"):
        src = (project / f).read_text()
        assert "clock_gettime" not in src and "<time.h>" not in src and "stdio" not in src, f


def test_example_flies_case_and_matches_python_loop(x86_csv):
    from energympc.bench.case import benchmark_case
    from energympc.control.nmpc import NMPCConfig, NMPCController
    from energympc.simulation import simulate
    from energympc.vehicle.parameters import load_params

    c = x86_csv
    target = np.array([0.0, 0.0, -1.0])
    err = np.linalg.norm(c[["pn_m", "pe_m", "pd_m"]].to_numpy()[-1] - target)
    assert err < 0.01 and len(c) == 601 and c["t_s"].iloc[-1] == pytest.approx(3.0)
    tilt0 = 2 * np.degrees(np.arcsin(abs(c["qy"].iloc[0])))
    assert tilt0 == pytest.approx(30.0)  # it did start tilted
    params = load_params()
    x0, ref = benchmark_case(params)
    ctrl = NMPCController(NMPCConfig.from_constraints(), params=params)
    py = simulate(ctrl, ref, 3.0, params, x0=x0).df
    assert np.max(np.abs(py[COLS].to_numpy() - c[COLS].to_numpy())) < 1e-9


@pytest.fixture(scope="module")
def arm_project(project, x86_csv, tmp_path_factory):
    """The project cross-built for aarch64 (static), and the cross compiler and qemu-user."""
    cc, qemu = shutil.which("aarch64-linux-gnu-gcc"), shutil.which("qemu-aarch64")
    if cc is None or qemu is None:
        pytest.skip("cross tools absent (.ci/run installs gcc-aarch64-linux-gnu, qemu-user)")
    d = tmp_path_factory.mktemp("arm") / "arm"
    shutil.copytree(project, d, ignore=shutil.ignore_patterns("*.o", "*.a", "example_closed_loop",
                                                              "example_ekf", "*.csv"))  # fmt: skip
    build = subprocess.run(["make", "-C", str(d), f"CC={cc}", "LDFLAGS=-static"],
                           capture_output=True, text=True)  # fmt: skip
    assert build.returncode == 0, build.stderr
    return d, cc, qemu


def test_aarch64_under_qemu_matches_x86(arm_project, x86_csv):
    d, cc, qemu = arm_project
    _assert_supervisor_archive(d)
    info = subprocess.run(["file", str(d / "example_closed_loop")], capture_output=True,
                          text=True)  # fmt: skip
    assert info.returncode != 0 or "aarch64" in info.stdout or "ARM" in info.stdout
    run = subprocess.run([qemu, "./example_closed_loop", "arm.csv"], cwd=d, capture_output=True,
                         text=True, timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    arm = pd.read_csv(d / "arm.csv")
    assert np.max(np.abs(arm[COLS].to_numpy() - x86_csv[COLS].to_numpy())) < 1e-9


def test_export_c_bad_params_file_is_input_error(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("mass_kg: [1, 2\n")
    assert main(["export-c", str(tmp_path / "out"), "--params", str(bad)]) == 2
    assert "bad.yaml" in capsys.readouterr().err


# ---- the supervised controller's entry point (ems_controller_step) -------------------------
REPLAYED = ("relocate_2m", "yaw_90", "relocate_2m_wind")
NMPC_OBJ = ("ems_model.o", "riccati.o", "qp.o", "rti.o", "ems_platform.o")


@pytest.fixture(scope="module")
def traces(tmp_path_factory):
    """Flights of the C entry point through its Python binding (the Python Supervisor's flights
    bit for bit: tests/test_controller_c.py), 30 ms latency spikes every 10th solve, a failed
    solve every 13th and a NaN estimate every 7th period injected, recorded for the replay
    (replay_controller.c)."""
    from energympc.control.nmpc import NMPCConfig, NMPCController
    from energympc.simulation import simulate
    from energympc.simulation.faults import FailingSolver, LatencySpikes, NonFiniteMeasurement
    from energympc.simulation.manoeuvres import get_manoeuvre
    from energympc.supervisor.build import build_nmpc
    from energympc.supervisor.compiled import build_compiled
    from energympc.vehicle.parameters import load_constraints, load_params

    params, constraints = load_params(), load_constraints()
    nmpc, d, out = build_nmpc(params, constraints), tmp_path_factory.mktemp("traces"), []
    # the last flight: the NMPC of the export's tuning, so that the export's own config
    # (ems_controller_defaults) replays it
    exported = NMPCController(NMPCConfig.from_constraints(), params=params)
    for name, primary in (*((n, nmpc) for n in REPLAYED), ("defaults", exported)):
        man = get_manoeuvre("relocate_2m" if name == "defaults" else name)
        faulty = FailingSolver(LatencySpikes(primary, extra_ms=30.0, every=10), every=13)
        sup = build_compiled(params, constraints, faulty)
        sup.record_trace()
        res = simulate(
            sup,
            man.reference(),
            man.duration_s,
            params,
            x0=man.x0(params),
            wind=man.wind_model(),
            measure=NonFiniteMeasurement(every=7),
            seed=1,
        )
        assert sup.deadline_misses > 0 and (res.controls["mode"] == "fallback").any()
        assert any(s["nmpc_status"] == "injected_solver_failure" for s in res.steps)
        sup.trace.write(d / f"{name}.cfg", d / f"{name}.bin")
        out.append((d / f"{name}.cfg", d / f"{name}.bin"))
    return out


def _replay(cmd, cwd, traces) -> None:
    """Each recorded flight replayed by the exported controller: the same commands, release
    times and modes (to 1e-9), the same reference requests."""
    for cfg, trace in traces:
        run = subprocess.run([*cmd, str(cfg), str(trace)], cwd=cwd, capture_output=True,
                             text=True, timeout=600)  # fmt: skip
        assert run.returncode == 0, run.stdout + run.stderr
        words = run.stdout.split()
        got = dict(zip(words[0::2], words[1::2], strict=True))
        assert int(got["periods"]) == 250, trace
        assert float(got["max_u_diff"]) <= 1e-9 and float(got["max_latency_diff"]) <= 1e-9, got
        assert got["mode_mismatches"] == "0" and got["reference_mismatches"] == "0", got


def _build_replay(d, cc, *extra):
    from energympc.solvers.library import _static

    (d / "replay_controller.c").write_text(_static("replay_controller.c"))
    build = subprocess.run([cc, *STRICT.split(), "-O2", *extra, "replay_controller.c",
                            "libenergympc_supervisor.a", *NMPC_OBJ, "-lm", "-o", "replay"],
                           cwd=d, capture_output=True, text=True)  # fmt: skip
    assert build.returncode == 0, build.stderr


def test_exported_controller_replays_the_flights(project, x86_csv, traces):
    _build_replay(project, "gcc")
    _replay(["./replay"], project, traces)
    _replay(["./replay"], project, [("defaults", traces[-1][1])])  # the export's config


def test_exported_controller_replays_the_flights_on_aarch64_under_qemu(arm_project, traces):
    d, cc, qemu = arm_project
    _build_replay(d, cc, "-static")
    _replay([qemu, "./replay"], d, traces[:-1])
    _replay([qemu, "./replay"], d, [("defaults", traces[-1][1])])
