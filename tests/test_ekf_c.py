"""Issue 19, Build 6: the battery EKF in C (energympc/solvers/ems_ekf.c through
energympc.solvers.ekf_c) is the Python BatteryEKF to 1e-9 at every sample, on seeded simulated
draws made harder by dropouts, out-of-order, duplicate and non-finite samples and a start under
load.

Agreement, per sample: |c - py| <= 1e-9 max(1, |py|) for SOC, every state, the SOC std, the
innovation and its std and the resting voltage; |P_c - P_py|_ij <= 1e-9 sqrt(P_ii P_jj) for the
covariance (each entry against the scale of its row and column: an absolute bound would pass
any tiny entry, a relative one fails on entries that are zero but for rounding).

Two checks. The port: at every sample the C update starts from the Python filter's state (x, P,
the learnt walk rate, the excitation window), so every update is checked on its own: 1e-9. The
free run: both filters on their own over the whole draw. There, rounding differences (numpy's
BLAS sums in another order, with FMA) are amplified where the filter itself is ill-conditioned
(a Gauss-Newton voltage correction that has not settled after its 8 iterations, SOC uncertain
by 30 %): the Python filter moves by as much when one input is changed by one ulp. The free run
is held to 1e-9 plus 4x that sensitivity of the reference, measured on the same draw."""

from __future__ import annotations

import math
import shutil
import subprocess
from functools import lru_cache

import numpy as np
import pandas as pd
import pytest

from energympc.battery import BatteryParams
from energympc.estimation import BatteryEKF
from energympc.estimation.model import state_names
from energympc.simulation.battery_draws import battery_draw, hover_current_a
from energympc.vehicle.parameters import load_params

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
TOL = 1e-9
SCALARS = ("soc_pct", "soc_std_pct", "r0_scale", "capacity_scale", "current_bias_a",
           "innovation_v", "innovation_std_v", "resting_voltage_v")  # fmt: skip


@lru_cache(maxsize=1)
def _setup():
    p = load_params()
    return BatteryParams.from_params(p), hover_current_a(p)


def hard_samples(samples: pd.DataFrame, seed: int, *, under_load: bool) -> pd.DataFrame:
    """``samples`` (t_s, voltage_v, current_a) with three dropouts of 2-20 s, 2 % of neighbours
    swapped (out of order), 1 % repeated (duplicates), three NaN voltages and, ``under_load``,
    the rest before take-off cut off (the first sample is at the hover current)."""
    rng = np.random.default_rng(1000 + seed)
    s = samples[["t_s", "voltage_v", "current_a"]].copy()
    if under_load:
        s = s[s["t_s"] >= 12.0]
    t_end = float(s["t_s"].iloc[-1])
    for _ in range(3):
        a = rng.uniform(20.0, t_end - 30.0)
        s = s[(s["t_s"] < a) | (s["t_s"] > a + rng.uniform(2.0, 20.0))]
    rows = s.to_numpy().copy()
    for k in rng.choice(np.arange(1, len(rows) - 1), size=len(rows) // 50, replace=False):
        rows[[k, k + 1]] = rows[[k + 1, k]]
    dup = np.sort(rng.choice(len(rows), size=len(rows) // 100, replace=False))
    rows = np.insert(rows, dup, rows[dup], axis=0)
    rows[rng.choice(np.arange(5, len(rows)), size=3, replace=False), 1] = math.nan
    return pd.DataFrame(rows, columns=["t_s", "voltage_v", "current_a"])


def _compare(a, b, worst: dict) -> None:
    """Record the errors of the C estimate ``b`` against the Python one ``a`` in ``worst``."""
    assert (a.accepted, a.reason, a.t_s) == (b.accepted, b.reason, b.t_s)
    for k in SCALARS:
        pa, pb = getattr(a, k), getattr(b, k)
        assert math.isnan(pa) == math.isnan(pb), k
        if not math.isnan(pa):
            worst[k] = max(worst.get(k, 0.0), abs(pb - pa) / max(1.0, abs(pa)))
    assert len(a.v_rc_v) == len(b.v_rc_v)
    for i, (va, vb) in enumerate(zip(a.v_rc_v, b.v_rc_v, strict=True)):
        worst[f"v_rc{i + 1}_v"] = max(worst.get(f"v_rc{i + 1}_v", 0.0), abs(vb - va))
    if a.covariance is None:
        assert b.covariance is None
        return
    d = np.sqrt(np.diag(a.covariance))
    err = np.abs(b.covariance - a.covariance) / np.outer(d, d)
    worst["covariance"] = max(worst.get("covariance", 0.0), float(np.max(err)))


def _agreement(seed: int, *, under_load: bool, guess: bool) -> tuple[dict, dict, dict, int]:
    """(port, free, reference) worst errors and the sample count for one draw (module
    docstring); reference: the Python filter against itself with sample 1's voltage 1 ulp up."""
    from energympc.solvers.ekf_c import CompiledEKF

    bp, hover = _setup()
    d = battery_draw(seed, bp, hover)
    s = hard_samples(d.samples, seed, under_load=under_load)
    soc0 = d.initial_soc_guess_pct if guess else None
    py, ref = BatteryEKF(bp, initial_soc_pct=soc0), BatteryEKF(bp, initial_soc_pct=soc0)
    free, port = CompiledEKF(bp, initial_soc_pct=soc0), CompiledEKF(bp, initial_soc_pct=soc0)
    w_port: dict = {}
    w_free: dict = {}
    w_ref: dict = {}
    _compare(py.predict(0.0), free.predict(0.0), w_free)  # before any sample: no state
    for k, (t, v, i) in enumerate(s.itertuples(index=False)):
        if py.x is not None:
            port.load_state(py.x, py.P, py._t, py._walk_a2_per_s, py._i_mean, py._i_var)
        a = py.update(t, v, i)
        _compare(a, port.update(t, v, i), w_port)
        _compare(a, free.update(t, v, i), w_free)
        _compare(a, ref.update(t, np.nextafter(v, np.inf) if k == 1 else v, i), w_ref)
        if k % 97 == 0:  # between samples: the prediction alone
            _compare(py.predict(t + 0.05), free.predict(t + 0.05), w_free)
    assert py.rejected == free.rejected == port.rejected
    assert {"out_of_order", "duplicate", "non_finite"} <= set(free.rejected)
    return w_port, w_free, w_ref, len(s)


CASES = [(0, False, True), (1, True, False), (2, True, True), (3, False, False), (4, True, False),
         (5, False, True)]  # fmt: skip


@pytest.mark.parametrize(("seed", "under_load", "guess"), CASES)
def test_c_ekf_matches_python_at_every_sample(seed, under_load, guess):
    port, free, ref, n = _agreement(seed, under_load=under_load, guess=guess)
    assert n > 1000
    assert set(port) == set(free) >= {*SCALARS, "v_rc1_v", "covariance"}
    assert max(port.values()) <= TOL, port
    assert max(free.values()) <= TOL + 4.0 * max(ref.values()), (free, ref)


def test_under_load_start_and_dropouts_are_in_the_samples():
    bp, hover = _setup()
    d = battery_draw(1, bp, hover)
    s = hard_samples(d.samples, 1, under_load=True)
    assert s["current_a"].iloc[0] > 0.5 * hover  # the first sample is in flight
    t = np.sort(s["t_s"].dropna().to_numpy())
    assert np.sum(np.diff(t) > 2.0) >= 3  # three gaps of at least 2 s


def test_c_ekf_header_states_its_work_and_allocates_nothing():
    from energympc.solvers.ekf_c import project_files

    files = project_files(2)
    h, c = files["energympc_ekf.h"], files["ems_ekf.c"]
    assert "EMS_EKF_ITERATIONS" in h and "worst-case work" in h
    assert "#define EMS_EKF_ITERATIONS 8" in files["energympc_ekf_dims.h"]
    for src in (c, files["ems_ekf_model.c"]):
        assert "alloc(" not in src and "stdio" not in src and "<time.h>" not in src
    # the pack's equations are generated, not typed: the port calls them
    assert all(f in c for f in ("ems_ekf_f(", "ems_ekf_h(", "ems_ekf_ocv("))


# the exported C project ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def exported_ekf(tmp_path_factory):
    """(project dir, samples CSV, the Python filter's table): the EKF of ``energympc export-c``
    built alone with the project's strict flags (its Makefile's ``example_ekf``), and a hard
    draw started under load from the first voltage (no SOC guess: the OCV table is exercised)."""
    from energympc.cli import main

    d = tmp_path_factory.mktemp("export_ekf")
    assert main(["export-c", str(d / "project")]) == 0
    bp, hover = _setup()
    s = hard_samples(battery_draw(1, bp, hover).samples, 1, under_load=True)
    samples = d / "samples.csv"
    s.to_csv(samples, index=False, na_rep="nan", float_format="%.17g")
    py = BatteryEKF(bp)
    table = [py.update(t, v, i) for t, v, i in s.itertuples(index=False)]
    return d / "project", samples, table


def _exported_matches(csv, table) -> dict:
    c = pd.read_csv(csv)
    assert len(c) == len(table)
    worst: dict = {}
    nx = len(table[0].covariance)
    for row, a in zip(c.itertuples(index=False), table, strict=True):
        r = row._asdict()
        assert (bool(r["accepted"]), a.t_s) == (a.accepted, r["t_s"])
        x = [r[n] for n in state_names(nx - 5)[:-1]]  # the Estimate has all but the current
        want = [a.soc_pct, *a.v_rc_v, a.r0_scale, a.capacity_scale, a.current_bias_a]
        for k in ("innovation_v", "innovation_std_v", "resting_voltage_v", "soc_std_pct"):
            x.append(r[k])
            want.append(getattr(a, k))
        x, want = np.array(x, float), np.array(want, float)
        assert np.array_equal(np.isnan(x), np.isnan(want))
        ok = ~np.isnan(want)
        err = np.abs(x - want)[ok] / np.maximum(1, np.abs(want[ok]))
        worst["state"] = max(worst.get("state", 0.0), float(np.max(err)))
        P = np.array([r[f"P_{i}_{j}"] for i in range(nx) for j in range(nx)]).reshape(nx, nx)
        d = np.sqrt(np.diag(a.covariance))
        err = np.abs(P - a.covariance) / np.outer(d, d)
        worst["covariance"] = max(worst.get("covariance", 0.0), float(np.max(err)))
    return worst


def test_exported_ekf_builds_strict_and_matches_python(exported_ekf):
    project, samples, table = exported_ekf
    build = subprocess.run(["make", "-C", str(project), "example_ekf"], capture_output=True,
                           text=True)  # fmt: skip
    assert build.returncode == 0, build.stderr  # -std=c99 -Wall -Wextra -Werror -pedantic
    assert "-Werror" in build.stdout and "warning" not in build.stderr.lower()
    run = subprocess.run(["./example_ekf", str(samples), "x86_ekf.csv"], cwd=project,
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    worst = _exported_matches(project / "x86_ekf.csv", table)
    print("exported EKF (x86) against Python:", worst)
    assert max(worst.values()) <= TOL, worst


def test_exported_ekf_under_qemu_aarch64_matches_python(exported_ekf, tmp_path):
    cc, qemu = shutil.which("aarch64-linux-gnu-gcc"), shutil.which("qemu-aarch64")
    if cc is None or qemu is None:
        pytest.skip("cross tools absent (.ci/run installs gcc-aarch64-linux-gnu, qemu-user)")
    project, samples, table = exported_ekf
    d = tmp_path / "arm"
    shutil.copytree(project, d, ignore=shutil.ignore_patterns("*.o", "example_*[!c]", "*.csv"))
    build = subprocess.run(["make", "-C", str(d), f"CC={cc}", "LDFLAGS=-static", "example_ekf"],
                           capture_output=True, text=True)  # fmt: skip
    assert build.returncode == 0, build.stderr
    run = subprocess.run([qemu, "./example_ekf", str(samples), "arm_ekf.csv"], cwd=d,
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    worst = _exported_matches(d / "arm_ekf.csv", table)
    print("exported EKF (aarch64, qemu) against Python:", worst)
    assert max(worst.values()) <= TOL, worst
