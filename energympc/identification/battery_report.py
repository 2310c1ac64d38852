"""The report phase of :func:`~.battery_fit.fit_battery`: the text summary, the JSON and plot
(``fit_battery.json``, ``fit_battery.png``) and the parameter-file keys a fit changed.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .battery_fit import BatteryFit


def battery_lines(fit: BatteryFit) -> list[str]:
    """Text summary of a fit."""
    iv = fit.intervals_95

    def ci(name, f=1.0, unit=""):
        if name not in iv:
            return ""
        lo, hi = iv[name]
        return f"   95% [{lo * f:.4g}, {hi * f:.4g}]{unit}"

    lines = [
        f"fit-battery: {fit.source} ({fit.n_series}S{fit.n_parallel}P, {fit.capacity_ah:g} Ah, "
        f"{fit.n_samples} samples)",
        f"  R0 = {fit.r0_ohm * 1e3:.3f} mOhm per cell{ci('r0_ohm', 1e3, ' mOhm')}",
    ]
    for j, (r, tau) in enumerate(fit.rc):
        lines.append(
            f"  RC{j + 1}: R = {r * 1e3:.3f} mOhm{ci(f'rc{j + 1}_r_ohm', 1e3)}, "
            f"tau = {tau:.4g} s{ci(f'rc{j + 1}_tau_s')}"
        )
    for k, v in fit.from_log.items():
        lines.append(f"  from the log: {k} = {v['value']:g} ({v['source']})")
    if fit.model_choice:
        mc = fit.model_choice
        lines.append(
            f"  model: --rc {mc['rc']} --method {mc['method']}, chosen by {mc['by']}: "
            + ", ".join(_candidate(c) for c in mc["candidates"])
        )
    lines.append(f"  OCV: {fit.ocv_correction}")
    if fit.capacity_fitted:
        q = ci("capacity_ah", 1.0, " Ah")
        lines.append(f"  capacity (fitted) = {fit.capacity_ah:.4g} Ah{q}")
    lines.append(
        f"  SOC {fit.soc_range_pct[0]:.1f}-{fit.soc_range_pct[1]:.1f} %, start {fit.soc0_pct:.1f} %"
    )
    if fit.method == "map":
        lines.append(f"  delay of the voltage behind the current = {fit.delay_s:+.3f} s")
    lines.append(f"  RMSE (fit) = {fit.rmse_mv_per_cell:.2f} mV per cell")
    if fit.validate_fraction is not None:
        vp = fit.validation_parts
        parts = ", ".join(
            f"{k} {vp[k]:.1f} ({vp['n_' + k]} samples)" for k in ("loaded", "rest") if k in vp
        )
        head = f"  RMSE (last {100 * fit.validate_fraction:.0f} % predicted)"
        if fit.validation_refused:
            lines.append(f"{head}: refused ({fit.validation_refused})")
        else:
            lines.append(f"{head} = {fit.validation_rmse_mv_per_cell:.2f} mV per cell ({parts})")
    lines += [f"  warning: {w}" for w in fit.warnings]
    return lines


def _candidate(c: dict) -> str:
    name = f"{c['rc']} RC {c['method']}"
    if "skipped" in c:
        return f"{name} skipped"
    rmse = f"{name} {c['inner_validation_rmse_mv_per_cell']:.1f} mV/cell"
    if "refused" in c:
        return rmse + " (refused)"
    excess, se = c.get("mse_above_best_mv2_per_cell2"), c.get("mse_above_best_se_mv2_per_cell2")
    if excess is not None and excess > 0:  # the best itself has no excess
        rmse += f" (MSE +{excess:.0f} +- {se:.0f} mV^2 over the best)"
    return rmse


def write_battery_report(fit: BatteryFit, out_dir: str | Path) -> list[Path]:
    """fit_battery.json and fit_battery.png (measured vs predicted voltage, residual, current)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io.atomic import save_figure, write_json

    out = Path(out_dir)
    d = fit.data
    fig, ax = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True, height_ratios=[3, 1.3, 1.3])
    fitp = d.part == "fit"
    ax[0].plot(d.t_s, d.voltage_v, color="0.3", lw=1.0, label="measured")
    ax[0].plot(d.t_s[fitp], d.predicted_v[fitp], color="tab:blue", lw=1.0, label="fitted model")
    if (~fitp).any():
        ax[0].plot(d.t_s[~fitp], d.predicted_v[~fitp], color="tab:red", lw=1.0, label="predicted")
        for a in ax:
            a.axvline(d.t_s[~fitp].iloc[0], color="0.5", ls="--", lw=0.8)
    ax[0].set_ylabel("pack voltage [V]")
    title = f"{Path(fit.source).name}: RMSE {fit.rmse_mv_per_cell:.1f} mV/cell (fit)"
    if fit.validation_refused:
        title += ", prediction refused as a validation"
    elif fit.validation_rmse_mv_per_cell is not None:
        title += f", {fit.validation_rmse_mv_per_cell:.1f} mV/cell (predicted)"
    ax[0].set_title(title, fontsize=10)
    ax[0].legend(fontsize=8)
    ax[1].plot(d.t_s, 1e3 * (d.predicted_v - d.voltage_v) / fit.n_series, lw=0.8, color="k")
    ax[1].set_ylabel("error [mV/cell]")
    ax[2].plot(d.t_s, d.current_a, lw=0.8, color="tab:green")
    ax[2].set_ylabel("current [A]")
    ax[2].set_xlabel("time [s]")
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    paths = [save_figure(out / "fit_battery.png", fig, dpi=110)]
    plt.close(fig)
    paths.append(write_json(out / "fit_battery.json", fit.as_dict()))
    return paths


def params_updates(prior, fitted) -> dict:
    """Dotted ``battery.*`` keys whose value the fit changed (from ``to_yaml_dict``)."""
    before, after = _flat(prior.to_yaml_dict()), _flat(fitted.to_yaml_dict())
    return {f"battery.{k}": v for k, v in after.items() if k not in before or before[k] != v}


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + "."))
        else:
            out[key] = v.tolist() if isinstance(v, np.ndarray) else v
    return out
