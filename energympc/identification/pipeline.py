"""The report's identification pipeline (2.2.1-2.2.7) for one experiment description.

``identify(experiment, params)`` reads the recordings, preprocesses them (bias, weight, 200 Hz
grid, residual offset), averages the plateaus and fits; it returns an :class:`Identified` with
the parameter-file updates (dotted keys) and everything the report needs. Nothing is written.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..errors import InputError
from ..io.csv_reader import find_column, numeric_column, read_raw_csv
from ..io.readers import read_recording
from ..vehicle.parameters import Params, load_params
from . import preprocess as pp
from .delay import estimate_delay
from .experiments import Experiment, load_experiment
from .fits import Fit, gimbal_angles_from_forces, inertia_from_periods, polyfit
from .steps import changes, plateaus


@dataclass
class Identified:
    kind: str
    source: str
    updates: dict  # dotted parameter key -> value
    fits: list = field(default_factory=list)  # Fit | InertiaFit | DelayFit
    data: pd.DataFrame | None = None  # preprocessed 200 Hz grid
    plateaus: list = field(default_factory=list)
    info: dict = field(default_factory=dict)
    obj: object = None  # e.g. the CurrentFit of kind 'current' (not serialised)

    def as_dict(self) -> dict:
        return {
            "experiment": self.source,
            "kind": self.kind,
            "updates": self.updates,
            "fits": [f.as_dict() for f in self.fits],
            **self.info,
        }


# --------------------------------------------------------------------------------------------
def _streams(exp: Experiment) -> list[pd.DataFrame]:
    frames = []
    for rec in exp.recordings:
        frames += read_recording(rec, exp.base_dir, str(exp.path))
    return frames


def _bias(exp: Experiment, params: Params) -> tuple[dict, str]:
    if "no_load" in exp.options:
        (df,) = read_recording(exp.options["no_load"], exp.base_dir, str(exp.path))
        return pp.bias_from_no_load(df, [c for c in pp.WRENCH if c in df]), "no-load recording"
    if "bias" in exp.options:
        b = exp.options["bias"]
        if not isinstance(b, dict) or not all(isinstance(v, int | float) for v in b.values()):
            raise InputError(f"{exp.path}: key 'bias': expected a mapping channel -> number")
        return dict(b), "experiment file"
    return dict(params.data["sensor_bias"]), "parameter file sensor_bias"


def prepared(exp: Experiment, params: Params) -> tuple[pd.DataFrame, list, dict]:
    """Raw streams -> bias removed, weight compensated, 200 Hz grid, residual offset removed."""
    frames = _streams(exp)
    bias, bias_src = _bias(exp, params)
    mass = float(exp.get("mass_kg", params.mass_kg))
    frames = [pp.compensate_weight(pp.remove_bias(f, bias), mass, params.gravity_mps2)
              if any(c in f for c in pp.WRENCH) else f for f in frames]  # fmt: skip
    df = pp.resample(frames, float(exp.get("rate_hz", 200.0)))
    df.attrs["source"] = str(exp.path)
    missing_inputs = [c for c in pp.INPUTS if c not in df]
    for c in missing_inputs:  # inputs a recording does not log were held at zero
        df[c] = 0.0
    offsets = {}
    if exp.get("residual_offset", True):
        df, offsets = pp.remove_residual_offset(df, [c for c in pp.WRENCH if c in df])
    info = {
        "bias": {"source": bias_src, **bias},
        "mass_kg": mass,
        "residual_offset": offsets,
        "rate_hz": float(exp.get("rate_hz", 200.0)),
        "inputs_not_logged": missing_inputs,
    }
    return df, frames, info


def _need(df, channels, exp):
    missing = [c for c in channels if c not in df]
    if missing:
        have = [c for c in df.columns if c != "t_s"]
        raise InputError(
            f"{exp.path}: kind '{exp.kind}' needs channel(s) {', '.join(missing)}; the recordings "
            f"give {', '.join(have)} (map them in 'columns' or 'topics')"
        )


def _plateaus(df, exp, channels):
    return plateaus(
        df,
        pp.INPUTS,
        channels,
        settle_s=float(exp.get("settle_s", 1.0)),
        tail_s=float(exp.get("tail_s", 0.1)),
    )


def _level(pl, name):
    return pl.level[pp.INPUTS.index(name)]


def _mode(values):
    vals, counts = np.unique(np.round(values, 6), return_counts=True)
    return float(vals[np.argmax(counts)])


def _fit(pls, x_name, y_name, order, label, exp, where=None) -> Fit:
    sel = [p for p in pls if where is None or where(p)]
    x = np.array([_level(p, x_name) for p in sel])
    y = np.array([p.mean[y_name] for p in sel])
    return polyfit(x, y, order, label=label, x_name=x_name, y_name=y_name, src=str(exp.path))


def _line(fit: Fit) -> dict:
    return {"c1": float(fit.coef[0]), "c0": float(fit.coef[1])}


# --------------------------------------------------------------------------------------------
def identify_thrust(exp, params):
    df, _, info = prepared(exp, params)
    _need(df, ["fd_n"], exp)
    pls = _plateaus(df, exp, ["fd_n"])
    f = _fit(pls, "dF", "fd_n", 2, "thrust F_D(dF), eq. 7", exp)
    up = {f"thrust_n.{n}": float(c) for n, c in zip(f.names, f.coef, strict=True)}
    return Identified("thrust", str(exp.path), up, [f], df, pls, info)


def identify_diff_torque(exp, params):
    df, _, info = prepared(exp, params)
    _need(df, ["tz_nm"], exp)
    chans = [c for c in ("tz_nm", "fd_n") if c in df]
    pls = _plateaus(df, exp, chans)
    dF0 = _mode([_level(p, "dF") for p in pls if _level(p, "dF") > 0])
    at = lambda p: abs(_level(p, "dF") - dF0) < 1e-6  # noqa: E731 -- "at dF constant" (2.2.3)
    f = _fit(pls, "dFdiff", "tz_nm", 2, "yaw torque T_z(dFdiff), eq. 8", exp, at)
    fits = [f]
    if "fd_n" in chans:  # the report notes the small F_D change; shown, not written
        fits.append(_fit(pls, "dFdiff", "fd_n", 2, "F_D(dFdiff) (not a model term)", exp, at))
    up = {f"diff_torque_nm.{n}": float(c) for n, c in zip(f.names, f.coef, strict=True)}
    info["dF_constant"] = dF0
    return Identified("diff_torque", str(exp.path), up, fits, df, pls, info)


def _vectoring_plateaus(exp, params):
    df, frames, info = prepared(exp, params)
    _need(df, ["fn_n", "fe_n", "fd_n"], exp)
    chans = [c for c in ("fn_n", "fe_n", "fd_n", "tx_nm", "ty_nm") if c in df]
    pls = _plateaus(df, exp, chans)
    dF0 = _mode([_level(p, "dF") for p in pls if _level(p, "dF") > 0])
    info["dF_constant"] = dF0
    at = [p for p in pls if abs(_level(p, "dF") - dF0) < 1e-6]
    dp_sweep = lambda p: abs(_level(p, "dR")) < 1e-6  # noqa: E731
    dr_sweep = lambda p: abs(_level(p, "dP")) < 1e-6  # noqa: E731
    return df, pls, at, dp_sweep, dr_sweep, info


def identify_vectoring(exp, params):
    df, pls, at, dp_sweep, dr_sweep, info = _vectoring_plateaus(exp, params)
    fits, up = [], {}
    for key, x, y, label, sel in (
        ("fn_dp_n", "dP", "fn_n", "F_N(dP), eq. 9", dp_sweep),
        ("fe_dr_n", "dR", "fe_n", "F_E(dR), eq. 9", dr_sweep),
        ("ty_dp_nm", "dP", "ty_nm", "T_y(dP), eq. 10", dp_sweep),
        ("tx_dr_nm", "dR", "tx_nm", "T_x(dR), eq. 10", dr_sweep),
    ):
        if y not in df:
            continue
        f = _fit(at, x, y, 1, label, exp, sel)
        fits.append(f)
        for n, v in _line(f).items():
            up[f"vectoring.{key}.{n}"] = v
    return Identified("vectoring", str(exp.path), up, fits, df, pls, info)


def identify_gimbal(exp, params):
    method = exp.get("method", "photos")
    sym = bool(exp.get("symmetric", True))
    if method == "photos":
        frames = _streams(exp)
        df = pd.concat(frames, axis=1)
        _need(df, ["dR", "theta_x_deg"], exp)
        f = polyfit(df["dR"], df["theta_x_deg"], 1, label="theta_x(dR) from photos, eq. 12",
                    x_name="dR", y_name="theta_x_deg", src=str(exp.path))  # fmt: skip
        fits = [f]
        up = {f"gimbal_deg.x.{n}": v for n, v in _line(f).items()}
        if "theta_y_deg" in df and "dP" in df:
            g = polyfit(df["dP"], df["theta_y_deg"], 1, label="theta_y(dP) from photos",
                        x_name="dP", y_name="theta_y_deg", src=str(exp.path))  # fmt: skip
            fits.append(g)
            up.update({f"gimbal_deg.y.{n}": v for n, v in _line(g).items()})
        elif sym:
            up.update({f"gimbal_deg.y.{n}": v for n, v in _line(f).items()})
        return Identified("gimbal", str(exp.path), up, fits, df, [], {"method": method})
    df, pls, at, dp_sweep, dr_sweep, info = _vectoring_plateaus(exp, params)
    fn, fe, fd = (np.array([p.mean[c] for p in at]) for c in ("fn_n", "fe_n", "fd_n"))
    tx, ty = gimbal_angles_from_forces(fn, fe, fd)
    dR = np.array([_level(p, "dR") for p in at])
    dP = np.array([_level(p, "dP") for p in at])
    xs = np.array([dr_sweep(p) for p in at])
    ys = np.array([dp_sweep(p) for p in at])
    fx = polyfit(dR[xs], tx[xs], 1, label="theta_x(dR) from forces, eq. 11-12", x_name="dR",
                 y_name="theta_x_deg", src=str(exp.path))  # fmt: skip
    fy = polyfit(dP[ys], ty[ys], 1, label="theta_y(dP) from forces, eq. 11-12", x_name="dP",
                 y_name="theta_y_deg", src=str(exp.path))  # fmt: skip
    up = {f"gimbal_deg.x.{n}": v for n, v in _line(fx).items()}
    y_line = _line(fx) if sym else _line(fy)
    up.update({f"gimbal_deg.y.{n}": v for n, v in y_line.items()})
    info["method"] = method
    return Identified("gimbal", str(exp.path), up, [fx, fy], df, pls, info)


def identify_inertia(exp, params):
    rec = exp.recordings[0]
    path = exp.base_dir / rec["file"]
    if not path.exists():
        raise InputError(f"{path}: file not found (named in {exp.path})")
    raw = read_raw_csv(path)
    cols = rec.get("columns") or {}
    col = {k: find_column(raw, cols.get(k, k), path)
           for k in ("axis", "oscillations", "total_time_s")}  # fmt: skip
    n_osc = numeric_column(raw, col["oscillations"], path)
    total = numeric_column(raw, col["total_time_s"], path)
    if (n_osc <= 0).any() or (total <= 0).any():
        raise InputError(f"{path}: columns oscillations and total_time_s must be positive")
    axis = raw[col["axis"]].astype(str).str.strip().str.lower()
    bad = ~axis.isin(["xx", "yy", "zz"])
    if bad.any():
        i = int(np.flatnonzero(bad.to_numpy())[0])
        raise InputError(f"{path}: column '{col['axis']}' row {i + 1}: expected xx, yy or zz")
    mass = float(exp.get("mass_kg", params.mass_kg))
    fits, up = [], {}
    for ax in ("xx", "yy", "zz"):
        sel = (axis == ax).to_numpy()
        if not sel.any():
            continue
        f = inertia_from_periods(ax, total[sel] / n_osc[sel], mass, params.gravity_mps2,
                                 float(exp.get("string_spacing_m")),
                                 float(exp.get("string_length_m")), src=str(path))  # fmt: skip
        fits.append(f)
        up[f"inertia_kgm2.{ax}"] = f.inertia_kgm2
    return Identified("inertia", str(exp.path), up, fits, None, [], {"mass_kg": mass})


def identify_delay(exp, params):
    df, frames, info = prepared(exp, params)
    u_name = exp.get("input", "dF")
    y_name = exp.get("response", "fd_n")
    _need(df, [u_name, y_name], exp)
    cmd = next((f for f in frames if u_name in f and "t_s" in f), None)
    if cmd is None:
        raise InputError(f"{exp.path}: no recording logs the input '{u_name}' with time")
    # exact change instants from the raw command log, not the 5 ms grid
    steps = changes(cmd["t_s"].to_numpy(), cmd[u_name].to_numpy())
    fit = estimate_delay(
        df["t_s"].to_numpy(),
        df[y_name].to_numpy(),
        steps,
        direction=exp.get("direction", "down"),
        min_change=float(exp.get("min_step", 0.05)),
        src=str(exp.path),
    )
    info.update({"input": u_name, "response": y_name})
    return Identified("delay", str(exp.path), {"input_delay_s": fit.delay_s}, [fit], df, [], info)


def identify_bias(exp, params):
    (df,) = read_recording(exp.recordings[0], exp.base_dir, str(exp.path))
    b = pp.bias_from_no_load(df, [c for c in pp.WRENCH if c in df])
    up = {f"sensor_bias.{pp.BIAS_KEYS[c]}": v for c, v in b.items()}
    return Identified("bias", str(exp.path), up, [], df, [], {"bias": b})


def identify_current(exp, params):
    from .current import fit_current
    from .current_samples import samples_from_experiment

    fit = fit_current(samples_from_experiment(exp), params=params, source=str(exp.path),
                      order=exp.get("order"), model=exp.get("model", "poly"),
                      with_diff=bool(exp.get("with_diff", False)))  # fmt: skip
    up = {f"battery.{k}": v for k, v in fit.battery_section().items()}
    return Identified(
        "current", str(exp.path), up, [], None, [], {"current": fit.as_dict()}, obj=fit
    )


IDENTIFIERS = {
    "thrust": identify_thrust,
    "diff_torque": identify_diff_torque,
    "vectoring": identify_vectoring,
    "gimbal": identify_gimbal,
    "inertia": identify_inertia,
    "delay": identify_delay,
    "bias": identify_bias,
    "current": identify_current,
}


def identify(experiment: Experiment | str, params: Params | None = None) -> Identified:
    """Run one experiment description through the pipeline (nothing is written)."""
    exp = experiment if isinstance(experiment, Experiment) else load_experiment(experiment)
    return IDENTIFIERS[exp.kind](exp, params or load_params())
