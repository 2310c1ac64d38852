"""The estimators over a flight log (issue 19, Build 5): ``energympc estimate LOG``.

The log is read by :func:`energympc.io.read_battery_log` (PX4 ULog ``battery_status``,
ArduPilot DataFlash BAT/CURR, text or binary; a bench CSV), whose samples (t_s, voltage_v,
current_a) go through every estimator (:func:`~.common.run`).

The pack the estimators are given: the shipped default cell (OCV, RC pairs; see
:mod:`energympc.battery.parameters`) with, each from the first place that has it,

- cells: ``cells`` (``--cells``), else the log's (PX4 ``BAT1_N_CELLS``), else a one-line error
  (ArduPilot has no cell-count parameter);
- capacity [Ah]: ``capacity_ah``, else the log's (``BATT_CAPACITY``, ``BAT1_CAPACITY``), else a
  one-line error asking for ``--capacity-ah`` (the SOC axis has no scale without it);
- R0 per cell: the log's ``BAT1_R_INTERNAL``, else the default cell's;
- the PX4-style baseline's V_EMPTY / V_CHARGED: the ULog's ``BAT1_V_EMPTY`` / ``BAT1_V_CHARGED``,
  else its defaults (ArduPilot's MOT_BAT_VOLT_* are a thrust-compensation range, not these).

The coulomb reference, against which the SOC traces are scored:

    SOC_ref(t) = SOC_rest - 100 (q(t) - q(t_rest)) / (3600 Q),   q(t_k) = sum_j<k I_j dt_j  [As]

(the measured current held over each interval, as the estimators hold it), with SOC_rest the
SOC whose open-circuit voltage is V + R0 I at the last sample of the first rest (|I| <=
max(0.5 A, 5 % of the 95th-percentile current)) within the first 60 s; without one, the first
sample's. ``initial_soc_offset_pct`` starts every estimator that far from SOC_ref(0) (the other
way when that would leave 0-100 %); without it each starts by its own rule.

Figures per estimator, over the samples at least ``AFTER_S`` (60 s) after the first:
``max_soc_error_after_60s_pct`` = max |SOC - SOC_ref|, ``soc_rmse_after_60s_pct``,
``innovation_rms_mv_per_cell`` (measured minus predicted voltage, per cell; also over the whole
log), the pack resistance at the end (``r0_scale`` x the pack's R0), and the remaining time to
the reserve at the end (:mod:`.remaining`) at the log's flight current (the mean over the
samples above the rest current).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..battery.parameters import BatteryParams
from ..errors import InputError
from . import ESTIMATORS
from .common import run
from .model import PackModel
from .remaining import remaining_from_estimate, remaining_time_s

AFTER_S = 60.0  # the figures skip the first minute: the time an estimator is given to converge
REST_MIN_A, REST_FRACTION, REST_WITHIN_S = 0.5, 0.05, 60.0
#: issue 19, "It must show" 3 (with a 30 % initial offset)
TARGETS = {"max_soc_error_after_60s_pct": 2.0, "innovation_rms_mv_per_cell": 40.0}
TRACE_COLUMNS = ("soc_pct", "soc_std_pct", "v_rc1_v", "v_rc2_v", "r0_scale", "capacity_scale",
                 "current_bias_a", "innovation_v", "innovation_std_v", "nis", "accepted",
                 "reason", "resting_voltage_v")  # fmt: skip


def finite(x) -> float | None:
    """``x`` as a float, None when it is not finite (JSON has no NaN or infinity)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def parse_estimators(text: str | None, option: str = "--estimators") -> tuple:
    """The names of a comma-separated list (None: all of :data:`ESTIMATORS`, in its order)."""
    if text is None:
        return tuple(ESTIMATORS)
    names = tuple(s.strip() for s in str(text).split(",") if s.strip())
    bad = [n for n in names if n not in ESTIMATORS]
    if not names or bad:
        got = ", ".join(repr(n) for n in bad) if bad else repr(text)
        raise InputError(f"{option}: expected a comma-separated list of {', '.join(ESTIMATORS)}; "
                         f"got {got}")  # fmt: skip
    return tuple(dict.fromkeys(names))


def check_reserve(reserve_pct: float, option: str = "--reserve-pct") -> float:
    if not (math.isfinite(reserve_pct) and 0.0 <= reserve_pct < 100.0):
        raise InputError(f"{option}: expected a SOC reserve in [0, 100) %, got {reserve_pct:g}")
    return float(reserve_pct)


def _parameter_name(source: str) -> str:
    """'PARM BATT_CAPACITY = 4000 mAh' -> 'BATT_CAPACITY'."""
    return source.split(" = ")[0].split()[-1]


@dataclass
class LogSettings:
    """The pack of the module docstring, what of it came from the log, the baseline's options."""

    pack: BatteryParams
    from_log: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    px4_options: dict = field(default_factory=dict)


def log_settings(df: pd.DataFrame, *, cells: int | None, capacity_ah: float | None,
                 src: str, base: BatteryParams | None = None) -> LogSettings:  # fmt: skip
    """The module docstring's order for cells, capacity, R0 and the PX4 voltages."""
    from ..io.log_params import LogBatteryParams

    lp = df.attrs.get("log_params") or LogBatteryParams()
    base = base or BatteryParams.default()
    from_log, notes = {}, []
    if cells is None:
        if lp.cells is None:
            raise InputError(f"{src}: the log carries no cell count (ArduPilot has no such "
                             "parameter; PX4 logs BAT1_N_CELLS); give --cells N")  # fmt: skip
        cells = int(lp.cells)
        from_log["cells"] = {"value": cells, "source": lp.sources["cells"]}
        notes.append(f"cells {cells} from the log's {_parameter_name(lp.sources['cells'])}")
    if not (isinstance(cells, int) and cells >= 1):
        raise InputError(f"--cells: expected a positive integer, got {cells!r}")
    if capacity_ah is None:
        if lp.capacity_ah is None:
            raise InputError(f"{src}: no capacity in the log (BATT_CAPACITY / BAT1_CAPACITY); "
                             "give --capacity-ah Q (the pack's, Ah)")  # fmt: skip
        capacity_ah = float(lp.capacity_ah)
        where = _parameter_name(lp.sources["capacity_ah"])
        from_log["capacity_ah"] = {"value": capacity_ah, "source": lp.sources["capacity_ah"]}
        notes.append(f"capacity {capacity_ah:.1f} Ah from the log's {where}")
    if not (math.isfinite(capacity_ah) and capacity_ah > 0):
        raise InputError(f"--capacity-ah: expected a capacity > 0 Ah, got {capacity_ah:g}")
    r0 = base.r0_ohm
    if lp.r_internal_ohm is not None:
        r0 = float(lp.r_internal_ohm)
        from_log["r0_ohm_per_cell"] = {"value": r0, "source": lp.sources["r_internal_ohm"]}
        notes.append(f"R0 {1e3 * r0:.2f} mOhm per cell from the log's "
                     f"{_parameter_name(lp.sources['r_internal_ohm'])}")  # fmt: skip
    px4 = {}
    for key, name in (("v_empty_cell_v", "V_EMPTY"), ("v_charged_cell_v", "V_CHARGED")):
        v, s = getattr(lp, key), lp.sources.get(key, "")
        if v is not None and s.startswith("ULog"):
            px4[key] = float(v)
            from_log[f"px4_{key}"] = {"value": float(v), "source": s}
            notes.append(f"px4 baseline {name} {v:.2f} V per cell from the log's "
                         f"{_parameter_name(s)}")  # fmt: skip
    pack = base.replace(n_series=int(cells), n_parallel=1, capacity_ah=float(capacity_ah),
                        r0_ohm=r0, r0_soc_pct=None, r0_table_ohm=None,
                        where=str(src))  # fmt: skip
    return LogSettings(pack, from_log, notes, px4)


def rest_current_a(current_a: np.ndarray) -> float:
    """The current at or below which a sample counts as rest [A] (module docstring)."""
    return max(REST_MIN_A, REST_FRACTION * float(np.percentile(current_a, 95)))


def coulomb_reference(df: pd.DataFrame, pack: BatteryParams) -> tuple[np.ndarray, dict]:
    """(SOC_ref per sample [%], how it was started) of the module docstring."""
    t = df["t_s"].to_numpy(float)
    i = df["current_a"].to_numpy(float)
    v = df["voltage_v"].to_numpy(float)
    q_as = np.concatenate([[0.0], np.cumsum(i[:-1] * np.diff(t))])
    rest = (np.abs(i) <= rest_current_a(i)) & (t <= t[0] + REST_WITHIN_S)
    if rest.any():
        k0 = int(np.argmax(rest))
        k = k0
        while k + 1 < len(t) and abs(i[k + 1]) <= rest_current_a(i):
            k += 1
        how = (f"rest at t = {t[k0]:.1f}-{t[k]:.1f} s: the SOC whose open-circuit voltage is the "
               "last rest sample's V + R0 I")  # fmt: skip
    else:
        k = 0
        how = ("no rest in the first 60 s: the SOC whose open-circuit voltage is the first "
               "sample's V + R0 I (its RC sag not removed)")  # fmt: skip
    v_oc = v[k] + pack.r0_pack_ohm * i[k]
    soc_rest = PackModel(pack).soc_at_rest_pct(v_oc)
    soc = soc_rest - 100.0 * (q_as - q_as[k]) / (3600.0 * pack.capacity_ah)
    info = {"method": "coulomb counting of the measured current (held over each interval) "
                      "with the capacity, from the SOC at rest",
            "start": how, "rest_t_s": float(t[k]), "rest_open_circuit_v": float(v_oc),
            "soc_at_rest_pct": float(soc_rest)}  # fmt: skip
    return soc, info


def offset_start(ref0_pct: float, offset_pct: float) -> tuple[float, str]:
    """The estimators' initial SOC ``offset_pct`` away from the reference's start (the other
    way when that leaves 0-100 %; clipped when both do)."""
    start = ref0_pct + offset_pct
    if 0.0 <= start <= 100.0:
        return start, ""
    other = ref0_pct - offset_pct
    if 0.0 <= other <= 100.0:
        return other, (f"initial SOC offset {offset_pct:+g} % leaves 0-100 % from the reference's "
                       f"{ref0_pct:.1f} %: applied the other way, {other:.1f} %")  # fmt: skip
    start = min(max(start, 0.0), 100.0)
    return start, f"initial SOC offset {offset_pct:+g} % clipped to {start:.1f} %"


def _figures(t, table: pd.DataFrame, ref: np.ndarray, pack: BatteryParams, *,
             flight_a: float, reserve_pct: float) -> dict:  # fmt: skip
    """The figures of the module docstring for one estimator's run table."""
    acc = table["accepted"].to_numpy(bool)
    after = acc & (t >= t[0] + AFTER_S)
    err = table["soc_pct"].to_numpy(float) - ref
    innov = table["innovation_v"].to_numpy(float)

    def rms_mv(mask):
        x = innov[mask & np.isfinite(innov)]
        return 1e3 * float(np.sqrt(np.mean(x**2))) / pack.n_series if x.size else math.nan

    last = table[acc].iloc[-1] if acc.any() else table.iloc[-1]
    e_after = err[after]
    return {
        "soc_after_first_sample_pct": finite(table["soc_pct"].iloc[0]),
        "final_soc_pct": finite(last["soc_pct"]),
        "max_soc_error_after_60s_pct": finite(np.max(np.abs(e_after))) if e_after.size else None,
        "soc_rmse_after_60s_pct": (finite(np.sqrt(np.mean(e_after**2)))
                                   if e_after.size else None),
        "innovation_rms_mv_per_cell": finite(rms_mv(after)),
        "innovation_rms_whole_log_mv_per_cell": finite(rms_mv(acc)),
        "resistance_ohm": finite(last["r0_scale"] * pack.r0_pack_ohm),
        "capacity_scale": finite(last.get("capacity_scale", math.nan)),
        "current_bias_a": finite(last.get("current_bias_a", math.nan)),
        "remaining_time_to_reserve_s": finite(remaining_from_estimate(last, pack, flight_a,
                                                                      reserve_pct)),
        "rejected_samples": int((~acc).sum()),
    }  # fmt: skip


@dataclass
class LogEstimates:
    """What :func:`estimate_log` returns: the settings, the reference, one trace per estimator
    (``traces``: samples, SOC_ref and the run table) and their figures."""

    source: str
    settings: LogSettings
    reference: dict
    traces: dict
    figures: dict
    summary: dict
    warnings: list

    def as_dict(self) -> dict:
        """The JSON of ``energympc estimate LOG``."""
        targets = [{"estimator": n, "figure": k, "value": f[k], "limit": lim,
                    "holds": f[k] is not None and f[k] <= lim}
                   for n, f in self.figures.items() for k, lim in TARGETS.items()]  # fmt: skip
        p = self.settings.pack
        return {
            "file": self.source, **self.summary,
            "pack": {"cells": p.n_series, "capacity_ah": p.capacity_ah,
                     "r0_ohm_per_cell": p.r0_ohm, "rc": [list(rc) for rc in p.rc],
                     "ocv": "the default cell's (energympc/battery/parameters.py)"},
            "from_log": self.settings.from_log, "notes": self.settings.notes,
            "reference": self.reference, "estimators": self.figures,
            "targets": targets, "warnings": self.warnings,
        }  # fmt: skip

    def lines(self) -> list[str]:
        """The text output."""
        s, r = self.summary, self.reference
        out = [
            f"{self.source}: {s['samples']} samples over {s['duration_s']:.0f} s; "
            f"{self.settings.pack.n_series} cells, {self.settings.pack.capacity_ah:g} Ah"
        ]
        out += [f"note: {n}" for n in self.settings.notes]
        out.append(f"coulomb reference: {r['initial_soc_pct']:.1f} -> {r['final_soc_pct']:.1f} % "
                   f"({r['start']})")  # fmt: skip
        out.append(f"{'estimator':<10} {'max err>60s %':>13} {'rmse>60s %':>10} "
                   f"{'innov mV/cell':>13} {'R ohm':>8} {'to reserve s':>12}")  # fmt: skip

        def fmt(x, spec):
            return format(x, spec) if x is not None else "-"

        for n, f in self.figures.items():
            out.append(f"{n:<10} {fmt(f['max_soc_error_after_60s_pct'], '13.2f')} "
                       f"{fmt(f['soc_rmse_after_60s_pct'], '10.2f')} "
                       f"{fmt(f['innovation_rms_mv_per_cell'], '13.1f')} "
                       f"{fmt(f['resistance_ohm'], '8.4f')} "
                       f"{fmt(f['remaining_time_to_reserve_s'], '12.0f')}")  # fmt: skip
        out += [f"warning: {w}" for w in self.warnings]
        return out

    def write(self, folder: str | Path) -> list[Path]:
        """``estimate_<name>.csv`` per estimator and ``estimate.json``, all or none (atomic)."""
        from ..io.atomic import final_paths, staged_folder, write_csv, write_json

        with staged_folder(folder) as tmp:
            paths = [write_csv(Path(tmp) / f"estimate_{n}.csv", tr)
                     for n, tr in self.traces.items()]  # fmt: skip
            paths.append(write_json(Path(tmp) / "estimate.json", self.as_dict()))
        return final_paths(paths, tmp, folder)


def _trace(df: pd.DataFrame, ref: np.ndarray, table: pd.DataFrame) -> pd.DataFrame:
    out = df[["t_s", "voltage_v", "current_a"]].reset_index(drop=True).copy()
    out["soc_ref_pct"] = ref
    for c in TRACE_COLUMNS:
        if c in table and not (table[c].dtype.kind == "f" and table[c].isna().all()):
            out[c] = table[c].to_numpy()
    return out


def estimate_log(path: str | Path, *, cells: int | None = None, capacity_ah: float | None = None,
                 initial_soc_offset_pct: float | None = None, estimators=None,
                 reserve_pct: float = 20.0,
                 params_file: str | None = None) -> LogEstimates:  # fmt: skip
    """Run ``estimators`` (names, or one comma-separated string; None: all) over the battery log
    ``path`` (module docstring); ``params_file``: the pack model from that parameter file's
    battery section (its cells and capacity unless ``cells`` / ``capacity_ah`` are given)."""
    from ..io import read_battery_log

    if estimators is not None and not isinstance(estimators, str):
        estimators = ",".join(estimators)
    names = parse_estimators(estimators)
    reserve_pct = check_reserve(reserve_pct)
    off = initial_soc_offset_pct
    if off is not None and not (math.isfinite(off) and -100.0 <= off <= 100.0):
        raise InputError("--initial-soc-offset: expected a SOC offset in [-100, 100] %, "
                         f"got {off:g}")  # fmt: skip
    src = str(path)
    df = read_battery_log(path)
    base = None
    if params_file is not None:
        from ..vehicle.parameters import load_params

        base = BatteryParams.from_params(load_params(params_file))
        cells = base.n_series if cells is None else cells
        capacity_ah = base.capacity_ah if capacity_ah is None else capacity_ah
    st = log_settings(df, cells=cells, capacity_ah=capacity_ah, src=src, base=base)
    if params_file is not None:
        st.notes.append(f"pack model (OCV, R0, RC, cells, capacity) from {params_file}")
    ref, ref_info = coulomb_reference(df, st.pack)
    start, why = (None, "") if off is None else offset_start(float(ref[0]), float(off))
    if why:
        st.notes.append(why)
    t = df["t_s"].to_numpy(float)
    i = df["current_a"].to_numpy(float)
    loaded = i > rest_current_a(i)
    flight_a = float(np.mean(i[loaded])) if loaded.any() else math.nan
    traces, figures = {}, {}
    for n in names:
        kw = st.px4_options if n == "px4" else {}
        table = run(ESTIMATORS[n](st.pack, initial_soc_pct=start, **kw), df)
        traces[n] = _trace(df, ref, table)
        figures[n] = _figures(t, table, ref, st.pack, flight_a=flight_a, reserve_pct=reserve_pct)
    if t[-1] - t[0] < AFTER_S:
        st.notes.append(f"the log lasts {t[-1] - t[0]:.0f} s, under {AFTER_S:.0f} s: no figures "
                        "after 60 s")  # fmt: skip
    ref_info.update(initial_soc_pct=float(ref[0]), final_soc_pct=float(ref[-1]),
                    remaining_time_to_reserve_s=finite(remaining_time_s(
                        float(ref[-1]), reserve_pct, st.pack.capacity_ah, flight_a)))  # fmt: skip
    summary = {"samples": int(len(df)), "duration_s": float(t[-1] - t[0]),
               "reserve_pct": reserve_pct, "flight_current_a": finite(flight_a),
               "initial_soc_offset_pct": off,
               "initial_soc": ("each estimator's own rule" if start is None
                               else f"{start:.2f} % for every estimator")}  # fmt: skip
    return LogEstimates(src, st, ref_info, traces, figures, summary,
                        list(df.attrs.get("warnings", [])))  # fmt: skip
