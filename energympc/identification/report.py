"""Fit reports: text summary, JSON and PNG (data with plateaus, fit, residuals) per experiment."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io.atomic import save_figure, write_json, write_text
from .delay import DelayFit
from .fits import Fit, InertiaFit


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def summary_lines(result) -> list[str]:
    """Human-readable lines: coefficients with 95% intervals, R2, RMSE."""
    lines = [f"{result.kind}: {result.source}"]
    for f in result.fits:
        if isinstance(f, Fit):
            lines.append(f"  {f.label}  (n={f.n}, R2={f.r2:.5f}, RMSE={f.rmse:.4g})")
            for n, c, (lo, hi) in zip(f.names, f.coef, f.ci95, strict=True):
                lines.append(f"    {n} = {_fmt(c):>10}   95% [{_fmt(lo)}, {_fmt(hi)}]")
        elif isinstance(f, InertiaFit):
            lines.append(
                f"  I_{f.axis} = {_fmt(f.inertia_kgm2)} kg m^2   95% [{_fmt(f.ci95[0])}, "
                f"{_fmt(f.ci95[1])}]  (mean period {f.period_s:.4f} s, {len(f.periods_s)} trials)"
            )
        elif isinstance(f, DelayFit):
            lines.append(
                f"  delay = {1e3 * f.delay_s:.1f} ms   95% [{1e3 * f.ci95[0]:.1f}, "
                f"{1e3 * f.ci95[1]:.1f}] ms  over {len(f.per_step)} steps (lag tau "
                f"{1e3 * f.tau_s:.0f} ms)"
            )
    if result.kind == "current":
        c = result.info["current"]
        lines += current_lines_from_dict(c)[1:]
    lines.append("  parameter updates: " + ", ".join(f"{k}={_upd(v)}" for k, v in
                                                     result.updates.items()))  # fmt: skip
    return lines


def _upd(v):
    if isinstance(v, float):
        return _fmt(v)
    if isinstance(v, dict):
        return "{...}"
    return str(v)


def current_lines_from_dict(d: dict) -> list[str]:
    lines = [f"fit-current: {d['source']}"]
    order = f", order {d['order']}" if d.get("order") else ""
    lines.append(f"  model {d['model']}{order}: " + ", ".join(
        f"{k}={_fmt(v)}" for k, v in d["coefficients"].items()))  # fmt: skip
    poly = ", ".join(_fmt(v) for v in d["polynomial_a"])
    lines.append(f"  parameter-file polynomial a = [{poly}], a_diff = {_fmt(d['a_diff'])}")
    lo, hi = d["throttle_range"]
    lines.append(
        f"  dF in [{lo:.3g}, {hi:.3g}], {d['n_points']} points at {d['n_levels']} levels, "
        f"R2 = {d['r2']:.5f}, RMSE = {d['rmse_a']:.4f} A"
    )
    if d.get("cv_rmse_a"):
        lines.append("  cross-validated RMSE by order: " + ", ".join(
            f"{k}: {v:.4f} A" for k, v in d["cv_rmse_a"].items()))  # fmt: skip
    if d.get("conversion_to_polynomial"):
        c = d["conversion_to_polynomial"]
        lines.append(
            f"  converted to a cubic at {c['at_voltage_v']:.2f} V: RMSE {c['rmse_a']:.4f} A, "
            f"max error {c['max_abs_error_a']:.4f} A"
        )
    lines.append(f"  constraint (I >= 0, dI/ddF >= 0): "
                 f"{'ACTIVE: ' if d['constraint_active'] else ''}{d['constraint']}")  # fmt: skip
    if d.get("solver"):
        lines.append(f"  solved with {d['solver']} (cvxpy)")
    for n in d.get("notes", []):
        lines.append(f"  note: {n}")
    for w in d["warnings"]:
        lines.append(f"  WARNING: {w}")
    return lines


# --------------------------------------------------------------------------------------------
def _figure_fit(result, fits):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(fits)
    has_ts = result.data is not None and "t_s" in result.data and result.plateaus
    rows = 3 if has_ts else 2
    fig, axes = plt.subplots(rows, n, figsize=(4.2 * n, 2.8 * rows), squeeze=False)
    for j, f in enumerate(fits):
        r = 0
        if has_ts and f.y_name not in result.data:
            axes[0, j].set_axis_off()  # derived quantity (eq. 11): no time series of its own
            r = 1
        elif has_ts:
            ax = axes[0, j]
            d = result.data
            ax.plot(d["t_s"], d[f.y_name], lw=0.5, color="0.5", label="200 Hz grid")
            for p in result.plateaus:
                if f.y_name in p.mean:
                    ax.plot([p.t0, p.t1], [p.mean[f.y_name]] * 2, color="tab:green", lw=2)
            ax.set_xlabel("t [s]")
            ax.set_ylabel(f.y_name)
            ax.set_title(f.label, fontsize=9)
            r = 1
        ax = axes[r, j]
        xs = np.linspace(min(f.x), max(f.x), 100)
        ax.plot(f.x, f.y, "o", color="tab:green", ms=4, label="plateau means")
        ax.plot(xs, f.predict(xs), color="tab:blue", label="fit")
        ax.set_xlabel(f.x_name)
        ax.set_ylabel(f.y_name)
        ax.legend(fontsize=7)
        ax.set_title(f"R2 {f.r2:.4f}, RMSE {f.rmse:.3g}", fontsize=9)
        ax = axes[r + 1, j]
        ax.axhline(0, color="0.6", lw=0.8)
        ax.plot(f.x, f.residuals, "o", ms=4, color="tab:red")
        ax.set_xlabel(f.x_name)
        ax.set_ylabel("residual")
    fig.tight_layout()
    return fig


def _figure_delay(result, fit: DelayFit):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = result.data
    y = result.info.get("response", "fd_n")
    steps = fit.per_step[:6]
    fig, axes = plt.subplots(1, len(steps), figsize=(2.6 * len(steps), 2.8), squeeze=False)
    for ax, s in zip(axes[0], steps, strict=False):
        m = (d["t_s"] > s["t_s"] - 0.1) & (d["t_s"] < s["t_s"] + 0.3)
        ax.plot(1e3 * (d.loc[m, "t_s"] - s["t_s"]), d.loc[m, y], ".", ms=3)
        ax.axvline(0, color="k", lw=0.8)
        ax.axvline(1e3 * s["delay_s"], color="tab:red", lw=1)
        ax.set_title(f"{s['from']:.2f}->{s['to']:.2f}: {1e3 * s['delay_s']:.1f} ms", fontsize=8)
        ax.set_xlabel("t - t_step [ms]")
    axes[0, 0].set_ylabel(y)
    fig.tight_layout()
    return fig


def _figure_inertia(fits):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(fits), figsize=(3.2 * len(fits), 2.8), squeeze=False)
    for ax, f in zip(axes[0], fits, strict=True):
        k = np.arange(1, len(f.periods_s) + 1)
        ax.plot(k, f.periods_s, "o", color="tab:green", label="trial periods")
        ax.axhline(f.period_s, color="tab:blue", label="mean")
        ax.set_xlabel("trial")
        ax.set_ylabel("period [s]")
        ax.set_title(f"I_{f.axis} = {f.inertia_kgm2:.5f} kg m^2", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _figure_current(fit):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = fit.data
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.4))
    x = d["dF"].to_numpy()
    a1.plot(x, d["current_a"], ".", ms=3, color="0.4", label="samples")
    xs = np.linspace(fit.throttle_range[0], fit.throttle_range[1], 200)
    a1.plot(xs, fit.predict(xs), color="tab:blue", label="parameter-file polynomial")
    a1.set_xlabel("dF")
    a1.set_ylabel("current [A]")
    a1.legend(fontsize=7)
    a1.set_title(f"{fit.model}: R2 {fit.r2:.4f}, RMSE {fit.rmse_a:.3f} A", fontsize=9)
    dd = d["dFdiff"].to_numpy() if "dFdiff" in d and fit.a_diff else 0.0
    a2.axhline(0, color="0.6", lw=0.8)
    a2.plot(x, d["current_a"].to_numpy() - fit.predict(x, dd), ".", ms=3, color="tab:red")
    a2.set_xlabel("dF")
    a2.set_ylabel("residual [A]")
    fig.tight_layout()
    return fig


def write_report(result, out_dir: str | Path, stem: str | None = None) -> list[Path]:
    """``<stem>.txt``, ``<stem>.json`` and ``<stem>.png`` in ``out_dir``."""
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    stem = stem or Path(result.source).stem
    paths = [
        write_text(out / f"{stem}.txt", "\n".join(summary_lines(result)) + "\n"),
        write_json(out / f"{stem}.json", result.as_dict()),
    ]
    fits = [f for f in result.fits if isinstance(f, Fit)]
    fig = None
    if fits:
        fig = _figure_fit(result, fits)
    elif result.kind == "inertia":
        fig = _figure_inertia(result.fits)
    elif result.kind == "delay":
        fig = _figure_delay(result, result.fits[0])
    elif result.kind == "current" and result.obj is not None:
        fig = _figure_current(result.obj)
    if fig is not None:
        paths.append(save_figure(out / f"{stem}.png", fig, dpi=90))
        plt.close(fig)
    return paths


def write_current_report(fit, out_dir: str | Path, stem: str = "fit_current") -> list[Path]:
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    d = fit.as_dict()
    paths = [
        write_text(out / f"{stem}.txt", "\n".join(current_lines_from_dict(d)) + "\n"),
        write_json(out / f"{stem}.json", d),
    ]
    fig = _figure_current(fit)
    paths.append(save_figure(out / f"{stem}.png", fig, dpi=90))
    plt.close(fig)
    return paths
