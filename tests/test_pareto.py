"""Pareto studies on the embedded energy-aware NMPC (issue 5 items 1, 3, 4) and front maths."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from energympc.cli import main
from energympc.studies import front
from energympc.studies.bound import problem_for_manoeuvre, solve_bound
from energympc.studies.executors import run_tasks
from energympc.studies.point import run_point
from energympc.studies.spec import StudySpec
from energympc.studies.sweep import run_study

TIMING = {"solve_ms_median", "solve_ms_p99"}


@pytest.fixture(scope="module")
def relocate(tmp_path_factory):
    out = tmp_path_factory.mktemp("pareto")
    df, summary = run_study(StudySpec("relocate_2m"), executor="local", workers=2, out=out,
                            progress=False)  # fmt: skip
    return out, df, summary


@pytest.fixture(scope="module")
def climb():
    return run_study(StudySpec("climb_1m"), executor="local", workers=2, progress=False)


def _check_real_tradeoff(df, summary, order="weight"):
    """Issue 5 item 1: along increasing energy weight (or decreasing eps) battery use never grows
    (0.5 %) and tracking never improves (0.5 %); at least 10 non-dominated points of 15."""
    assert len(df) == 15 and df["reached"].all() and (df["failures"] == 0).all()
    d = df.sort_values("weight") if order == "weight" else df  # epsilon: run order, eps falls
    b, t = d["charge_mah"].to_numpy(), d["tracking_rms_m"].to_numpy()
    assert np.all(b[1:] <= b[:-1] * 1.005)
    assert np.all(t[1:] >= t[:-1] * 0.995)
    assert summary["n_pareto"] >= 10
    # a trade-off, not a flat line: the energy-heavy end saves battery and tracks worse
    assert b[-1] < b[0] * 0.99 and t[-1] > t[0] * 1.02


def test_relocation_front_is_a_real_tradeoff(relocate):
    _, df, summary = relocate
    _check_real_tradeoff(df, summary)
    assert summary["saving_pct_at_10pct_tracking"] >= summary["saving_pct_at_5pct_tracking"] > 0
    assert summary["knee"] is not None and 0 < summary["knee"]["weight"] < df["weight"].max()


def test_climb_front_is_a_real_tradeoff(climb):
    _check_real_tradeoff(*climb)


def test_epsilon_front_on_the_relocation_is_a_real_tradeoff():
    """Method epsilon (minimise tracking s.t. pack current <= eps at every node): decreasing caps
    give a real front on the same compiled solver, and the cap holds in closed loop."""
    df, summary = run_study(StudySpec("relocate_2m", method="epsilon"), executor="local",
                            workers=2, progress=False)  # fmt: skip
    assert df["eps"].iloc[0] is None or pd.isna(df["eps"].iloc[0])  # p000: no cap
    eps = df["eps"].iloc[1:].to_numpy(float)
    assert np.all(np.diff(eps) < 0)
    _check_real_tradeoff(df, summary, order="run")
    # the plant's peak current respects the cap (up to the uncapped yaw term a_diff dFdiff^2)
    assert (df["peak_current_a"].iloc[1:].to_numpy() <= eps * 1.005).all()
    assert summary["method"] == "epsilon" and summary["baseline_index"] == 0


def test_bound_is_below_every_nmpc_run_that_reaches_the_target(relocate, climb):
    from energympc.simulation.manoeuvres import get_manoeuvre
    from energympc.vehicle.parameters import load_params

    params = load_params()
    for mid, df in (("relocate_2m", relocate[1]), ("climb_1m", climb[0])):
        b = solve_bound(problem_for_manoeuvre(get_manoeuvre(mid), params), params)
        ok = df["reached"] & ~df["ground_contact"]
        assert ok.sum() == len(df)
        assert (df.loc[ok, "charge_mah"] > b["charge_mah"]).all()
        assert (df.loc[ok, "energy_wh"] > b["energy_wh"]).all()
        assert (df.loc[ok, "max_speed_mps"] <= 4.0).all()  # inside the bound's class (v_cap)
        assert (df.loc[ok, "max_tilt_deg"] < 60.0).all()


def test_rerun_of_a_finished_study_runs_nothing_and_gives_the_same_rows(relocate):
    out, df, _ = relocate
    ran = []
    df2, _ = run_study(StudySpec("relocate_2m"), executor="local", workers=2, out=out,
                       progress=False, on_result=ran.append)  # fmt: skip
    assert ran == []
    pd.testing.assert_frame_equal(df.drop(columns="pareto"), df2.drop(columns="pareto"))


def test_dask_local_cluster_gives_the_same_numbers_as_the_local_pool(relocate):
    """Two sweep points (the tracking-only and the energy-heavy end) re-run on a real dask
    LocalCluster: every number but the wall-clock solve times is identical."""
    _, df, summary = relocate
    sc = summary["scales"]
    measure = summary["measure"].split("_")[0]  # the study's: energy_wh -> energy
    base = {"manoeuvre": "relocate_2m", "measure": measure, "controller": "nmpc",
            "solver": "embedded", "mode": "rti", "nmpc": {}, "seed": 0,
            "manoeuvres_file": None, "params_file": None}  # fmt: skip
    tasks = [
        {**base, "task_id": "p000", "kind": "sweep", "weight": 0.0},
        {**base, "task_id": "p014", "kind": "sweep", "weight": float(df["weight"].iloc[14]),
         "track_scale": sc["track_scale"], "energy_scale": sc["energy_scale"]},
    ]  # fmt: skip
    rows = run_tasks(run_point, tasks, executor="dask-local", workers=2, progress=False)
    for row, (_, ref) in zip(rows, df.iloc[[0, 14]].iterrows(), strict=True):
        assert "error" not in row, row.get("error")
        for k, v in row.items():
            if k in TIMING or k == "task_id":
                continue
            r = ref[k]
            if isinstance(v, float) and math.isnan(v):
                assert pd.isna(r), k
            else:
                assert v == r, (k, v, r)


def test_pareto_cli_json_and_outputs(relocate, capsys):
    out, df, _ = relocate
    rc = main(
        ["pareto", "--manoeuvre", "relocate_2m", "--out", str(out), "--json", "--no-progress"]
    )  # fmt: skip  (resumes the fixture's study: nothing re-run)
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    for k in ("manoeuvre", "solver", "points", "knee", "saving_pct_at_10pct_tracking", "wall_s"):
        assert k in d
    assert d["solver"] == "sqp-rti/riccati-pdas"
    assert len(d["points"]) == 15
    for k in ("weight", "charge_mah", "soc_used_pct", "tracking_rms_m", "reached", "pareto",
              "energy_wh", "min_cell_voltage_v", "peak_current_a"):  # fmt: skip
        assert k in d["points"][0]
    assert d["v_min_cell"] == 3.3 and d["initial_soc_pct"] == 100.0
    # the open-loop optimum is achievable by the model: every closed-loop run uses more
    assert all(p["energy_wh"] > d["open_loop_min_energy_wh"] for p in d["points"] if p["reached"])
    assert d["bound"]["energy_wh"] <= d["open_loop_min_energy_wh"]
    assert d["bound_below_all_reached_runs"] is True
    csv = pd.read_csv(out / "relocate_2m_runs.csv")
    assert len(csv) == 15 and np.allclose(csv["charge_mah"], df["charge_mah"])
    assert (out / "relocate_2m_front.png").stat().st_size > 10_000
    md = (out / "relocate_2m_summary.md").read_text()
    assert "tracking only" in md and "knee" in md


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--manoeuvre", "nope"], "unknown manoeuvre 'nope'"),
        (["--manoeuvre", "hover", "--executor", "pool"], "--executor"),
        (["--manoeuvre", "hover", "--executor", "dask://127.0.0.1:9"], "unreachable"),
        (["--manoeuvre", "hover", "--study-id", "a/b"], "--study-id"),
    ],
)
def test_pareto_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, argv, msg):
    out = tmp_path / "o"
    assert main(["pareto", *argv, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and "\n" not in err
    assert not out.exists()


def test_bad_sweep_yaml_is_an_input_error(tmp_path, capsys):
    bad = tmp_path / "s.yaml"
    bad.write_text("manoeuvres: [relocate_2m]\nweigths: [0, 0.1, 0.2]\n")
    assert main(["pareto", "--sweep", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "unknown key 'weigths'" in capsys.readouterr().err
    bad.write_text("manoeuvres: [relocate_2m]\nweights: [0.1, 0.05, 0.2]\n")
    assert main(["pareto", "--sweep", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "key 'weights'" in capsys.readouterr().err
    bad.write_text("manoeuvres: [relocate_2m]\nnmpc: {horizon: 2}\n")
    assert main(["pareto", "--sweep", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "key 'nmpc'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# -- front maths on hand-made sets ---------------------------------------------------------------
def test_non_dominated_knee_hypervolume_and_saving():
    f1 = np.array([1.0, 1.1, 1.3, 2.0, 1.2, 1.05])  # tracking
    f2 = np.array([10.0, 6.0, 5.0, 4.8, 7.0, 9.0])  # battery
    valid = np.array([True, True, True, True, True, False])
    mask = front.non_dominated(f1, f2, valid)
    assert mask.tolist() == [True, True, True, True, False, False]  # (1.2, 7) by (1.1, 6)
    assert front.knee(f1, f2, mask) == 1  # the corner of the L
    # staircase area to ref (3, 11): by hand
    hv = front.hypervolume(f1, f2, mask, (3.0, 11.0))
    assert hv == pytest.approx(2.0 * 1 + 1.9 * 4 + 1.7 * 1 + 1.0 * 0.2)
    s, i = front.saving_at(f1, f2, valid, 0, 0.10)  # tracking <= 1.1: point 1, 40 % saved
    assert (s, i) == (pytest.approx(40.0), 1)
    assert front.saving_at(f1, f2, valid, 0, 0.0)[0] == 0.0
    mono = front.monotone_violations([0, 1, 2, 3], [1.0, 1.1, 1.05, 1.2], [10, 9, 9.5, 8])
    assert mono["battery_increases"] == 1 and mono["tracking_improvements"] == 1
