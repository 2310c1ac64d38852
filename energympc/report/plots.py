"""Figures of a closed-loop run (:class:`energympc.simulation.SimResult`): states, inputs, current,
SOC. Built on :class:`matplotlib.figure.Figure` (Agg canvas, no pyplot, no display needed), so any
command or study can call them in a worker process.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from ..io.atomic import save_figure
from ..vehicle import quaternion as quat

_NED = ("N", "E", "D")


def _figure(rows: int, title: str, height: float = 2.0) -> tuple[Figure, list]:
    fig = Figure(figsize=(8.0, 0.6 + height * rows), layout="constrained")
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    fig.suptitle(title)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    return fig, list(axes)


def states_figure(df: pd.DataFrame, title: str = "states") -> Figure:
    """Position and attitude against the reference, velocity and body rates."""
    t = df["t_s"].to_numpy()
    fig, ax = _figure(4, title)
    for c, n in zip(("pn_m", "pe_m", "pd_m"), _NED, strict=True):
        (line,) = ax[0].plot(t, df[c], label=n)
        if f"ref_{c}" in df:
            ax[0].plot(t, df[f"ref_{c}"], "--", color=line.get_color(), lw=1)
    ax[0].set_ylabel("position [m]\n(dashed: ref)")
    for c, n in zip(("vn_mps", "ve_mps", "vd_mps"), _NED, strict=True):
        ax[1].plot(t, df[c], label=n)
    ax[1].set_ylabel("velocity [m/s]")
    eul = np.degrees(quat.to_euler(df[["qw", "qx", "qy", "qz"]].to_numpy()))
    ref_eul = None
    if "ref_qw" in df:
        ref_eul = np.degrees(quat.to_euler(df[["ref_qw", "ref_qx", "ref_qy", "ref_qz"]].to_numpy()))
    for j, n in enumerate(("roll", "pitch", "yaw")):
        (line,) = ax[2].plot(t, eul[:, j], label=n)
        if ref_eul is not None:
            ax[2].plot(t, ref_eul[:, j], "--", color=line.get_color(), lw=1)
    ax[2].set_ylabel("attitude [deg]")
    for c, n in zip(("wx_radps", "wy_radps", "wz_radps"), ("x", "y", "z"), strict=True):
        ax[3].plot(t, df[c], label=n)
    ax[3].set_ylabel("body rate [rad/s]")
    for a in ax:
        a.legend(loc="upper right", fontsize="small", ncol=3)
    return fig


def inputs_figure(
    df: pd.DataFrame, controls: pd.DataFrame | None = None, title: str = "inputs"
) -> Figure:
    """Inputs at the actuators (after the delay) and, dotted, the commands as computed."""
    t = df["t_s"].to_numpy()
    fig, ax = _figure(4, title, height=1.6)
    for a, n in zip(ax, ("dR", "dP", "dF", "dFdiff"), strict=True):
        a.plot(t, df[n], label="applied")
        if controls is not None and len(controls) and f"cmd_{n}" in controls:
            a.step(controls["t_s"], controls[f"cmd_{n}"], ":", where="post", lw=1, label="command")
        a.set_ylabel(n)
    ax[0].legend(loc="upper right", fontsize="small", ncol=2)
    return fig


def current_figure(df: pd.DataFrame, title: str = "battery current") -> Figure:
    """Pack current [A] and electrical power [W]."""
    t = df["t_s"].to_numpy()
    fig, ax = _figure(2, title)
    ax[0].plot(t, df["current_a"])
    ax[0].set_ylabel("current [A]")
    ax[1].plot(t, df["power_w"], color="C3")
    ax[1].set_ylabel("power [W]")
    return fig


def soc_figure(df: pd.DataFrame, capacity_ah: float | None = None, title: str = "SOC") -> Figure:
    """State of charge [%] and, with the capacity, the charge used [mAh]."""
    t = df["t_s"].to_numpy()
    soc = df["soc_pct"].to_numpy()
    fig, ax = _figure(2 if capacity_ah else 1, title)
    ax[0].plot(t, soc)
    ax[0].set_ylabel("SOC [%]")
    if capacity_ah:
        ax[1].plot(t, (soc[0] - soc) / 100.0 * capacity_ah * 1000.0, color="C2")
        ax[1].set_ylabel("charge used [mAh]")
    return fig


def save_run_plots(result, out_dir: str | Path, capacity_ah: float | None = None,
                   prefix: str = "", title: str = "") -> list[Path]:  # fmt: skip
    """Write ``states.png``, ``inputs.png``, ``current.png``, ``soc.png`` (atomically)."""
    out_dir = Path(out_dir)
    sep = ": " if title else ""
    figs = {
        "states": states_figure(result.df, f"{title}{sep}states"),
        "inputs": inputs_figure(result.df, result.controls, f"{title}{sep}inputs"),
        "current": current_figure(result.df, f"{title}{sep}battery current"),
        "soc": soc_figure(result.df, capacity_ah, f"{title}{sep}state of charge"),
    }
    return [save_figure(out_dir / f"{prefix}{k}.png", f, dpi=110) for k, f in figs.items()]
