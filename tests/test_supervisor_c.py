"""The supervisor's decision logic in C (ems_supervisor.c) called directly, not through
ModeMachine: transitions and re-arm hysteresis on scripted fault sequences, the blend's
weights, and the strict C99 build of the exported project's supervisor library."""

import ctypes
import re
import shutil
import subprocess

import numpy as np
import pytest

from energympc.solvers import supervisor_c
from energympc.solvers.library import STRICT_FLAGS

NMPC, FALLBACK, LANDED = range(3)
T = 0.02
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


class C:
    """ems_modes through its C entry points."""

    def __init__(self, rearm_after=3, blend_s=0.04, period_s=T, bumpless=False):
        self.lib = supervisor_c.functions()
        self.m = supervisor_c.ModesC()
        self.p = ctypes.addressof(self.m)
        self.lib.ems_modes_init(self.p, rearm_after, blend_s, period_s, bumpless)
        self.u = np.array([0.1, -0.1, 0.5, 0.0])
        self.out = np.zeros(4)
        self.entered = (ctypes.c_int * 2)()

    def update(self, t, n_faults, consistent=True, down=False):
        n = self.lib.ems_modes_update(self.p, t, n_faults, consistent, down, self.u.ctypes.data,
                                      ctypes.addressof(self.entered))  # fmt: skip
        self.last = n
        return [self.entered[k] for k in range(n)]

    def blend(self, t, u):
        u = np.ascontiguousarray(u, float)
        if self.lib.ems_modes_blend(self.p, t, u.ctypes.data, self.out.ctypes.data):
            return self.out.copy()
        return u


def test_the_same_period_fault_falls_back_and_each_fault_restarts_the_rearm_count():
    c = C(rearm_after=3)
    # faults per period: a fault at 1, healthy 2-3, a fault at 4 (count back to 0), healthy 5-7
    script = [0, 1, 0, 0, 2, 0, 0, 0, 0]
    modes, healthy = [], []
    for k, n in enumerate(script):
        c.update(k * T, n)
        modes.append(c.m.mode)
        healthy.append(c.m.healthy)
    assert modes == [NMPC, FALLBACK, FALLBACK, FALLBACK, FALLBACK, FALLBACK, FALLBACK, NMPC, NMPC]
    # re-armed on the third healthy period in a row, the count zeroed by the switch
    assert healthy == [0, 0, 1, 2, 0, 1, 2, 0, 0]
    assert c.m.t_switch == pytest.approx(7 * T)


def test_an_inconsistent_plan_restarts_the_count_and_is_read_only_in_fallback_without_faults():
    c = C(rearm_after=2)
    wants = c.lib.ems_modes_wants_plan
    assert not wants(c.p, 0)  # in nmpc: never read
    c.update(0.0, 1)
    assert not wants(c.p, 1) and wants(c.p, 0)
    c.update(T, 0, consistent=True)
    c.update(2 * T, 0, consistent=False)  # a healthy solve whose plan disagrees
    assert c.m.mode == FALLBACK and c.m.healthy == 0
    # not told whether the plan is consistent: asks for it (-1) and changes nothing
    before = (c.m.mode, c.m.healthy)
    assert c.update(2.5 * T, 0, consistent=-1) == [] and c.last == -1
    assert (c.m.mode, c.m.healthy) == before
    # while in nmpc the value passed is ignored: an "inconsistent" plan does not fall back
    c.update(3 * T, 0)
    assert c.update(4 * T, 0) == [NMPC]
    assert c.update(5 * T, 0, consistent=False) == [] and c.m.mode == NMPC


def test_touchdown_is_entered_from_any_mode_once_and_is_final():
    c = C(rearm_after=1)
    assert c.update(0.0, 1) == [FALLBACK]
    # re-arm and touchdown in one period: both entered, in that order
    assert c.update(T, 0, consistent=True, down=True) == [NMPC, LANDED]
    for k in range(2, 6):  # faults and more touchdowns on the ground change nothing
        assert c.update(k * T, k % 2, down=True) == [] and c.m.mode == LANDED


def test_blend_weights_fall_linearly_to_zero_and_end_for_good():
    c = C(blend_s=0.06, bumpless=False)
    c.update(1.0, 1)
    u_new = np.array([0.0, 0.2, 0.9, 0.1])
    a = []
    for k in range(6):
        out = c.blend(1.0 + k * T, u_new)
        a.append((out[2] - u_new[2]) / (c.u[2] - u_new[2]))
        np.testing.assert_allclose(out, a[-1] * c.u + (1 - a[-1]) * u_new, rtol=0, atol=1e-15)
    # a = 1 - (k T + T) / (blend_s + T): 3/4, 1/2, 1/4, then the last command is gone
    assert a == pytest.approx([0.75, 0.5, 0.25, 0.0, 0.0, 0.0], abs=1e-12)
    assert c.m.blending == 0
    # a time within the blend again (a clock going back) does not bring the blend back
    assert np.array_equal(c.blend(1.0, u_new), u_new) and c.m.blending == 0


def test_a_bumpless_fallback_is_not_blended_the_rearm_is():
    c = C(rearm_after=1, bumpless=True)
    c.update(0.0, 1)
    u = np.array([0.0, 0.0, 0.7, 0.0])
    assert c.m.blending == 0 and np.array_equal(c.blend(0.0, u), u)
    c.update(T, 0)  # re-armed: into the NMPC from the PID's last command
    assert c.m.blending == 1 and not np.allclose(c.blend(T, u), u)


def test_zero_blend_time_passes_the_command_through():
    c = C(blend_s=0.0)
    c.update(0.0, 1)
    u = np.array([0.3, 0.3, 0.3, 0.3])
    assert c.lib.ems_modes_blend(c.p, 0.0, u.ctypes.data, c.out.ctypes.data) == 0


def test_supervisor_c_builds_strictly_alone_and_calls_nothing(tmp_path):
    for name, text in supervisor_c.project_files().items():
        (tmp_path / name).write_text(text)
    src = (tmp_path / "ems_supervisor.c").read_text()
    # no allocation, no I/O, no clock: the decision logic only
    assert not re.search(r"\b(malloc|calloc|realloc|free|printf|fopen|clock_gettime)\b", src)
    assert re.findall(r"#include <(\w+)\.h>", src) == ["math"]  # for HUGE_VAL only
    build = subprocess.run(["gcc", *STRICT_FLAGS.split(), "-c", "ems_supervisor.c"],
                           cwd=tmp_path, capture_output=True, text=True)  # fmt: skip
    assert build.returncode == 0 and not build.stderr, build.stderr


def test_exported_project_builds_the_supervisor_library(tmp_path):
    from energympc.cli import main

    assert main(["export-c", str(tmp_path)]) == 0
    assert (tmp_path / "ems_supervisor.c").exists()
    assert "libenergympc_supervisor.a" in (tmp_path / "Makefile").read_text().split("all:")[1]
    build = subprocess.run(["make", "-C", str(tmp_path), "libenergympc_supervisor.a"],
                           capture_output=True, text=True)  # fmt: skip
    assert build.returncode == 0, build.stderr
    assert "-Werror" in build.stdout and (tmp_path / "libenergympc_supervisor.a").exists()
    cc = shutil.which("aarch64-linux-gnu-gcc")
    if cc is None:
        pytest.skip("no aarch64 cross compiler (.ci/run installs gcc-aarch64-linux-gnu)")
    arm = tmp_path / "arm"
    shutil.copytree(tmp_path, arm, ignore=shutil.ignore_patterns("*.o", "*.a", "arm"))
    build = subprocess.run(["make", "-C", str(arm), f"CC={cc}", "libenergympc_supervisor.a"],
                           capture_output=True, text=True)  # fmt: skip
    assert build.returncode == 0, build.stderr


def primary_check(deadline_ms=16.0, z_max_m=-0.1, max_tilt_deg=80.0, tol=1e-6):
    c = supervisor_c.PrimaryCheckC()
    c.deadline_ms, c.z_max_m, c.plan_max_tilt_deg = deadline_ms, z_max_m, max_tilt_deg
    c.lo_tol[:] = [-1.0 - tol, -1.0 - tol, 0.0 - tol, -1.0 - tol]
    c.hi_tol[:] = [1.0 + tol] * 4
    lib = supervisor_c.functions()

    def check(elapsed_ms, u=(0.0, 0.0, 0.5, 0.0), solver_ok=True, plan=3, z=-1.0, tilt=0.1):
        buf = None if u is None else np.ascontiguousarray(u, float)
        ptr = None if buf is None else buf.ctypes.data
        bits = lib.ems_check_primary(ctypes.addressof(c), elapsed_ms, solver_ok, ptr, plan, z, tilt)
        return [name for bit, name in supervisor_c.FAULTS if bits & bit]

    return check


def test_primary_check_thresholds():
    check = primary_check()
    assert check(16.0) == [] and check(16.000001) == ["deadline_miss"]
    assert check(1.0, solver_ok=False) == ["solver"]
    # the bounds widened by bound_tol: just inside passes, just outside is a violation
    assert check(1.0, u=(1.0 + 0.9e-6, 0, 0.5, 0)) == []
    assert check(1.0, u=(1.0 + 1.1e-6, 0, 0.5, 0)) == ["bound_violation"]
    # a non-finite command is that, not also a violation; so is one of another size
    assert check(1.0, u=(np.nan, 5.0, 0.5, 0)) == ["nonfinite_command"]
    assert check(1.0, u=None) == ["nonfinite_command"]
    # the plan: 5 cm above z_max (NED: z > z_max + 0.05), or tilted over the limit
    assert check(1.0, z=-0.05 - 1e-9) == [] and check(1.0, z=-0.05 + 1e-9) == [
        "plan_out_of_envelope"
    ]
    assert check(1.0, tilt=np.radians(80.0) * (1 - 1e-12)) == []
    assert check(1.0, tilt=np.radians(80.0) * (1 + 1e-12)) == ["plan_out_of_envelope"]
    assert check(1.0, plan=supervisor_c.PLAN_NONFINITE, z=99.0) == ["nonfinite_plan"]
    for plan in (supervisor_c.PLAN_NONE, supervisor_c.PLAN_EMPTY):  # nothing to check
        assert check(1.0, plan=plan, z=99.0, tilt=3.0) == []
    assert check(20.0, u=None, solver_ok=False, plan=supervisor_c.PLAN_NONFINITE) == [
        "deadline_miss", "solver", "nonfinite_command", "nonfinite_plan"]  # fmt: skip


def consistent(t1, p1, t0, p0, tol):
    t1, p1, t0, p0 = (np.ascontiguousarray(a, float) for a in (t1, p1, t0, p0))
    return supervisor_c.functions().ems_plan_consistent(
        t1.ctypes.data, p1.ctypes.data, t1.size, t0.ctypes.data, p0.ctypes.data, t0.size, tol
    )


def test_plan_consistency_on_the_overlap():
    t = np.linspace(0.0, 1.0, 21)
    line = np.outer(t, [1.0, -0.5, 0.2])  # a straight flight: linear interpolation is exact
    assert consistent(t, line, t, line, 1e-12) == 1
    # the next plan starts one period later on a coarser grid, same trajectory
    t_next = np.linspace(0.02, 1.02, 11)
    assert consistent(t_next, np.outer(t_next, [1.0, -0.5, 0.2]), t, line, 1e-12) == 1
    # shifted sideways by 0.1 m: agrees within 0.11 m, not within 0.09 m
    shifted = line + [0.0, 0.1, 0.0]
    assert consistent(t_next, np.outer(t_next, [1.0, -0.5, 0.2]) + [0, 0.1, 0], t, line, 0.11)
    assert not consistent(t, shifted, t, line, 0.09)
    # only the overlap counts: diverging after the previous plan's end is not compared
    late = np.linspace(0.5, 1.5, 11)
    p_late = np.outer(late, [1.0, -0.5, 0.2])
    p_late[late > 1.0] += 5.0
    assert consistent(late, p_late, t, line, 1e-9) == 1
    # no overlap (or a single instant) is not consistent
    assert consistent(t + 1.0, line, t, line, 10.0) == 0
    assert consistent(np.array([1.0]), line[:1], t, line, 10.0) == 0
