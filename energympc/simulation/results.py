"""The result of a closed-loop run: :class:`SimResult`, built from the recorded rows by
:func:`assemble_result` (the Python loop and the compiled one), with the summary metrics of
:func:`summarise` (tracking, attitude, battery, timing).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..vehicle import quaternion as quat
from ..vehicle.model import INPUT_NAMES, STATE_NAMES
from ..vehicle.parameters import Params


@dataclass
class SimResult:
    """``df``: one row per plant step (``t_s`` [s], the 14 states, inputs, ``current_a`` [A],
    ``voltage_v`` [V], ``power_w`` [W], wind [m/s], reference); ``controls``: one row per
    control step (commands, ``status``, ``mode``, ``solve_ms`` [ms]); ``steps``: the
    controller's info dicts (with predictions for NMPC); ``metrics``: summary numbers
    (``tracking_rms_m``, ``charge_used_mah``, ``energy_used_wh``, ``soc_used_pct``,
    ``controller_failures``, ``controller_exceptions``, ...).

    Example::

        res = simulate(ctrl, ref, 5.0, params)
        res.df.plot(x="t_s", y="current_a")
    """

    df: pd.DataFrame
    controls: pd.DataFrame
    metrics: dict
    steps: list = field(default_factory=list)


def assemble_result(
    rec_x,
    rec_u,
    rec_i,
    rec_v,
    rec_w,
    rec_ground,
    dt,
    reference,
    controls_df,
    steps,
    plant_params,
    energy_j,
    position_tolerance_m,
    max_impact,
    loss_j=0.0,
    exceptions=(),
) -> SimResult:
    """SimResult from the recorded plant rows (``dt`` [s] apart, from t = 0), the controls table
    and the run's totals: ``energy_j`` [J], ``loss_j`` [J], ``max_impact`` [m/s] and the
    :class:`~energympc.simulation.records.ExceptionLog` entries."""
    t_grid = np.arange(rec_x.shape[0]) * dt
    ref = reference.states(t_grid)
    df = pd.DataFrame(rec_x, columns=STATE_NAMES)
    df.insert(0, "t_s", t_grid)
    for j, n in enumerate(INPUT_NAMES):
        df[n] = rec_u[:, j]
    df["current_a"], df["voltage_v"] = rec_i, rec_v
    df["power_w"] = rec_i * rec_v
    for j, n in enumerate(("wind_n_mps", "wind_e_mps", "wind_d_mps")):
        df[n] = rec_w[:, j]
    for j, n in enumerate(("ref_pn_m", "ref_pe_m", "ref_pd_m")):
        df[n] = ref[:, 6 + j]
    for j, n in enumerate(("ref_qw", "ref_qx", "ref_qy", "ref_qz")):
        df[n] = ref[:, 9 + j]
    df["ground_contact"] = rec_ground
    metrics = summarise(df, controls_df, plant_params, energy_j, position_tolerance_m)
    metrics["loss_wh"] = loss_j / 3600.0
    metrics["max_ground_impact_mps"] = float(max_impact)
    # the run's record of unexpected exceptions inside controller steps (first time, count,
    # traceback): a bug to fix, never counted as an ordinary solver failure
    metrics["controller_exceptions"] = list(exceptions)
    return SimResult(df=df, controls=controls_df, metrics=metrics, steps=steps)


def summarise(df: pd.DataFrame, controls: pd.DataFrame, plant_params: Params, energy_j: float,
              tol_m: float = 0.05) -> dict:  # fmt: skip
    """Summary metrics of a run: position error ``e = |p - p_ref|`` [m] (final, max, RMS
    ``sqrt(mean e^2)`` over the plant rows), attitude error [deg] (RMS, final), settling time
    [s] (the first row after the last one with ``e > tol_m``; 0 if none, NaN if the run ends
    outside), SOC and charge used (``charge = dSOC/100 * capacity``), ``energy_j`` in [Wh],
    current [A], the lowest cell voltage [V], solve times [ms] and controller failures (controls
    whose status is not ``"ok"``).

    Example::

        m = summarise(res.df, res.controls, params, energy_j=540.0)
        m["tracking_rms_m"], m["energy_used_wh"]   # ..., 0.15
    """
    t = df["t_s"].to_numpy()
    pos = df[["pn_m", "pe_m", "pd_m"]].to_numpy()
    ref = df[["ref_pn_m", "ref_pe_m", "ref_pd_m"]].to_numpy()
    q = df[["qw", "qx", "qy", "qz"]].to_numpy()
    q_ref = df[["ref_qw", "ref_qx", "ref_qy", "ref_qz"]].to_numpy()
    err = np.linalg.norm(pos - ref, axis=1)
    att = np.degrees(quat.angle_error_rad(q, q_ref))
    outside = np.nonzero(err > tol_m)[0]
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == len(err) - 1:
        settling = float("nan")
    else:
        settling = float(t[outside[-1] + 1])
    cap = plant_params.battery["capacity_ah"]
    soc = df["soc_pct"].to_numpy()
    soc_used = float(soc[0] - soc[-1])
    solve = controls["solve_ms"].to_numpy() if len(controls) else np.array([np.nan])
    finite = bool(np.all(np.isfinite(df[list(STATE_NAMES)].to_numpy())))
    return {
        "duration_s": float(t[-1]),
        "final_position_error_m": float(err[-1]),
        "max_position_error_m": float(np.max(err)),
        "tracking_rms_m": float(np.sqrt(np.mean(err**2))),
        "attitude_rms_deg": float(np.sqrt(np.mean(att**2))),
        "final_attitude_error_deg": float(att[-1]),
        "settling_time_s": settling,
        "max_tilt_deg": float(np.degrees(np.max(quat.tilt_rad(q)))),
        "soc_used_pct": soc_used,
        "soc_final_pct": float(soc[-1]),
        "charge_used_mah": soc_used / 100.0 * cap * 1000.0,
        "energy_used_wh": energy_j / 3600.0,
        "peak_current_a": float(np.max(df["current_a"])),
        "min_cell_voltage_v": float(np.min(df["voltage_v"]) / plant_params.battery["cells"]),
        "mean_current_a": float(np.mean(df["current_a"])),
        "solve_ms_median": float(np.nanmedian(solve)),
        "solve_ms_p99": float(np.nanpercentile(solve, 99)),
        "solve_ms_max": float(np.nanmax(solve)),
        "controller_failures": int((controls["status"] != "ok").sum()) if len(controls) else 0,
        "ground_contact": bool(df["ground_contact"].any()),
        "finite": finite,
    }
