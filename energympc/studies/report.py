"""Outputs of a Pareto study: the CSV of runs, a PNG of the front, a markdown summary."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from ..io.atomic import save_figure, write_csv, write_text

MEASURE_LABEL = {
    "charge_mah": "charge [mAh]",
    "soc_used_pct": "SOC used [%]",
    "energy_wh": "energy [Wh]",
}


def _fmt(v, nd=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def front_figure(df: pd.DataFrame, summary: dict, battery_key: str, above_hover: bool = True):
    """Tracking RMS [m] vs battery use: all runs, the front, the knee, the tracking-only point.
    Two panels: total use and use above hover (what the controller can change)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [battery_key] + ([f"{battery_key}_above_hover"] if above_hover else [])
    fig, axes = plt.subplots(1, len(keys), figsize=(5.2 * len(keys), 4.0), squeeze=False)
    base = summary.get("baseline_index")
    knee = summary.get("knee_index")
    for ax, key in zip(axes[0], keys, strict=True):
        ok = df["reached"].astype(bool)
        ax.scatter(df.loc[~ok, key], df.loc[~ok, "tracking_rms_m"], marker="x", c="0.6",
                   label="target not reached")  # fmt: skip
        ax.scatter(df.loc[ok, key], df.loc[ok, "tracking_rms_m"], c="0.35", s=14, label="runs")
        fr = df[df["pareto"].astype(bool)].sort_values(key)
        ax.plot(fr[key], fr["tracking_rms_m"], "-o", c="tab:blue", ms=4, label="non-dominated")
        if base is not None:
            ax.scatter(df.loc[base, key], df.loc[base, "tracking_rms_m"], s=90, marker="s",
                       facecolors="none", edgecolors="tab:red", label="tracking only")  # fmt: skip
        if knee is not None:
            ax.scatter(df.loc[knee, key], df.loc[knee, "tracking_rms_m"], s=140, marker="*",
                       c="tab:orange", label="knee", zorder=5)  # fmt: skip
        label = MEASURE_LABEL.get(battery_key, battery_key)
        ax.set_xlabel(label + (" above hover" if key.endswith("above_hover") else ""))
        ax.set_ylabel("tracking RMS position error [m]")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"{summary['manoeuvre']}: tracking vs battery ({summary['solver']})", fontsize=10)
    fig.tight_layout()
    return fig


def markdown_summary(df: pd.DataFrame, summary: dict, battery_key: str) -> str:
    """Markdown table of the runs (front marked) and the headline numbers."""
    s = summary
    lines = [
        f"# Pareto study: {s['manoeuvre']}",
        "",
        f"Solver `{s['solver']}`, method `{s['method']}`, measure `{battery_key}`, "
        f"{len(df)} runs, {s['n_pareto']} non-dominated, wall {s['wall_s']:.1f} s.",
        "",
        f"- Battery saved vs tracking-only at <= 5% more tracking error: "
        f"**{s['saving_pct_at_5pct_tracking']:.2f}%** of total use, "
        f"{_fmt(s.get('saving_pct_above_hover_at_5pct_tracking'), 1)}% of use above hover.",
        f"- Battery saved vs tracking-only at <= 10% more tracking error: "
        f"**{s['saving_pct_at_10pct_tracking']:.2f}%** of total use, "
        f"{_fmt(s.get('saving_pct_above_hover_at_10pct_tracking'), 1)}% of use above hover.",
        f"- Hypervolume (normalised by the tracking-only point, ref. (2, 1)): "
        f"{_fmt(s.get('hypervolume'), 4)}.",
        f"- Hover alone would draw {s['hover_charge_mah']:.2f} mAh over the manoeuvre.",
    ]
    mono = s.get("monotonicity")
    if mono:
        lines.append(
            f"- Along increasing weight: {mono['battery_increases']} battery increases and "
            f"{mono['tracking_improvements']} tracking improvements beyond 0.5% "
            f"(worst {mono['worst_battery_increase_pct']:.2f}% / "
            f"{mono['worst_tracking_improvement_pct']:.2f}%)."
        )
    if s.get("bound"):
        b = s["bound"]
        lines.append(
            f"- Lower bound (convex relaxation): {b['charge_mah']:.2f} mAh; "
            f"tracking-only / bound = {_fmt(s.get('ratio_to_bound'), 3)}."
        )
    cols = [
        ("weight", "w", 3), ("eps", "eps", 4), ("charge_mah", "mAh", 3),
        ("charge_mah_above_hover", "mAh>hover", 3), ("soc_used_pct", "SOC %", 4),
        ("energy_wh", "Wh", 4), ("peak_current_a", "peak A", 1),
        ("tracking_rms_m", "RMS m", 4), ("attitude_rms_deg", "att deg", 2),
        ("settling_time_s", "settle s", 2), ("max_tilt_deg", "tilt deg", 1),
        ("solve_ms_median", "ms med", 2), ("solve_ms_p99", "ms p99", 2),
        ("failures", "fail", 0), ("reached", "reached", 0), ("pareto", "front", 0),
    ]  # fmt: skip
    cols = [c for c in cols if c[0] in df.columns]
    lines += ["", "| " + " | ".join(c[1] for c in cols) + " |",
              "|" + "|".join("---:" for _ in cols) + "|"]  # fmt: skip
    for i, r in df.iterrows():
        cells = [_fmt(r[c], nd) if nd else _fmt(r[c]) for c, _, nd in cols]
        mark = []
        if i == s.get("baseline_index"):
            mark.append("tracking only")
        if i == s.get("knee_index"):
            mark.append("knee")
        if mark:
            cells[0] += f" ({', '.join(mark)})"
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_outputs(folder: Path, df: pd.DataFrame, summary: dict, battery_key: str) -> dict:
    """Write ``<manoeuvre>_runs.csv``, ``_front.png``, ``_summary.md``; paths by kind."""
    import matplotlib.pyplot as plt

    folder = Path(folder)
    name = summary["manoeuvre"]
    paths = {
        "csv": write_csv(folder / f"{name}_runs.csv", df),
        "md": write_text(folder / f"{name}_summary.md", markdown_summary(df, summary, battery_key)),
    }
    fig = front_figure(df, summary, battery_key)
    try:
        paths["png"] = save_figure(folder / f"{name}_front.png", fig, dpi=120)
    finally:
        plt.close(fig)
    return {k: str(v) for k, v in paths.items()}
