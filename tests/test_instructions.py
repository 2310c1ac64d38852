"""The exported controller's instructions per control period (issue 20, Build 2):
energympc.bench.instructions, the period driver energympc/solvers/bench_periods.c under valgrind's
callgrind. Skipped without valgrind, failed instead with ENERGYMPC_REQUIRE_VALGRIND=1 (CI)."""

from __future__ import annotations

import json
import os

import pytest

from energympc.bench import instructions as I

# 0.2 s: 10 control periods, every fault of the faulted schedule once (k = 3, 5, 7); the
# pre-flight cold start capped at 4 SQP iterations (callgrind runs ~50x slower than the CPU)
DURATION_S, COLD_ITERATIONS = 0.2, 4


def _need_valgrind() -> None:
    if I.valgrind() is None:
        if os.environ.get("ENERGYMPC_REQUIRE_VALGRIND") == "1":
            pytest.fail("ENERGYMPC_REQUIRE_VALGRIND=1 but valgrind is not installed")
        pytest.skip("valgrind is not installed")


@pytest.fixture(scope="module")
def runs():
    _need_valgrind()
    exe = I.build_driver()

    def fly(flight, **kw):
        return I.run_flight(flight, DURATION_S, cold_iterations=COLD_ITERATIONS, exe=exe, **kw)

    return {
        "nominal": fly("nominal"),
        "again": fly("nominal"),
        "more_plant": fly("nominal", plant_repeat=3),
        "faulted": fly("faulted"),
    }


def _counts(run):
    return [p["instructions"] for p in run["periods"]]


def test_one_positive_count_per_period(runs):
    for run in (runs["nominal"], runs["faulted"]):
        assert [p["period"] for p in run["periods"]] == list(range(10))
        assert all(c > 0 for c in _counts(run))
    # the benchmark flight starts from the pre-flight solve: no period of it is a cold start
    assert not any(p["cold_start"] for p in runs["nominal"]["periods"])


def test_the_count_is_deterministic(runs):
    assert _counts(runs["again"]) == _counts(runs["nominal"])
    assert [p["units"] for p in runs["again"]["periods"]] == [
        p["units"] for p in runs["nominal"]["periods"]
    ]


def test_the_plant_is_not_counted(runs):
    """Three times the plant's work a step (the same flight): not one instruction more."""
    a, b = runs["nominal"]["periods"], runs["more_plant"]["periods"]
    assert [(p["status"], p["qp_iterations"]) for p in b] == [
        (p["status"], p["qp_iterations"]) for p in a
    ]
    assert _counts(runs["more_plant"]) == _counts(runs["nominal"])


def test_the_ekf_is_counted_once_per_sample(runs):
    for run in (runs["nominal"], runs["faulted"]):
        for p in run["periods"]:
            calls, cost = p["units"]["ems_ekf_update"]
            assert calls == p["ekf_samples"]
            assert (cost > 0) == (calls > 0)
    assert any(p["ekf_samples"] for p in runs["nominal"]["periods"])


def test_the_faulted_flight_runs_the_worst_paths(runs):
    by_k = {p["period"]: p for p in runs["faulted"]["periods"]}
    assert by_k[3]["fault"] == 1 and by_k[3]["status"] == 3  # NaN estimate: EMS_NONFINITE
    assert by_k[3]["fly"] == 0
    assert by_k[5]["fault"] == 2  # the QP capped at one iteration
    assert by_k[5]["qp_iterations"] <= 1
    # the plan discarded in flight: a real-time cold start, one Gauss-Newton step (EMS_WARMING,
    # not flown), then warm steps from its iterate until it settles
    assert by_k[7]["fault"] == 3 and by_k[7]["cold_start"] == 1
    assert (by_k[7]["status"], by_k[7]["iterations"], by_k[7]["fly"]) == (8, 1, 0)
    assert by_k[8]["cold_start"] == 0 and by_k[8]["iterations"] == 1
    nominal, faulted = I.flight_summary(runs["nominal"]), I.flight_summary(runs["faulted"])
    assert faulted["max"] >= nominal["max"]
    assert faulted["cold_starts"] > nominal["cold_starts"]


def test_the_headers_worst_case_bounds_every_period(runs):
    """energympc_nmpc.h's worst case in flight, priced at the measured unit costs, is above
    every measured period (the faulted flight's real-time cold starts included)."""
    units = I.unit_costs([runs["nominal"], runs["faulted"]])
    assert min(units.values()) > 0
    ekf = max(p["ekf_samples"] for r in runs.values() for p in r["periods"])
    bound = I.header_worst_case(units, 100, ekf)
    assert max(_counts(runs["faulted"]) + _counts(runs["nominal"])) <= bound


def test_parse_dump_sums_the_call_sites():
    text = "\n".join([
        "events: Ir", "fn=cold_sqp", "0 10", "cfn=emsqp_linearize", "calls=3 0", "0 300",
        "cfn=emsqp_linearize", "calls=1 0", "0 120", "cfn=other", "calls=5 0", "0 7",
        "totals: 437",
    ])  # fmt: skip
    d = I.parse_dump(text)
    assert d["total"] == 437
    assert d["emsqp_linearize"] == [4, 420]
    assert d["emsqp_solve"] == [0, 0]


def test_without_valgrind_the_keys_are_null(monkeypatch, capsys):
    from energympc.cli import main

    monkeypatch.setattr(I, "valgrind", lambda: None)
    r = I.instructions_section(quick=True)
    assert all(r[k] is None for k in I.KEYS)
    assert "valgrind" in r["controller_instructions"]["note"]
    assert main(["bench", "--instructions", "--json"]) == 0
    out = capsys.readouterr()
    assert all(json.loads(out.out)[k] is None for k in I.KEYS)
    assert len(out.err.strip().splitlines()) == 1 and "valgrind" in out.err
    assert main(["bench", "--instructions"]) == 0
    assert "valgrind" in capsys.readouterr().out
