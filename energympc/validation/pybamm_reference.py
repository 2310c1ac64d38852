"""energympc's Thevenin pack against PyBaMM's (``pybamm.equivalent_circuit.Thevenin``).

Both are driven by the same current profile and the same parameters, and compared at every
sample time (issue 9, "It must show" 1: terminal voltage within 2 mV, SOC within 0.05 %).

What is compared, and how the two are made to see the same thing:

- Per cell. PyBaMM solves one cell: current I / n_p, capacity Q_pack / n_p, the per-cell OCV, R0
  and RC pairs (C_i = tau_i / R_i). Its cell voltage is scaled to the pack, V = n_s V_cell, and
  compared with energympc's pack terminal voltage (the 2 mV target applies to the pack, n_s times
  stricter than per cell; the per-cell figure is reported as well).
- OCV. PyBaMM gets energympc's own OCV curve (:func:`energympc.battery.ocv_cell_v`, the smooth
  B-spline through the table) sampled every 0.05 % SOC, as a linear interpolant; that
  resampling is below 1e-5 V (reported: ``max_ocv_diff_mv`` at the visited SOCs). R0(SOC), when
  the pack has an R0 table, is passed the same way.
- Current. Zero-order hold on the profile's sample grid (I_k on [t_k, t_k+1)), as
  :func:`energympc.battery.simulate_current_profile` integrates it exactly; PyBaMM gets it as
  steps of width 1e-6 dt (see :mod:`._pybamm_runner`), its IDAKLU solver at rtol = atol = 1e-9.
- No RC pair: PyBaMM's Thevenin needs at least one, so it gets R1 = 1e-12 ohm (tau 1 s), whose
  voltage (1e-12 I) is nothing at this scale.

Profiles (:func:`relocation_profile`, :func:`hover10min_profile`) come from energympc's own
closed-loop simulator, so they are the currents the vehicle model draws.
"""

from __future__ import annotations

import json
import math
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError

TARGET_VOLTAGE_MV = 2.0
TARGET_SOC_PCT = 0.05
RTOL = ATOL = 1e-9
#: OCV / R0 resampling step for PyBaMM [% SOC]
CURVE_STEP_PCT = 0.05
#: width of PyBaMM's current steps, relative to the profile's shortest sample interval
RAMP_FRACTION = 1e-6
RUNNER = Path(__file__).with_name("_pybamm_runner.py")
PROFILES = ("relocation", "hover10min")
#: controller that flies the profiles' manoeuvres: the report's PID (cheap to simulate). The
#: tracking NMPC ('nmpc') draws a harder relocation (bursts to ~68 A, dips to ~1.5 A).
DEFAULT_CONTROLLER = "pid"


@dataclass
class CurrentProfile:
    """A pack current [A] (positive on discharge), held from each sample time [s] to the next."""

    name: str
    t_s: np.ndarray
    current_a: np.ndarray
    description: str
    info: dict = field(default_factory=dict)

    def summary(self) -> dict:
        dt = np.diff(self.t_s)
        charge_ah = float(np.sum(self.current_a[:-1] * dt) / 3600.0)
        return {
            "description": self.description,
            "samples": int(self.t_s.size),
            "duration_s": float(self.t_s[-1] - self.t_s[0]),
            "min_current_a": float(np.min(self.current_a)),
            "max_current_a": float(np.max(self.current_a)),
            "charge_ah": charge_ah,
            **self.info,
        }


# ----------------------------------------------------------------------------------------------
# Profiles from the closed-loop simulator
def _simulated_current(params, manoeuvre: str, controller: str):
    from ..simulation import simulate
    from ..simulation.manoeuvres import get_manoeuvre
    from ..simulation.registry import make_controller
    from ..vehicle.parameters import load_constraints

    m = get_manoeuvre(manoeuvre)
    ctrl = make_controller(controller, params, load_constraints(), delay_s=params.input_delay_s)
    res = simulate(ctrl, m.reference(), m.duration_s, params, x0=m.x0(params), wind=m.wind_model())
    df = res.df
    return df["t_s"].to_numpy(float), df["current_a"].to_numpy(float)


def relocation_profile(params, controller: str = DEFAULT_CONTROLLER) -> CurrentProfile:
    """The pack current of the simulated 'relocate_2m' manoeuvre (5 s), at the plant rate."""
    t, i = _simulated_current(params, "relocate_2m", controller)
    return CurrentProfile(
        "relocation",
        t,
        i,
        f"simulated relocate_2m, {controller} controller, plant-rate samples (200 Hz)",
        {"controller": controller},
    )


def hover10min_profile(
    params,
    controller: str = DEFAULT_CONTROLLER,
    cycles: int = 12,
    cycle_s: float = 50.0,
    relocation=None,
) -> CurrentProfile:
    """10 minutes of hover with a manoeuvre burst every ``cycle_s`` (default 12 x 50 s).

    Each cycle: hover for ``cycle_s - 5`` s at the hover current (mean current of the simulated
    'hover' manoeuvre under the same controller), sampled every 0.5 s, then the 5 s current
    trace of the simulated 'relocate_2m' manoeuvre (``relocation``, simulated when None),
    averaged over 20 ms windows (the control period; an average keeps each window's charge)."""
    _, i_h = _simulated_current(params, "hover", controller)
    hover_a = float(np.mean(i_h))
    relocation = relocation or relocation_profile(params, controller)
    t_r, i_r = relocation.t_s, relocation.current_a
    dt_r = float(np.median(np.diff(t_r)))
    per = max(int(round(0.02 / dt_r)), 1)
    n = (t_r.size - 1) // per
    burst = i_r[: n * per].reshape(n, per).mean(axis=1)
    burst_s = n * per * dt_r
    hover_s = cycle_s - burst_s
    if hover_s < 1.0:
        raise InputError(f"hover10min: cycle of {cycle_s:g} s is shorter than a burst")
    t_hover = np.arange(0.0, hover_s - 1e-9, 0.5)
    t_burst = hover_s + np.arange(n) * per * dt_r
    t_cycle = np.concatenate([t_hover, t_burst])
    i_cycle = np.concatenate([np.full(t_hover.size, hover_a), burst])
    t = np.concatenate([c * cycle_s + t_cycle for c in range(cycles)] + [[cycles * cycle_s]])
    i = np.concatenate([np.tile(i_cycle, cycles), [hover_a]])
    return CurrentProfile(
        "hover10min",
        t,
        i,
        f"{cycles} x ({hover_s:g} s hover at {hover_a:.2f} A + {burst_s:g} s relocate_2m burst, "
        f"{controller}), simulated",
        {"controller": controller, "hover_current_a": hover_a},
    )


def make_profiles(
    params, which=PROFILES, controller: str = DEFAULT_CONTROLLER
) -> list[CurrentProfile]:
    """The profiles named in ``which`` ('relocation', 'hover10min'), in that order."""
    unknown = [w for w in which if w not in PROFILES]
    if unknown:
        raise InputError(f"--profile: unknown profile {unknown[0]!r}; expected one of {PROFILES}")
    reloc = relocation_profile(params, controller)
    made = {"relocation": reloc}
    if "hover10min" in which:
        made["hover10min"] = hover10min_profile(params, controller, relocation=reloc)
    return [made[w] for w in which]


# ----------------------------------------------------------------------------------------------
def pack_for_profile(bp, profile: CurrentProfile, min_soc_pct: float = 10.0):
    """``bp``, or the same cells with more in parallel when ``bp`` cannot supply the profile's
    charge from its initial SOC without falling below ``min_soc_pct`` (the 10-minute profile
    draws about 3 Ah, more than the default 2.2 Ah pack holds). Returns (pack, n_parallel used)."""
    charge_ah = profile.summary()["charge_ah"]
    usable_cell_ah = bp.capacity_cell_ah * (bp.initial_soc_pct - min_soc_pct) / 100.0
    if usable_cell_ah <= 0:
        raise InputError(
            f"{bp.where}: key 'battery.initial_soc_pct': expected more than {min_soc_pct:g} % "
            f"to run a current profile, got {bp.initial_soc_pct:g}"
        )
    n_p = max(bp.n_parallel, math.ceil(charge_ah / usable_cell_ah))
    if n_p == bp.n_parallel:
        return bp, n_p
    return bp.replace(n_parallel=n_p, capacity_ah=bp.capacity_cell_ah * n_p), n_p


def _r0_curve(bp, soc_pct):
    if bp.r0_table_ohm is None:
        return None
    from ..battery.thevenin import r0_cell_ohm

    return r0_cell_ohm(soc_pct, bp)


def cell_case(bp, profile: CurrentProfile) -> dict:
    """The PyBaMM request (one cell of pack ``bp``) for ``profile``, see :mod:`._pybamm_runner`."""
    from ..battery import ocv_cell_v

    # energympc's curves are defined on all of 0-100 % SOC (whatever the table's span)
    soc = np.linspace(0.0, 100.0, int(round(100.0 / CURVE_STEP_PCT)) + 1)
    rc = [[r, tau / r, 0.0] for r, tau in bp.rc if r > 0]
    if not rc:
        rc = [[1e-12, 1e12, 0.0]]
    case = {
        "name": profile.name,
        "capacity_ah": bp.capacity_cell_ah,
        "initial_soc": bp.initial_soc_pct / 100.0,
        "r0_ohm": float(bp.r0_ohm),
        "rc": rc,
        "ocv_soc": (soc / 100.0).tolist(),
        "ocv_v": np.asarray(ocv_cell_v(soc, bp), float).tolist(),
        "t_s": profile.t_s.tolist(),
        "current_a": (profile.current_a / bp.n_parallel).tolist(),
        "ramp_s": RAMP_FRACTION * float(np.min(np.diff(profile.t_s))),
    }
    r0 = _r0_curve(bp, soc)
    if r0 is not None:
        case["r0_table"] = {"soc": case["ocv_soc"], "ohm": np.asarray(r0, float).tolist()}
    return case


def run_pybamm(cases: list[dict], python: Path, timeout_s: float = 600.0) -> dict:
    """Solve ``cases`` with PyBaMM in its venv (``python``): the runner's JSON answer."""
    from .pybamm_env import PyBaMMUnavailable

    req = json.dumps({"rtol": RTOL, "atol": ATOL, "cases": cases})
    try:
        r = subprocess.run(
            [str(python), str(RUNNER)], input=req, capture_output=True, text=True,
            timeout=timeout_s,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        raise PyBaMMUnavailable(
            f"PyBaMM: the comparison did not finish within {timeout_s:g} s"
        ) from None
    if r.returncode != 0:
        lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
        raise PyBaMMUnavailable(f"PyBaMM run failed: {lines[-1] if lines else r.returncode}")
    return json.loads(r.stdout)


def compare(bp, profile: CurrentProfile, ref: dict) -> dict:
    """Differences between energympc's pack and PyBaMM's answer ``ref`` for ``profile``."""
    from ..battery import ocv_cell_v, simulate_current_profile

    ours = simulate_current_profile(bp, profile.t_s, profile.current_a, bp.initial_soc_pct)
    v_ours = ours["voltage_v"].to_numpy()
    soc_ours = ours["soc_pct"].to_numpy()
    v_ref = bp.n_series * np.asarray(ref["voltage_v"])
    soc_ref = 100.0 * np.asarray(ref["soc"])
    dv = np.abs(v_ours - v_ref)
    dsoc = np.abs(soc_ours - soc_ref)
    ocv_ours = np.asarray(ocv_cell_v(soc_ours, bp))
    docv = np.abs(ocv_ours - np.asarray(ref["ocv_v"]))
    sag = bp.n_series * ocv_ours - v_ours  # what R0 and the RC pairs take off the OCV
    k = int(np.argmax(dv))
    return {
        "max_voltage_diff_mv": float(1e3 * dv.max()),
        "max_cell_voltage_diff_mv": float(1e3 * dv.max() / bp.n_series),
        "rms_voltage_diff_mv": float(1e3 * np.sqrt(np.mean(dv**2))),
        "max_voltage_diff_at_s": float(profile.t_s[k]),
        "max_soc_diff_pct": float(dsoc.max()),
        "max_ocv_diff_mv": float(1e3 * docv.max()),
        "voltage_range_v": [float(v_ours.min()), float(v_ours.max())],
        "max_sag_v": float(sag.max()),
        "soc_range_pct": [float(soc_ours.min()), float(soc_ours.max())],
        "pybamm_solve_s": float(ref["solve_s"]),
        "ramp_charge_bound_c": float(ref["ramp_charge_bound_c"]),
    }


@dataclass
class Reference:
    """PyBaMM's answer for each profile, with the pack it was run on."""

    profiles: list
    packs: list  # (BatteryParams, n_parallel) per profile
    answer: dict  # the runner's JSON (pybamm_version, solver, cases)
    venv_created: bool
    timing_s: dict


def pybamm_reference(bp, profiles: list[CurrentProfile]) -> Reference:
    """Create / reuse the PyBaMM venv and solve one cell of ``bp`` (or of the larger pack of
    :func:`pack_for_profile`) for each profile."""
    from .pybamm_env import ensure_venv

    t0 = time.perf_counter()
    python, created = ensure_venv()
    t_venv = time.perf_counter() - t0
    packs = [pack_for_profile(bp, p) for p in profiles]
    t0 = time.perf_counter()
    cases = [cell_case(b, p) for (b, _), p in zip(packs, profiles, strict=True)]
    answer = run_pybamm(cases, python)
    t_run = time.perf_counter() - t0
    return Reference(profiles, packs, answer, created, {"venv": t_venv, "pybamm_run": t_run})


def validate_against_pybamm(
    params=None, which=PROFILES, controller: str = DEFAULT_CONTROLLER, *, bp=None, profiles=None
) -> dict:
    """The full comparison (module docstring): profiles, PyBaMM run, differences, verdict.

    ``params``: vehicle parameters (default: the shipped file), whose pack is compared (or
    ``bp``) and whose simulated vehicle draws the profiles ``which`` (or the given ``profiles``,
    a list of :class:`CurrentProfile`)."""
    from ..battery import BatteryParams
    from ..vehicle.parameters import load_params
    from .pybamm_env import venv_path

    if bp is None or profiles is None:
        params = params or load_params()
    bp0 = bp if bp is not None else BatteryParams.from_params(params)
    t0 = time.perf_counter()
    if profiles is None:
        profiles = make_profiles(params, which, controller)
    t_profiles = time.perf_counter() - t0
    ref = pybamm_reference(bp0, profiles)
    per = {}
    for (b, n_p), p, r in zip(ref.packs, profiles, ref.answer["cases"], strict=True):
        d = compare(b, p, r)
        d["pack"] = f"{b.n_series}S{n_p}P, {b.capacity_ah:g} Ah"
        d["pack_scaled"] = n_p != bp0.n_parallel
        d["profile"] = p.summary()
        d["within_target"] = bool(
            d["max_voltage_diff_mv"] <= TARGET_VOLTAGE_MV
            and d["max_soc_diff_pct"] <= TARGET_SOC_PCT
        )
        per[p.name] = d
    n_rc = sorted({max(sum(1 for r, _ in b.rc if r > 0), 1) for b, _ in ref.packs})
    return {
        "max_voltage_diff_mv": max(d["max_voltage_diff_mv"] for d in per.values()),
        "max_cell_voltage_diff_mv": max(d["max_cell_voltage_diff_mv"] for d in per.values()),
        "max_soc_diff_pct": max(d["max_soc_diff_pct"] for d in per.values()),
        "target": {"voltage_mv": TARGET_VOLTAGE_MV, "soc_pct": TARGET_SOC_PCT},
        "within_target": all(d["within_target"] for d in per.values()),
        "profiles": per,
        "pybamm_version": ref.answer["pybamm_version"],
        "pybamm_solver": ref.answer["solver"],
        "pybamm_model": "pybamm.equivalent_circuit.Thevenin, number of rc elements "
        + "/".join(map(str, n_rc)),
        "venv": str(venv_path()),
        "venv_created": ref.venv_created,
        "timing_s": {"profiles": t_profiles, **ref.timing_s},
        "pack": f"{bp0.n_series}S{bp0.n_parallel}P, {bp0.capacity_ah:g} Ah",
        "battery_source": bp0.source,
    }
