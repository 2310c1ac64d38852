"""Every status of the C OCP-QP solver (ocpqp.h) is reached: ok, max_iter, infeasible (a hard
row with lo > hi, and hard bounds the dynamics cannot reach), nonfinite (NaN in the data, an
overflowing iterate), factorization_failure (an indefinite input Hessian, after the regularised
retry) and the retry that succeeds (an input with no curvature and no effect), bad_dims; plus
warm start and a pure-C build of the solver (no Python, -Werror). Problems are small and
SYNTHETIC (double integrators and seeded random data)."""

from __future__ import annotations

import shutil
import subprocess
from importlib import resources

import numpy as np
import pytest

from energympc.solvers.ocpqp import OCPQP, STATUS, Solver, solve


def integrator(N=5, nx=2, nu=1, seed=0, **kw) -> OCPQP:
    """x_{k+1} = x_k + B u_k with random B, unit weights, random gradients."""
    rng = np.random.default_rng(seed)
    nz = nx + nu
    A = np.repeat(np.eye(nx)[None], N, axis=0)
    B = rng.standard_normal((N, nx, nu))
    H = np.repeat(np.eye(nz)[None], N, axis=0)
    return OCPQP(A, B, np.zeros((N, nx)), H, rng.standard_normal((N, nz)), np.eye(nx),
                 rng.standard_normal(nx), rng.standard_normal(nx), **kw)  # fmt: skip


def with_input_box(qp: OCPQP, lo: float, hi: float) -> OCPQP:
    qp.idxbu = [np.arange(qp.nu, dtype=np.int32) for _ in range(qp.N)]
    qp.lbu = [np.full(qp.nu, lo) for _ in range(qp.N)]
    qp.ubu = [np.full(qp.nu, hi) for _ in range(qp.N)]
    return qp


def test_ok_unconstrained_matches_linear_solve():
    qp = integrator()
    r = solve(qp)
    assert r.status == "ok" and r.iterations == 1  # one exact Newton step
    # the unconstrained QP is one linear KKT system: solve it densely and compare
    N, nx, nu = qp.N, qp.nx, qp.nu
    nz, nv = nx + nu, qp.nv
    Hd, q = np.zeros((nv, nv)), np.zeros(nv)
    for k in range(N):
        Hd[k * nz : (k + 1) * nz, k * nz : (k + 1) * nz] = qp.H[k]
        q[k * nz : (k + 1) * nz] = qp.g[k]
    Hd[N * nz :, N * nz :], q[N * nz :] = qp.HN, qp.gN
    E = np.zeros((nx * (N + 1), nv))
    e = np.concatenate([qp.x0, qp.b.ravel()])
    E[:nx, :nx] = np.eye(nx)
    for k in range(N):
        rows = slice(nx * (k + 1), nx * (k + 2))
        E[rows, (k + 1) * nz : (k + 1) * nz + nx] = np.eye(nx)
        E[rows, k * nz : k * nz + nx] = -qp.A[k]
        E[rows, k * nz + nx : (k + 1) * nz] = -qp.B[k]
    K = np.block([[Hd, E.T], [E, np.zeros((len(e), len(e)))]])
    w = np.linalg.solve(K, np.concatenate([-q, e]))[:nv]
    ours = np.concatenate([np.hstack([r.x[:-1], r.u]).ravel(), r.x[-1]])
    np.testing.assert_allclose(ours, w, atol=1e-10)


def test_max_iter_with_a_cap_of_one():
    qp = with_input_box(integrator(N=8, seed=1), -0.2, 0.2)
    full = solve(qp)
    assert full.status == "ok" and full.iterations > 1
    capped = solve(qp, max_iter=1)
    assert capped.status == "max_iter" and capped.iterations == 1
    assert np.max(np.abs(capped.u - full.u)) > 1e-6  # one step is not the solution


def test_tolerance_option_sets_every_test_and_is_met():
    """``solve(tol=...)`` sets the four stopping tests of ocpqp.h (stationarity, dynamics,
    inequalities, complementarity): a loose one stops earlier, each residual within it; the
    status code is the C return value behind the status name."""
    qp = with_input_box(integrator(N=8, seed=1), -0.2, 0.2)
    s = Solver(qp)
    tight = s.solve(qp)
    o = s.opts
    assert (o.tol_stat, o.tol_eq, o.tol_ineq, o.tol_comp) == (1e-9, 1e-10, 1e-10, 1e-10)
    loose = s.solve(qp, tol=1e-3)
    assert (o.tol_stat, o.tol_eq, o.tol_ineq, o.tol_comp) == (1e-3,) * 4
    assert tight.status_code == loose.status_code == 0 and loose.status == "ok"
    assert loose.iterations < tight.iterations
    assert loose.residuals["comp"] <= 1e-3 and tight.residuals["comp"] <= 1e-10
    assert max(loose.residuals["comp"], loose.residuals["stat"]) > 1e-9  # stopped before
    capped = s.solve(qp, max_iter=1)
    assert capped.status_code == 1 and STATUS[capped.status_code] == capped.status


def test_infeasible_crossed_bounds_and_unreachable_state():
    qp = with_input_box(integrator(), -1.0, 1.0)
    qp.lbu[2] = np.array([0.5])
    qp.ubu[2] = np.array([0.4])  # lo > hi on a hard row
    r = solve(qp)
    assert r.status == "infeasible" and r.iterations == 0
    # x_3[0] >= 50 behind inputs in [-1, 1] (|B| ~ 1): infeasible through the dynamics; the
    # solver iterates until the multipliers form a Farkas certificate
    qp = with_input_box(integrator(seed=2), -1.0, 1.0)
    qp.idxbx = [np.zeros(0, np.int32)] * 3 + [np.array([0], np.int32)] + [np.zeros(0, np.int32)] * 3
    qp.lbx = [np.zeros(0)] * 3 + [np.array([50.0])] + [np.zeros(0)] * 3
    qp.ubx = [np.zeros(0)] * 3 + [np.array([np.inf])] + [np.zeros(0)] * 3
    qp.__post_init__()
    r = solve(qp)
    assert r.status == "infeasible" and 3 <= r.iterations < 50, (r.status, r.iterations)
    # the same row soft with a large L1 weight: feasible, and the slack is the exact shortfall
    # (the largest reachable x_3[0] is x0[0] + sum_k |B_k[0]| for inputs at their bounds)
    row = qp.row_offset(3)
    qp.soft, qp.zl, qp.zu = np.array([row]), np.array([1e3]), np.array([0.0])
    qp.Zl, qp.Zu = np.array([0.0]), np.array([0.0])
    r = solve(qp)
    reach = qp.x0[0] + sum(abs(qp.B[k][0, 0]) for k in range(3))
    assert r.status == "ok"
    assert r.slacks["lower"][0] == pytest.approx(50.0 - reach, rel=1e-8)


def test_nonfinite_data_and_iterates():
    qp = integrator()
    qp.A = qp.A.copy()
    qp.A[1, 0, 1] = np.nan
    r = solve(qp)
    assert r.status == "nonfinite" and r.iterations == 0
    qp = with_input_box(integrator(), -1.0, 1.0)
    qp.lbu[0] = np.array([np.nan])
    assert solve(qp).status == "nonfinite"
    qp = with_input_box(integrator(), -np.inf, 1.0)  # infinite bounds are allowed
    assert solve(qp).status == "ok"
    qp = integrator()
    qp.g = qp.g.copy()
    qp.g[0, 0] = 1e308  # finite data, but the first residual overflows
    qp.H = qp.H * 1e308
    assert solve(qp).status == "nonfinite"


def test_factorization_failure_after_the_retry():
    qp = integrator(nu=2, seed=3)
    qp.H = qp.H.copy()
    qp.H[:, 2:, 2:] = -10 * np.eye(2)  # concave in the inputs, which barely move the state
    qp.B = qp.B * 1e-3
    r = solve(qp)
    assert r.status == "factorization_failure" and r.retried


def test_regularised_retry_that_succeeds():
    # input 1 has no cost, no gradient, no bound and no effect (zero column of B): the Riccati
    # pivot is exactly 0; the retry with reg_retry * |H| solves it, and u_1 stays 0
    qp = integrator(nu=2, seed=4)
    qp.H, qp.g, qp.B = qp.H.copy(), qp.g.copy(), qp.B.copy()
    qp.H[:, 3, :] = qp.H[:, :, 3] = 0
    qp.g[:, 3] = 0
    qp.B[:, :, 1] = 0
    r = solve(qp)
    assert r.status == "ok" and r.retried
    assert np.max(np.abs(r.u[:, 1])) < 1e-12
    # input 0 is the same as in the problem without input 1
    ref = integrator(nu=2, seed=4)
    red = OCPQP(ref.A, ref.B[:, :, :1], ref.b, ref.H[:, :3, :3], ref.g[:, :3], ref.HN, ref.gN,
                ref.x0)  # fmt: skip
    r_red = solve(red)
    assert not r_red.retried
    np.testing.assert_allclose(r.u[:, 0], r_red.u[:, 0], atol=1e-9)
    np.testing.assert_allclose(r.x, r_red.x, atol=1e-9)
    assert r.objective == pytest.approx(r_red.objective, rel=1e-12)


def test_bad_dims_and_structure_mismatch():
    qp = integrator()
    qp.idxbx = [np.zeros(0, np.int32)] + [np.array([7], np.int32)] * qp.N  # index >= nx
    qp.lbx = [np.zeros(0)] + [np.array([-1.0])] * qp.N
    qp.ubx = [np.zeros(0)] + [np.array([1.0])] * qp.N
    assert solve(qp).status == "bad_dims"
    s = Solver(integrator())
    with pytest.raises(ValueError):
        s.solve(integrator(N=6))


def test_warm_start_same_solution():
    qp = with_input_box(integrator(N=10, nx=3, nu=2, seed=5), -0.3, 0.3)
    s = Solver(qp)
    cold = s.solve(qp)
    qp.x0 = qp.x0 + 1e-3  # the next control step: a slightly different initial state
    warm = s.solve(qp, warm_start=True)
    again = Solver(qp).solve(qp)
    assert cold.status == warm.status == again.status == "ok"
    np.testing.assert_allclose(warm.u, again.u, atol=1e-8)
    assert warm.iterations < again.iterations  # 2 vs 7 here: the previous point is close


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_pure_c_build_and_solve(tmp_path):
    """The solver builds with -std=c99 -Wall -Wextra -Werror and runs from C with a static
    workspace: a double integrator with an input box, checked against its known property
    (inputs within bounds, the dynamics hold)."""
    src = tmp_path / "main.c"
    pkg = resources.files("energympc") / "solvers"
    for name in ("ocpqp.h", "ocpqp.c"):
        (tmp_path / name).write_text((pkg / name).read_text())
    src.write_text(r"""
#include <math.h>
#include <stdio.h>
#include "ocpqp.h"
static char work[1 << 16];
int main(void) {
  enum { N = 10, NX = 2, NU = 1, NZ = 3 };
  int nbx[N + 1] = {0}, nbu[N + 1], ng[N + 1] = {0};
  for (int k = 0; k <= N; ++k) nbu[k] = k < N;
  ocpqp_dims dims = {N, NX, NU, nbx, nbu, ng, 0, 0};
  ocpqp_solver s;
  if (ocpqp_workspace_size(&dims) > sizeof work) return 10;
  if (ocpqp_init(&s, &dims, work, sizeof work) != OCPQP_OK) return 11;
  double A[N * 4], B[N * 2], b[N * 2] = {0}, H[N * 9 + 4] = {0}, g[N * 3 + 2] = {0};
  double x0[2] = {1.0, 0.0}, lbu[N], ubu[N];
  int idxbu[N];
  for (int k = 0; k < N; ++k) {
    A[4 * k] = 1, A[4 * k + 1] = 0, A[4 * k + 2] = 0.1, A[4 * k + 3] = 1; /* column-major */
    B[2 * k] = 0.005, B[2 * k + 1] = 0.1;
    H[9 * k] = H[9 * k + 4] = 1, H[9 * k + 8] = 0.01;
    idxbu[k] = 0, lbu[k] = -0.5, ubu[k] = 0.5;
  }
  H[9 * N] = H[9 * N + 3] = 10;
  ocpqp_data d = {0};
  d.A = A, d.B = B, d.b = b, d.H = H, d.g = g, d.x0 = x0;
  d.idxbu = idxbu, d.lbu = lbu, d.ubu = ubu;
  double x[(N + 1) * NX], u[N * NU], pi[N * NX], ll[N], lu[N];
  ocpqp_sol sol = {x, u, pi, ll, lu, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0};
  int st = ocpqp_solve(&s, &d, 0, &sol);
  double err = 0;
  for (int k = 0; k < N; ++k) {
    double e0 = x[2 * k + 2] - (x[2 * k] + 0.1 * x[2 * k + 1] + 0.005 * u[k]);
    if (fabs(e0) > err) err = fabs(e0);
    if (u[k] < -0.5 - 1e-9 || u[k] > 0.5 + 1e-9) return 12;
  }
  printf("%d %d %.3e %.6f\n", st, sol.iter, err, u[0]);
  return st;
}
""")
    exe = tmp_path / "main"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2",
                    str(src), str(tmp_path / "ocpqp.c"), "-o", str(exe), "-lm"],
                   check=True, capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
    out = subprocess.run([str(exe)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    st, it, err, u0 = out.stdout.split()
    assert int(it) > 0 and float(err) < 1e-12
    assert float(u0) == pytest.approx(-0.5, abs=1e-9)  # braking from x = 1 saturates u_0


def test_warm_start_from_garbage_still_converges():
    """Multipliers and slacks that belong to no nearby problem (1e6 everywhere): the solver
    recovers (by its own steps, or by restarting cold when the steps stall) to the cold
    solution."""
    qp = with_input_box(integrator(N=10, nx=3, nu=2, seed=6), -0.3, 0.3)
    s = Solver(qp)
    cold = s.solve(qp)
    for k in ("pi", "lam_lo", "lam_up"):
        s.out[k][:] = 1e6
    s.out["x"][:] = 1e3
    warm = s.solve(qp, warm_start=True)
    assert warm.status == "ok"
    np.testing.assert_allclose(warm.u, cold.u, atol=1e-8)
