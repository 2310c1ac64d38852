"""An exception a flight survives inside a controller step (a numerical failure, a compiled
call's error: energympc.errors.FLIGHT_ERRORS) is recorded with its traceback in the run's events
(and re-raised under ENERGYMPC_STRICT, as in this suite), never passed off as a failed QP; the
supervisor's status says what happened. A programming error stops the run, strict or not."""

import numpy as np
import pytest

from energympc.simulation import simulate
from energympc.simulation.manoeuvres import get_manoeuvre
from energympc.supervisor.build import build_nmpc, build_supervised
from energympc.vehicle.parameters import load_constraints, load_params


class Flaky:
    """A primary controller that hovers, and raises ``error`` from its ``fail_from``-th step on."""

    name = "flaky"

    def __init__(self, u, fail_from=3, error=ZeroDivisionError):
        self.u, self.fail_from, self.k = np.asarray(u, float), fail_from, 0
        self.error = error

    def reset(self, x0, t0=0.0):
        self.k = 0

    def step(self, t, x, reference):
        self.k += 1
        if self.k >= self.fail_from:
            raise self.error("a bug in the controller")
        return self.u.copy(), {"status": "ok", "ok": True}


@pytest.fixture(scope="module")
def setup():
    params, constraints = load_params(), load_constraints()
    man = get_manoeuvre("hover")
    return params, constraints, man


def _fly(setup, primary, duration=0.4):
    params, constraints, man = setup
    ctrl = build_supervised(params, constraints, primary)
    res = simulate(ctrl, man.reference(), duration, params, x0=man.x0(params))
    return ctrl, res


def test_supervisor_records_a_raising_primary_with_its_traceback(setup, monkeypatch):
    monkeypatch.setenv("ENERGYMPC_STRICT", "0")
    params, constraints, man = setup
    ctrl, res = _fly(setup, Flaky(np.array([0.0, 0.0, 0.6, 0.0])))
    exc = [e for e in ctrl.events(0.4) if e["mode"] == "exception"]
    assert len(exc) == 1 and exc[0]["reason"] == "exception:primary:ZeroDivisionError"
    assert "Traceback" in exc[0]["traceback"] and "a bug in the controller" in exc[0]["traceback"]
    # 20 control steps; the preflight solve is call 1, so the primary raises from step 1 on
    assert exc[0]["count"] == 19 and exc[0]["t_s"] == pytest.approx(0.02)
    # the status says what happened: the fallback flew because the primary raised
    st = res.controls["status"]
    assert st.iloc[0] == "ok"
    assert all(s.startswith("fallback:") for s in st.iloc[1:])
    assert all("exception:primary:ZeroDivisionError" in s for s in st.iloc[1:])
    assert not any("qp_failed" in s for s in st)
    assert res.metrics["controller_failures"] == 19
    assert res.metrics["controller_exceptions"][0]["count"] == 19
    assert res.metrics["finite"] and np.all(np.isfinite(res.controls.filter(like="cmd_")))


def test_strict_mode_reraises(setup):
    # conftest.py sets ENERGYMPC_STRICT=1 for the suite
    with pytest.raises(ZeroDivisionError):
        _fly(setup, Flaky(np.array([0.0, 0.0, 0.6, 0.0])))


def test_nmpc_step_records_a_solver_exception_not_qp_failed(setup, monkeypatch):
    monkeypatch.setenv("ENERGYMPC_STRICT", "0")
    params, constraints, man = setup
    nmpc = build_nmpc(params, constraints)
    x0 = man.x0(params)
    nmpc.step(0.0, x0, man.reference())

    def broken(*a, **k):  # a compiled call's error
        raise RuntimeError("missing field")

    # the embedded RTI is one call into C (``step``); the other solvers have ``solve``
    monkeypatch.setattr(nmpc.solver, "step" if hasattr(nmpc.solver, "step") else "solve", broken)
    u, info = nmpc.step(0.02, x0, man.reference())
    assert info["status"] == "exception:RuntimeError" and info["ok"] is False
    assert "missing field" in info["traceback"] and "broken" in info["traceback"]
    assert np.all(np.isfinite(u))
    # supervised, the exception reaches the run's events with the NMPC's traceback
    ctrl = build_supervised(params, constraints, nmpc)
    res = simulate(ctrl, man.reference(), 0.1, params, x0=x0)
    exc = [e for e in ctrl.events(0.1) if e["mode"] == "exception"]
    assert exc and "missing field" in exc[0]["traceback"]
    assert res.controls["status"].str.contains("exception").all()
    monkeypatch.setenv("ENERGYMPC_STRICT", "1")
    with pytest.raises(RuntimeError):
        nmpc.step(0.04, x0, man.reference())


def test_supervisor_status_ok_when_the_nmpc_flies(setup):
    params, constraints, man = setup
    # a clock that never advances: no deadline miss whatever the machine's load
    ctrl = build_supervised(params, constraints, build_nmpc(params, constraints), clock=lambda: 0.0)
    res = simulate(ctrl, man.reference(), 0.3, params, x0=man.x0(params))
    assert set(res.controls["mode"]) == {"nmpc"} and set(res.controls["status"]) == {"ok"}
    # and a late solve is reported as such
    t = iter(range(10**6))
    ctrl = build_supervised(params, constraints, build_nmpc(params, constraints),
                            clock=lambda: 0.1 * next(t))  # fmt: skip
    res = simulate(ctrl, man.reference(), 0.1, params, x0=man.x0(params))
    assert res.controls["status"].iloc[0].startswith("fallback:deadline_miss")


@pytest.mark.parametrize("error", [TypeError, KeyError, AttributeError, NotImplementedError])
def test_a_bug_stops_the_run_even_with_strict_mode_off(setup, monkeypatch, error):
    monkeypatch.setenv("ENERGYMPC_STRICT", "0")
    with pytest.raises(error):  # the supervisor does not fly through it
        _fly(setup, Flaky(np.array([0.0, 0.0, 0.6, 0.0]), error=error))
    params, constraints, man = setup
    nmpc = build_nmpc(params, constraints)
    x0 = man.x0(params)
    nmpc.step(0.0, x0, man.reference())

    def broken(*a, **k):
        raise error("a bug in the solver's wrapper")

    monkeypatch.setattr(nmpc.solver, "step" if hasattr(nmpc.solver, "step") else "solve", broken)
    with pytest.raises(error):  # nor does the NMPC pass it off as a failed solve
        nmpc.step(0.02, x0, man.reference())


def test_shipped_flight_survives_an_injected_solver_failure(setup, monkeypatch):
    """The shipped behaviour, strict mode off (ENERGYMPC_STRICT unset): the compiled solver call
    fails for 0.1 s of a hover; the NMPC reports failed solves, the PID flies, the NMPC is re-armed
    and flies again, and the run records the exception and the fallback as events."""
    monkeypatch.delenv("ENERGYMPC_STRICT", raising=False)
    params, constraints, man = setup
    nmpc = build_nmpc(params, constraints)
    # a clock that never advances: the only faults are the injected ones
    ctrl = build_supervised(params, constraints, nmpc, clock=lambda: 0.0)
    step = nmpc.solver.step

    def failing(t, x, xref):  # t: the delay-compensated time the NMPC solves for
        if 0.2 <= t < 0.3:
            raise RuntimeError("FastFunction ems: evaluation failed")
        return step(t, x, xref)

    monkeypatch.setattr(nmpc.solver, "step", failing)
    res = simulate(ctrl, man.reference(), 1.5, params, x0=man.x0(params))
    events = ctrl.events(1.5)
    exc = [e for e in events if e["mode"] == "exception"]
    assert len(exc) == 1 and exc[0]["reason"] == "exception:primary:RuntimeError"
    assert exc[0]["count"] == 5 and "evaluation failed" in exc[0]["traceback"]
    fallback = [e for e in events if e["mode"] == "fallback"]
    assert len(fallback) == 1 and 0.15 < fallback[0]["t_s"] < 0.2
    st = res.controls["status"]
    assert st.str.contains("exception:RuntimeError").sum() == 5
    assert set(res.controls["mode"]) == {"nmpc", "fallback"}
    assert res.controls["mode"].iloc[-1] == "nmpc"  # re-armed
    assert res.metrics["finite"] and not res.metrics["ground_contact"]
    assert res.metrics["final_position_error_m"] < 0.05
