"""The QP that flies (energympc/solvers/riccati.c) against Clarabel (issue 18, must-show 1).

Random OCP-QPs (SYNTHETIC, seeded: energympc.validation.qp_reference.random_qp, every family at
a few sizes spanning N 1..30, nx 1..16, nu 1..4, QR 0..3, QC 0..2) and QPs harvested along
closed-loop flights of the real OCP (energympc.validation.qp_harvest: every manoeuvre family,
SOC 100 % and 30 %, the end-of-life pack, energy budgets 0.3-0.9x the unconstrained horizon
energy, tight voltage / current limits, a ground limit in the plan's way). Agreement: dw and
objective within 1e-7 relative to max(1, |reference|) (inf-norm), slacks likewise, statuses
equal (see qp_reference.compare). Every status code of riccati.c is reached below.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from energympc.solvers import riccati_qp as Q
from energympc.solvers.library import STRICT_FLAGS
from energympc.validation import qp_harvest as Hv
from energympc.validation import qp_reference as R
from energympc.vehicle.parameters import load_params

ROOT = Path(__file__).resolve().parents[1]
EOL_FILE = ROOT / "studies" / "packs" / "tvc2_end_of_life.yaml"
# (N, nx, nu, QR, QC) and seeds per family at that size
SIZES = {(1, 1, 1, 0, 0): 10, (5, 3, 2, 1, 1): 14, (12, 6, 3, 2, 1): 14, (20, 10, 4, 3, 2): 10,
         (30, 16, 4, 3, 2): 4, (8, 16, 1, 0, 2): 6}  # fmt: skip
FLIGHTS = [  # (manoeuvre, SOC %, end-of-life pack, config changes)
    ("hover", 100.0, False, {}), ("climb_1m", 30.0, False, {}),
    ("relocate_2m", 100.0, False, {}), ("pitch_recovery", 30.0, False, {}),
    ("yaw_90", 100.0, False, {}), ("circle", 30.0, False, {}),
    ("relocate_2m_wind", 100.0, False, {}),
    ("relocate_2m", 30.0, True, {"v_min_cell_v": 3.3, "i_max_a": 60.0}),
    ("climb_1m", 30.0, True, {"v_min_cell_v": 3.3}),
]  # fmt: skip


def _row(label, qp, solver, **opts):
    res = solver.solve(qp, **opts)
    ref = R.reference(qp, solver)
    return label, qp, res, R.compare(qp, res, ref)


@pytest.fixture(scope="module")
def random_outcomes():
    out = []
    for sizes, n in SIZES.items():
        solver = Q.Solver(*sizes)
        for f, fam in enumerate(R.FAMILIES):
            for seed in range(n):
                qp = R.random_qp(1000 * f + seed, fam, sizes)
                out.append(_row(f"{fam}{sizes}#{seed}", qp, solver))
    return out


@pytest.fixture(scope="module")
def harvested():
    eol = load_params(EOL_FILE)
    snaps = []
    for man, soc, old, changes in FLIGHTS:
        snaps += Hv.fly(man, params=eol if old else None, soc_pct=soc, duration_s=0.6,
                        every=5, **changes)  # fmt: skip
    out = []
    for sn in snaps:
        for name, qp in Hv.variants(sn):
            out.append(_row(f"{sn.label}/{name}", qp, Q.solver_for(qp)))
    return snaps, out


def _disagreements(rows):
    return [(lab, c) for lab, _, _, c in rows if not c.agree]


def test_random_qps_agree_with_clarabel(random_outcomes):
    assert len(random_outcomes) >= 500
    assert _disagreements(random_outcomes) == []
    statuses = {c.ref_status for _, _, _, c in random_outcomes}
    assert statuses == {"ok", "infeasible"}
    worst = max(max(c.err_w, c.err_obj, c.err_slack) for _, _, _, c in random_outcomes
                if c.ref_status == "ok")  # fmt: skip
    assert worst <= R.TOL


def test_random_families_reach_their_structure(random_outcomes):
    """The families do what they say: rows active, slacks positive, infeasible ones found."""
    by = {}
    for lab, qp, res, c in random_outcomes:
        by.setdefault(lab.split("(")[0], []).append((res, c, qp))
    assert all(c.status == Q.INFEASIBLE for _, c, _ in by["infeasible"])
    for fam in ("soft_l1", "soft_l2", "soft_both"):
        rows = [r for r, _, qp in by[fam] if sum(qp.sizes[3:])]  # sizes with rows
        assert sum(r.info[5] > 1e-6 for r in rows) >= 0.5 * len(rows)  # exact L1: often 0
    assert np.median([r.info[2] for r, _, _ in by["many_active"]]) >= 5


def _active(qp, res, kind, r, side) -> bool:
    """Whether a row of ``kind`` (0 state bound on p_d, 1 stage row r, 2 coupling) is active."""
    from energympc.vehicle import model as M

    sv = Q.solver_for(qp)
    N = qp.sizes[0]
    if kind == 2:
        return res.lam[sv.row_index(2, 0, 0, side)] > 0
    if kind == 0:
        return any(res.lam[sv.row_index(0, k, M.IPD, side)] > 0 for k in range(1, N + 1))
    return any(res.lam[sv.row_index(1, k, r, side)] > 0 for k in range(N))


def test_harvested_qps_agree_with_clarabel(harvested):
    snaps, rows = harvested
    assert len(rows) >= 300
    assert _disagreements(rows) == []
    # the KKT certificate decides only where Clarabel's point is the less accurate one
    assert sum(c.certified for _, _, _, c in rows) <= 0.05 * len(rows)
    labels = [lab for lab, _, _, _ in rows]
    for man, soc, _, _ in FLIGHTS:
        assert any(lab.startswith(f"{man}/soc{soc}") for lab in labels)
    kinds = {"energy": (2, 0, 0), "ground": (0, 0, 0), "voltage": (1, 0, 1), "current": (1, 1, 0)}
    active = {k: sum(res.status == Q.OK and _active(qp, res, *kinds[k]) for _, qp, res, _ in rows)
              for k in kinds}  # fmt: skip
    assert min(active.values()) >= 10, active
    assert sum("energy0.3x" in lab for lab in labels) >= 40


def test_posed_qp_is_the_one_qp_c_solves(harvested):
    """The harvested QP posed in Python equals qp.c's: the same step from riccati.c either way
    (CompiledSQP: ems_lin + pose + emsr_solve, cold start)."""
    from energympc.solvers.embedded import CompiledSQP

    snaps, _ = harvested
    for sn in snaps[:: max(1, len(snaps) // 6)]:
        c = CompiledSQP(sn.ocp)
        c.set_options(sn.cfg)
        c.w[:], c.P[:], c.x0[:] = sn.w, sn.P, sn.x0
        c.act[:], c.lam[:] = 0, 0
        assert c.prepare() == 0 and c.feedback() == 0
        qp, _ = Hv.pose(sn)
        r = Q.solve(qp, tol=1e-9)
        assert r.status == Q.OK
        assert np.max(np.abs(r.dw - c.dw)) <= 1e-9 * max(1.0, np.max(np.abs(c.dw)))


# ---- every status code, every output written --------------------------------------------------
def _qp(seed=3, family="pd", sizes=(6, 3, 2, 1, 1)):
    return R.random_qp(seed, family, sizes)


def _failed_outputs_written(res):
    assert np.all(res.dw == 0) and np.all(res.slack == 0)
    assert np.isfinite(res.info[0]) and np.isfinite(res.info[6])


def test_status_ok_and_warm_start_gives_the_same_solution():
    qp = _qp(family="many_active")
    cold = Q.solve(qp)
    assert cold.status == Q.OK and cold.info[2] > 0
    warm = Q.solve(qp, act=cold.act.ravel(), lam=cold.lam)
    assert warm.status == Q.OK and warm.info[0] <= cold.info[0]
    np.testing.assert_allclose(warm.dw, cold.dw, rtol=0, atol=1e-10)
    rng = np.random.default_rng(0)
    garbage = Q.solve(qp, lam=rng.uniform(0, 10, cold.lam.size))
    assert garbage.status == Q.OK
    np.testing.assert_allclose(garbage.dw, cold.dw, rtol=0, atol=1e-9)


def test_status_infeasible_crossed_and_contradicting_rows():
    qp = _qp()
    qp.ulo[2, 0], qp.uhi[2, 0] = 1.0, -1.0
    res = Q.solve(qp)
    assert res.status == Q.INFEASIBLE
    _failed_outputs_written(res)
    qp = _qp(family="infeasible", sizes=(6, 3, 2, 2, 1))  # two hard rows a'z >= 1, a'z <= -1
    res = Q.solve(qp)
    assert res.status == Q.INFEASIBLE
    _failed_outputs_written(res)


def test_status_nonfinite_data():
    qp = _qp()
    qp.H[1, 0, 0] = np.nan
    res = Q.solve(qp)
    assert res.status == Q.NONFINITE
    _failed_outputs_written(res)


def test_status_factorization_on_an_indefinite_hessian():
    qp = _qp()
    qp.H[2, -1, -1] = -50.0  # an input with negative curvature: the Riccati block is not PD
    res = Q.solve(qp)
    assert res.status == Q.FACTORIZATION
    _failed_outputs_written(res)


def test_status_max_iter_with_a_cap_of_one():
    qp = _qp(family="many_active")
    full = Q.solve(qp)
    assert full.status == Q.OK and full.info[0] > 1  # it needs more than one outer iteration
    res = Q.solve(qp, max_iter=1)
    assert res.status == Q.MAX_ITER
    _failed_outputs_written(res)
    res = Q.solve(qp, max_dual_iter=1)
    assert res.status == Q.MAX_ITER
    _failed_outputs_written(res)


def test_riccati_builds_alone_as_strict_c99(tmp_path):
    """riccati.c depends on nothing but libm: one file, strict flags, no warning."""
    cc = shutil.which("gcc")
    if cc is None:
        pytest.skip("no gcc")
    src = tmp_path / "r.c"
    src.write_text(Q.c_source(4, 3, 2, 1, 1))
    subprocess.run([cc, *STRICT_FLAGS.split(), "-c", str(src), "-o", str(tmp_path / "r.o")],
                   check=True, capture_output=True, text=True)  # fmt: skip
