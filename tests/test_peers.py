"""acados peer (issue 11, item 5): the identical OCP built in acados, in a venv of its own.

The venv is created on demand (pip from PyPI, ~1 min the first time, cached after); these tests
are skipped only when the acados wheel cannot be installed. Building the two acados solvers takes
~10 s the first time (cached by a hash of the problem).
"""

from __future__ import annotations

import numpy as np
import pytest

from energympc.bench.acados import (
    AcadosController,
    AcadosPeer,
    PeerInstallError,
    ensure_venv,
    sweep_configs,
)
from energympc.bench.case import benchmark_case
from energympc.bench.peer_sweep import choose_fastest
from energympc.bench.peers import run_peer_bench
from energympc.cli import main
from energympc.control.nmpc import NMPCConfig, NMPCController
from energympc.vehicle.parameters import load_params


@pytest.fixture(scope="module")
def case():
    return NMPCConfig.from_constraints(), load_params(), *benchmark_case()


@pytest.fixture(scope="module")
def peer(case):
    try:
        python = ensure_venv()
    except PeerInstallError as e:
        pytest.skip(f"acados wheel not installable here: {e}")
    with AcadosPeer(case[0], python=python) as p:  # a build failure fails the tests
        yield p


def test_converged_first_controls_agree(case, peer):
    """Report's benchmark OCP: the converged embedded SQP and acados's SQP solve the same
    problem. The OCP is nonconvex, and from the same hover guess the two may end in different
    local optima, so each is started at the other's optimum, where an identical OCP (same
    dynamics, cost, constraints, parameters) keeps it: first control to 1e-4, cost to 1e-8
    relative (this also checks that acados's h-scaled least-squares cost is eq. 14-19)."""
    cfg, params, x0, ref = case
    emb = NMPCController(cfg, solver="embedded", mode="converged", params=params, tol=1e-10,
                         max_iter=500)  # fmt: skip
    u_e, info = emb.step(0.0, x0, ref)
    aco = AcadosController(peer, cfg, params)
    P = aco.parameters(0.0, ref)
    at_e = peer.solve(x0, P, info["predicted_x"], info["predicted_u"])
    assert info["status"] == "ok" and at_e["status"] == 0
    assert np.max(np.abs(np.array(at_e["u0"]) - u_e)) <= 1e-4
    assert at_e["cost"] == pytest.approx(info["cost"], rel=1e-8)
    # the whole predicted trajectory, not only u0: same dynamics (RK4 x 4) in both
    assert np.max(np.abs(np.array(at_e["X"]) - info["predicted_x"])) < 1e-6
    # acados from the hover guess: a converged optimum that energympc's SQP keeps as well
    sol = peer.solve(x0, P, *aco.hover_guess(x0))
    assert sol["status"] == 0
    w = emb.ocp.pack_w(np.array(sol["X"]), np.array(sol["U"]))
    r = emb.solver.solve(x0, P, cfg, w, max_iter=500, tol=1e-10, exact=True)
    assert r["status"] == "ok"
    assert np.max(np.abs(emb.ocp.unpack(r["w"])[1][0] - np.array(sol["u0"]))) <= 1e-4
    assert r["cost"] == pytest.approx(sol["cost"], rel=1e-8)


def test_rti_solver_is_the_same_ocp(case, peer):
    """The separately generated SQP-RTI solver: started at the converged solution, one RTI step
    stays there (its QP step is ~0), and a step from a perturbed state moves u_0."""
    cfg, params, x0, ref = case
    aco = AcadosController(peer, cfg, params)
    aco.reset()
    u_cold, info = aco.step(0.0, x0, ref)  # cold: converged SQP, then one RTI step
    sol = peer.solve(x0, aco.parameters(0.0, ref), *aco.hover_guess(x0))
    assert info["ok"] and info["cold"]
    assert np.max(np.abs(u_cold - np.array(sol["u0"]))) < 1e-6
    x1 = x0.copy()
    x1[6] += 0.2  # 20 cm north: the controller must react
    u1, info1 = aco.step(0.02, x1, ref)
    assert info1["ok"] and not info1["cold"]
    assert np.max(np.abs(u1 - u_cold)) > 1e-3


def test_side_by_side_bench(case, peer):
    """The runner of `energympc bench --peers` on a short loop: every figure is there and sane."""
    cfg, params, x0, ref = case
    r = run_peer_bench(cfg, params, x0, ref, duration_s=0.3, passes=1, peer=peer,
                       converged_stride=5, sweep_passes=1)  # fmt: skip
    assert r["u0_agree_1e-4_at_each_others_optimum"]
    # both converged SQPs from the same warm start in flight (t = 0.1 and 0.2 s of the
    # pitch recovery): the same optimum, first control to 1e-4
    along = r["converged_along_loop"]
    assert along["states"] == 2 and along["all_converged"]
    assert r["u0_agree_1e-4_along_loop"] and along["u0_max_abs_diff_max"] <= 1e-4
    assert r["rti_steps_timed"] == 14
    for who in ("energympc", "acados"):
        for k in ("rti_ms_median", "rti_ms_p99", "rti_c_ms_median"):
            assert 0 < r[f"{who}_{k}"] < 1e3, (who, k)
    assert r["ratio"] == pytest.approx(r["energympc_rti_ms_median"] / r["acados_rti_ms_median"])
    assert r["energympc_closed_loop_failures"] == r["acados_closed_loop_failures"] == 0
    # same OCP, same scenario: the two closed loops cost about the same (a wrong weight, sign or
    # scaling in the peer formulation would not)
    assert r["acados_closed_loop_cost"] == pytest.approx(r["energympc_closed_loop_cost"], rel=0.2)
    assert r["versions"]["acados_venv"]["casadi"].startswith("3.")
    # the sweep: every configuration the peer built is reported, qpOASES either ran or is said
    # to be unavailable with a reason, and the head-to-head figures are those of the fastest
    a = r["acados"]
    assert set(a["configs"]) == set(peer.configs)
    assert "fc_qpoases" in a["configs"] or a["unavailable"]["fc_qpoases"]
    assert set(a["sweep"]["configs_swept"]) == set(peer.configs) | set(a["unavailable"])
    cost_e = r["energympc_closed_loop_cost"]
    for name, c in a["configs"].items():
        assert c["steps_timed"] == 14, name
        assert 0 < c["rti_ms_median"] <= c["rti_ms_p90"] <= c["rti_ms_p99"] < 1e3, name
        assert c["closed_loop_cost_rel_diff"] == pytest.approx(c["closed_loop_cost"] / cost_e - 1)
        assert c["within_1pct"] == (abs(c["closed_loop_cost_rel_diff"]) <= 0.01)
    assert a["fastest"] == choose_fastest(a["configs"])[0]
    assert a["fastest_by_cpu"] == choose_fastest(a["configs"], "rti_cpu_ms_median")[0]
    assert r["acados_closed_loop_cost"] == a["configs"][a["fastest"]]["closed_loop_cost"]
    assert r["ratio_vs_fastest"] == r["ratio"]
    assert r["target_ratio"] == 0.2
    assert "-O3" in a["compile_flags"] and "-march=native" in a["compile_flags"]
    assert "-O3" in r["energympc_compile_flags"] and "-march=native" in r["energympc_compile_flags"]


def test_sweep_covers_the_qp_solvers_and_hpipm_modes():
    """Issue 18, Build 6: partial condensing with cond_N = N, 5, 1, full condensing HPIPM, each
    in the four HPIPM modes, and full-condensing qpOASES; --quick: three of them."""
    full = sweep_configs(25)
    assert len(full) == len({c["name"] for c in full}) == 17
    hpipm = {(c["qp_solver"], c.get("qp_solver_cond_N"), c["hpipm_mode"]) for c in full
             if "HPIPM" in c["qp_solver"]}  # fmt: skip
    modes = ("BALANCE", "SPEED", "SPEED_ABS", "ROBUST")
    want = {("PARTIAL_CONDENSING_HPIPM", n, m) for n in (25, 5, 1) for m in modes}
    assert hpipm == want | {("FULL_CONDENSING_HPIPM", None, m) for m in modes}
    assert [c for c in full if c["qp_solver"] == "FULL_CONDENSING_QPOASES"] == [
        {"name": "fc_qpoases", "qp_solver": "FULL_CONDENSING_QPOASES"}
    ]
    quick = sweep_configs(25, quick=True)
    assert [c["name"] for c in quick] == ["pc_hpipm_n25_balance", "fc_hpipm_balance",
                                          "fc_qpoases"]  # fmt: skip
    assert {c["name"] for c in quick} <= {c["name"] for c in full}


def _cfg(ms, within=True, fails=0, failed_steps=0):
    return {"rti_ms_median": ms, "within_1pct": within, "closed_loop_failures": fails,
            "failed_steps": failed_steps}  # fmt: skip


def test_the_fastest_is_within_1pct_and_never_failed():
    """A faster configuration off by more than 1 % or with a failed step is passed over; with
    none within 1 %, the fastest sound one is taken and counted as 0 eligible."""
    configs = {"slow": _cfg(3.0), "off": _cfg(1.0, within=False), "failed": _cfg(0.5, fails=1),
               "qp_fail": _cfg(0.7, failed_steps=2), "ok": _cfg(2.0)}  # fmt: skip
    assert choose_fastest(configs) == ("ok", 2)
    configs["ok"]["rti_cpu_ms_median"], configs["slow"]["rti_cpu_ms_median"] = 2.0, 1.5
    assert choose_fastest(configs, "rti_cpu_ms_median") == ("slow", 2)
    del configs["ok"], configs["slow"]
    assert choose_fastest(configs) == ("off", 0)


def test_unavailable_peer_exits_2_with_one_line(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("ENERGYMPC_CACHE", str(tmp_path))
    monkeypatch.setenv("ENERGYMPC_PEERS_PYTHON", str(tmp_path / "no-such-python"))
    assert main(["bench", "--peers", "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "ENERGYMPC_PEERS_PYTHON" in err
    assert "Traceback" not in err
