"""The supervised controller's C entry point (ems_controller_step, energympc.supervisor.compiled)
flies what the Python Supervisor's composition flies: on relocate_2m, yaw_90 and
relocate_2m_wind, nominal, with injected latency spikes, with NaN state estimates and with
failing solves, on the low-SOC flights that start the landings, and under the battery
estimate's voltage margin, the closed loops (plant states, commands, release times), the modes,
the statuses, the fallback events and the notes are the same (to 1e-9; they are bit for bit).
The Supervisor flies its runs through the C entry point whenever it can, and its own
composition otherwise."""

import shutil

import numpy as np
import pytest

from energympc.simulation import simulate
from energympc.simulation.battery_estimate import BatteryObserver, VoltageMargin
from energympc.simulation.faults import (
    BelowGround,
    FailingSolver,
    LatencySpikes,
    NonFiniteMeasurement,
)
from energympc.simulation.manoeuvres import get_manoeuvre
from energympc.supervisor import SupervisorConfig
from energympc.supervisor.build import build_nmpc, build_supervised
from energympc.supervisor.compiled import build_compiled
from energympc.vehicle.model import ISOC
from energympc.vehicle.parameters import load_constraints, load_params

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
P, C = load_params(), load_constraints()
CMD = ["cmd_dR", "cmd_dP", "cmd_dF", "cmd_dFdiff", "latency_s"]


@pytest.fixture(scope="module")
def nmpc():
    return build_nmpc(P, C)  # compiled once (cached), reset by every run


def _python(*args, **kw):
    return build_supervised(*args, c_entry=False, **kw)  # the Python composition


def _fly(builder, nmpc, name, fault=None, soc=None, duration=None, reference=None,
         observer=False, **cfg):  # fmt: skip
    man = get_manoeuvre(name)
    x0 = man.x0(P).copy()
    if soc is not None:
        x0[ISOC] = soc
    battery = BatteryObserver("ekf", P, seed=3) if observer else None
    # (its own NMPC: a margin leaves its last limit in the NMPC's tuning after a flight)
    primary = VoltageMargin(build_nmpc(P, C), battery) if observer else nmpc
    primary = LatencySpikes(primary, extra_ms=30.0, every=10) if fault == "latency" else primary
    if fault == "fail":  # (as energympc run wraps them: failures outside the spikes)
        primary = FailingSolver(LatencySpikes(primary, 30.0, 25), every=6, t_start_s=1.0,
                                t_end_s=1.3)  # fmt: skip
    sup = builder(P, C, primary, config=SupervisorConfig(**cfg))
    measure = NonFiniteMeasurement(every=7) if fault == "nan" else None
    duration = duration or man.duration_s
    res = simulate(sup, reference or man.reference(), duration, P, x0=x0, wind=man.wind_model(),
                   measure=measure, seed=1, battery=battery)  # fmt: skip
    return sup, res, duration


def _values(steps, key):
    """The steps' ``key`` (NaN as None: equal to itself)."""
    return [None if v != v else v for v in (s.get(key) for s in steps)]


def _same(nmpc, name, builder=build_compiled, **kw):
    (a, ra, dur), (b, rb, _) = (_fly(f, nmpc, name, **kw) for f in (_python, builder))
    assert not a.flies_c
    num = [c for c in ra.df.columns if ra.df[c].dtype != object]
    assert ra.df.shape == rb.df.shape and len(ra.controls) == len(rb.controls)
    assert np.max(np.abs(ra.df[num].to_numpy(float) - rb.df[num].to_numpy(float))) <= 1e-9
    assert np.max(np.abs(ra.controls[CMD].to_numpy() - rb.controls[CMD].to_numpy())) <= 1e-9
    assert (ra.controls["mode"] == rb.controls["mode"]).all()
    for key in ("status", "nmpc_status", "faults", "voltage_margin_v", "v_cell_plan_min"):
        assert _values(ra.steps, key) == _values(rb.steps, key), key
    assert a.events(dur) == b.events(dur) and a.notes() == b.notes()
    assert a.deadline_misses == b.deadline_misses
    return ra, a, b


@pytest.mark.parametrize("name", ["relocate_2m", "yaw_90", "relocate_2m_wind"])
@pytest.mark.parametrize("fault", [None, "latency", "nan", "fail"])
def test_c_entry_point_flies_the_python_supervisor(nmpc, name, fault):
    res, sup, _ = _same(nmpc, name, fault=fault)
    modes = res.controls["mode"].to_numpy()
    if fault is None:
        assert (modes == "nmpc").all()
    else:  # the faults did reach the supervisor: the PID flew, the events say why
        assert (modes == "fallback").any() and sup.events(5.0)
    if fault == "latency":
        assert sup.deadline_misses >= 20
    if fault == "fail":
        failed = [s for s in res.steps if s["nmpc_status"] == "injected_solver_failure"]
        assert len(failed) > 15 and all(s["mode"] == "fallback" for s in failed)


def test_c_entry_point_lands_on_low_voltage_and_clamps(nmpc):
    res, sup, _ = _same(nmpc, "relocate_2m", soc=12.0)
    assert [n["limit"] for n in sup.notes()] == ["v_min_cell"]
    ref = BelowGround(get_manoeuvre("hover").reference(), 1.0)
    _, sup, _ = _same(nmpc, "hover", duration=2.0, reference=ref)
    assert [n["event"] for n in sup.notes()] == ["reference_below_ground_clamped"]


def test_c_entry_point_lands_on_the_reserve_and_touches_down(nmpc):
    res, sup, _ = _same(nmpc, "hover", soc=20.3, duration=12.0, battery_reserve_pct=20.0)
    assert [n["limit"] for n in sup.notes()] == ["soc_reserve"]
    assert res.controls["mode"].iloc[-1] == "landed"


def test_the_supervisor_flies_the_c_entry_point_under_the_voltage_margin(nmpc):
    """``energympc run``'s controller: the NMPC under the battery estimate's voltage margin,
    latency spikes around it; the Supervisor's default flies it through the C entry point."""
    res, _, sup = _same(nmpc, "relocate_2m", builder=build_supervised, soc=25.0, observer=True,
                        fault="latency")  # fmt: skip
    assert sup.flies_c
    margins = [s["voltage_margin_v"] for s in res.steps if "voltage_margin_v" in s]
    assert max(margins) > 1e-3  # the margin moved the limit during the flight


def test_the_supervisor_keeps_its_composition_for_what_the_c_does_not_fly(nmpc):
    man = get_manoeuvre("hover")
    for primary, kw in ((FailingSolver(FailingSolver(nmpc, every=3), every=2), {}),
                        (nmpc, {"clock": lambda: 0.0})):  # fmt: skip
        sup = build_supervised(P, C, primary, **kw)
        simulate(sup, man.reference(), 0.1, P, x0=man.x0(P))
        assert not sup.flies_c
    with pytest.raises(ValueError, match="embedded RTI NMPC"):
        build_compiled(P, C, BelowGround(nmpc))  # (not a controller the C flies)
    with pytest.raises(ValueError, match="clock"):
        build_compiled(P, C, nmpc, config=SupervisorConfig(clock="wall"))


class _Broken(BelowGround):
    """A reference with a bug from t = 0.5 s on."""

    def states(self, t):
        if np.max(t) > 0.5:
            raise ZeroDivisionError("a bug in the reference")
        return super().states(t)


def test_a_reference_that_raises_stops_the_c_flown_run_as_the_python_one(nmpc):
    man = get_manoeuvre("hover")
    for c_entry in (False, True):
        sup = build_supervised(P, C, nmpc, c_entry=c_entry)
        with pytest.raises(ZeroDivisionError, match="a bug in the reference"):
            simulate(sup, _Broken(man.reference(), 10.0), 1.0, P, x0=man.x0(P))
        assert sup.flies_c == c_entry
