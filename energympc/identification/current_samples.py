"""Samples of a current-vs-throttle fit (:mod:`.current`): throttle dF [0-1] and pack current
[A], with the voltage [V], thrust [N], dFdiff and time [s] when logged, from a thrust-stand
export, a mapped CSV, a flight log or an experiment YAML; and the shipped bench recording.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError


def _check_finite(df: pd.DataFrame, cols, src):
    for c in cols:
        v = df[c].to_numpy(dtype=float)
        bad = ~np.isfinite(v)
        if bad.any():
            name = df.attrs.get("columns", {}).get(c, c)
            i = int(np.flatnonzero(bad)[0])
            raise InputError(
                f"{src}: column '{name}' row {i + 1}: empty or NaN cell; expected a number"
            )


def settled(df: pd.DataFrame, settle_s: float) -> tuple[pd.DataFrame, list[str]]:
    """Drop samples within ``settle_s`` after each throttle change (current lags the command),
    for steps that hold long enough; ramps (every sample a new level) are kept as they are."""
    notes = []
    if "t_s" not in df or settle_s <= 0:
        return df, notes
    t = df["t_s"].to_numpy()
    if np.any(np.diff(t) <= 0):
        notes.append("timestamps are not strictly increasing: no settling filter (static fit)")
        return df, notes
    u = df["dF"].to_numpy()
    change = np.concatenate([[0], np.flatnonzero(np.abs(np.diff(u)) > 1e-9) + 1, [len(u)]])
    keep = np.ones(len(u), bool)
    for a, b in zip(change[:-1], change[1:], strict=True):
        t_end = t[b - 1]
        if t_end - t[a] > 2 * settle_s:
            keep[a:b] &= t[a:b] >= t[a] + settle_s
    if keep.all():
        return df, notes
    return df.loc[keep].reset_index(drop=True), notes


def load_samples(
    path: str | Path,
    *,
    columns: dict | None = None,
    esc_range_us=None,
    settle_s: float = 0.0,
    esc_protocol: str = "auto",
    no_header: bool = False,
    sweep: int | None = None,
) -> tuple[pd.DataFrame, list[str]]:
    """Samples (dF, current_a, [voltage_v, thrust_n, dFdiff, t_s]) from a Tyto/RCbenchmark CSV
    (detected, no options), a generic CSV (``columns`` mapping; ``no_header`` with 1-based
    indices), a flight log (PX4 ULog, ArduPilot DataFlash .bin/.log: battery current against
    the mean motor output, :func:`energympc.io.battery_log.read_battery_log`), or an experiment
    YAML of kind 'current' (any recording format, e.g. bags).

    Bench exports go through :func:`energympc.io.bench.read_bench` (blank commands, DShot,
    sweeps, tare, supply current limit); what it skipped or assumed is in
    ``df.attrs['warnings']``. ``settle_s`` > 0 drops the samples that follow each throttle
    change (continuous logs); the default 0 suits Tyto steps-test exports, which record after
    the script's settling delay. ``esc_range_us`` None means 1000-2000 us (DataFlash: the log's
    MOT_PWM_MIN/MAX first).
    """
    from ..io.battery_log import _kind, read_battery_log
    from ..io.bench import read_bench

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: file not found")
    if p.suffix in (".yaml", ".yml"):
        from .experiments import load_experiment

        exp = load_experiment(p)
        if exp.kind != "current":
            raise InputError(f"{p}: key 'kind': expected 'current' for fit-current, got {exp.kind}")
        return samples_from_experiment(exp), []
    rng = tuple(esc_range_us) if esc_range_us is not None else (1000.0, 2000.0)
    if not columns and _kind(p) in ("ulog", "dataflash", "tlog", "ros2bag"):
        log = read_battery_log(p, esc_range_us=esc_range_us)
        warnings = list(log.attrs["warnings"])
        if "throttle" not in log:
            raise InputError(
                f"{p}: no motor outputs in the log (actuator_motors/actuator_outputs, RCOU or "
                "CTUN); fit-current needs the throttle"
            )
        nan = ~np.isfinite(log["throttle"].to_numpy())
        if nan.any():
            warnings.append(
                f"{int(nan.sum())} battery samples before the first motor output skipped"
            )
        log = log.loc[~nan].reset_index(drop=True)
        df = pd.DataFrame(
            {
                "t_s": log["t_s"],
                "dF": log["throttle"],
                "current_a": log["current_a"],
                "voltage_v": log["voltage_v"],
            }
        )
        df.attrs["warnings"] = warnings
    else:
        df = read_bench(p, columns=columns, esc_range_us=rng, esc_protocol=esc_protocol,
                        no_header=no_header, sweep=sweep)  # fmt: skip
    for c in ("dF", "current_a"):
        if c not in df:
            raise InputError(
                f"{p}: missing column for '{c}'"
                + (" ('Current (A)')" if c == "current_a" else " ('ESC signal (µs)')")
            )
    _check_finite(df, ["dF", "current_a"], p)
    warnings = list(df.attrs.get("warnings", []))
    for c in ("voltage_v", "thrust_n", "dFdiff"):
        if c in df and not np.isfinite(df[c].to_numpy(dtype=float)).all():
            df = df.drop(columns=c)  # optional channel with gaps: not used rather than guessed
    df, notes = settled(df, settle_s)
    df.attrs["source"] = str(p)
    df.attrs["warnings"] = warnings
    return df, notes


def samples_from_experiment(exp) -> pd.DataFrame:
    """Probe samples with the command held at their timestamps (zero-order hold)."""
    from ..io.readers import read_recording

    frames = []
    for rec in exp.recordings:
        frames += read_recording(rec, exp.base_dir, str(exp.path))
    probe = next((f for f in frames if "current_a" in f), None)
    cmd = next((f for f in frames if "dF" in f), None)
    if probe is None or cmd is None:
        raise InputError(f"{exp.path}: kind 'current' needs recordings with 'current_a' and 'dF'")
    if probe is cmd:
        df = probe.copy()
    else:
        tc = cmd["t_s"].to_numpy()
        idx = np.searchsorted(tc, probe["t_s"].to_numpy(), side="right") - 1
        ok = idx >= 0
        df = probe.loc[ok].reset_index(drop=True)
        for c in ("dF", "dFdiff"):
            if c in cmd:
                df[c] = cmd[c].to_numpy()[idx[ok]]
    df, _ = settled(df, float(exp.get("settle_s", 0.5)))
    df.attrs["source"] = str(exp.path)
    return df


SHIPPED_BENCH_CSV = "current_tyto.csv"


def shipped_bench_csv() -> Path:
    """The shipped current bench recording (Tyto/RCbenchmark export: throttle steps, current
    [A]): package data if installed with it, else the source checkout's
    ``identification/bench/`` folder.

    Example::

        fit = fit_current(shipped_bench_csv())
    """
    from importlib import resources

    pkg = resources.files("energympc") / "data" / SHIPPED_BENCH_CSV
    if pkg.is_file():
        return Path(str(pkg))
    repo = Path(__file__).resolve().parents[2] / "identification" / "bench" / SHIPPED_BENCH_CSV
    if repo.is_file():
        return repo
    raise InputError(
        f"shipped bench recording '{SHIPPED_BENCH_CSV}' not found in the package data; "
        "pass a Tyto/RCbenchmark CSV instead"
    )
