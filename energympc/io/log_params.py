"""The battery parameters a flight log carries (its autopilot's settings): ``LogBatteryParams``.

PX4 ULog parameters (battery instance k reads ``BAT{k+1}_*``, older firmware ``BAT_*``):

    BAT1_N_CELLS      cells in series                        -> cells
    BAT1_CAPACITY     [mAh] pack capacity, -1 = not set      -> capacity_ah
    BAT1_R_INTERNAL   [Ohm] per cell, < 0 = estimated online -> r_internal_ohm
    BAT1_V_EMPTY      [V] empty cell voltage under load      -> v_empty_cell_v
    BAT1_V_CHARGED    [V] full cell voltage under load       -> v_charged_cell_v

ArduPilot PARM records (text and binary DataFlash; the first monitor's ``BATT_*``):

    BATT_CAPACITY     [mAh] pack capacity, 0 = not set       -> capacity_ah
    MOT_BAT_VOLT_MAX  [V] pack voltage of thrust compensation, ArduPilot recommends 4.2 V x cells
    MOT_BAT_VOLT_MIN  [V] ... recommended 3.3 V x cells (0 = disabled): per cell once the cell
                      count is known (:meth:`LogBatteryParams.with_cells`)

ArduPilot has no cell-count parameter and no internal-resistance parameter (it estimates the
resistance in flight), so ``cells`` and ``r_internal_ohm`` stay None for its logs. The failsafe
thresholds (BATT_LOW_VOLT, BATT_CRT_VOLT, BATT_ARM_VOLT) are reserve limits, not the empty
voltage, and are not read as one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

FIELDS = ("capacity_ah", "cells", "r_internal_ohm", "v_empty_cell_v", "v_charged_cell_v")


@dataclass(frozen=True)
class LogBatteryParams:
    """Battery settings read from a log; None where the log has none. ``sources`` names, per
    field, the parameter it came from (``"PARM BATT_CAPACITY = 4000 mAh"``)."""

    capacity_ah: float | None = None  # the whole pack's (all parallel strings)
    cells: int | None = None
    r_internal_ohm: float | None = None  # per cell
    v_empty_cell_v: float | None = None
    v_charged_cell_v: float | None = None
    sources: dict = field(default_factory=dict)
    pack_v: dict = field(default_factory=dict)  # ArduPilot: {field: (pack voltage, source)}

    def with_cells(self, cells: int) -> LogBatteryParams:
        """Per-cell voltages from the pack voltages (ArduPilot's MOT_BAT_VOLT_*) for ``cells``."""
        out, src = {}, dict(self.sources)
        for name, (v_pack, where) in self.pack_v.items():
            if getattr(self, name) is None:
                out[name] = v_pack / cells
                src[name] = f"{where} / {cells} cells"
        return replace(self, **out, sources=src, pack_v={})

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in FIELDS if getattr(self, k) is not None}
        return {k: {"value": v, "source": self.sources[k]} for k, v in d.items()}


def _num(params: dict, key: str) -> float | None:
    try:
        v = float(params[key])
    except (KeyError, TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _first(params: dict, keys) -> tuple[str, float] | tuple[None, None]:
    for k in keys:
        v = _num(params, k)
        if v is not None:
            return k, v
    return None, None


def px4_battery_params(params: dict, instance: int = 0) -> LogBatteryParams:
    """:class:`LogBatteryParams` of a ULog's parameters (module docstring), unset ones skipped."""
    pre = (f"BAT{instance + 1}_", "BAT_") if instance else ("BAT1_", "BAT_")
    out, src = {}, {}

    def take(name, suffix, ok, conv, unit):
        k, v = _first(params, [p + suffix for p in pre])
        if k is not None and ok(v):
            out[name] = conv(v)
            src[name] = f"ULog parameter {k} = {v:g}{unit}"

    take("cells", "N_CELLS", lambda v: v >= 1, int, "")
    take("capacity_ah", "CAPACITY", lambda v: v > 0, lambda v: v / 1000.0, " mAh")
    take("r_internal_ohm", "R_INTERNAL", lambda v: v > 0, float, " Ohm")
    take("v_empty_cell_v", "V_EMPTY", lambda v: 2.0 < v < 5.0, float, " V")
    take("v_charged_cell_v", "V_CHARGED", lambda v: 2.0 < v < 5.0, float, " V")
    return LogBatteryParams(**out, sources=src)


def ardupilot_battery_params(params: dict, instance: int = 0) -> LogBatteryParams:
    """:class:`LogBatteryParams` of a DataFlash log's PARM values (module docstring)."""
    pre = f"BATT{instance + 1}_" if instance else "BATT_"
    out, src, pack = {}, {}, {}
    q = _num(params, pre + "CAPACITY")
    if q is not None and q > 0:
        out["capacity_ah"] = q / 1000.0
        src["capacity_ah"] = f"PARM {pre}CAPACITY = {q:g} mAh"
    for name, key in (
        ("v_charged_cell_v", "MOT_BAT_VOLT_MAX"),
        ("v_empty_cell_v", "MOT_BAT_VOLT_MIN"),
    ):
        v = _num(params, key)
        if v is not None and v > 0:
            pack[name] = (v, f"PARM {key} = {v:g} V")
    return LogBatteryParams(**out, sources=src, pack_v=pack)
