"""The builders of the supervised NMPC (energympc.supervisor.build) and the controller registry:
one builder for every caller, no mutated arguments, unknown options refused."""

import dataclasses

import pytest

from energympc.control.delay import DelayCompensated
from energympc.control.tuning import normalised_tuning
from energympc.errors import InputError
from energympc.simulation import registry
from energympc.simulation.manoeuvres import get_manoeuvre
from energympc.supervisor import Supervisor, SupervisorConfig
from energympc.supervisor.build import build_nmpc, build_supervised, build_supervised_nmpc
from energympc.vehicle.parameters import load_constraints, load_params

P, C = load_params(), load_constraints()
MAN = get_manoeuvre("relocate_2m")


class Primary:
    """A stand-in primary: the supervisor only stores it until it flies."""

    name = "primary"

    def reset(self, x0, t0=0.0):
        pass


def test_build_supervised_leaves_the_callers_config_as_it_was():
    cfg = SupervisorConfig(clock="cpu", rearm_after=7)
    before = dataclasses.asdict(cfg)
    fast = build_supervised(P, C, Primary(), control_rate_hz=100.0, delay_s=0.01, config=cfg)
    slow = build_supervised(P, C, Primary(), control_rate_hz=25.0, config=cfg)
    assert dataclasses.asdict(cfg) == before  # control_period_s 0.02, delay_s None
    assert fast.cfg.control_period_s == pytest.approx(0.01) and fast.cfg.delay_s == 0.01
    assert slow.cfg.control_period_s == pytest.approx(0.04)
    assert slow.cfg.delay_s == P.input_delay_s  # the identified delay by default
    assert fast.cfg.rearm_after == slow.cfg.rearm_after == 7 and fast.cfg.clock == "cpu"


def test_supervised_nmpc_is_the_nmpc_with_the_normalised_tuning_under_the_supervisor():
    ref, x0 = MAN.reference(), MAN.x0(P)
    wrapped = []
    ctrl = build_supervised_nmpc(P, C, ref, x0, w_energy=0.3, measure="charge",
                                 energy_scale=2.5, control_rate_hz=100.0,
                                 config=SupervisorConfig(clock="cpu"),
                                 wrap=lambda n: wrapped.append(n) or n)  # fmt: skip
    assert isinstance(ctrl, Supervisor) and ctrl.cfg.clock == "cpu"
    assert ctrl.cfg.control_period_s == pytest.approx(0.01)
    (nmpc,) = wrapped
    assert ctrl.primary is nmpc
    # the same scales as the tuning done by hand on a fresh NMPC
    by_hand = normalised_tuning(build_nmpc(P, C), P, ref, x0, 0.3, "charge")
    assert nmpc.cfg.w_energy == 0.3 and nmpc.cfg.w_track == pytest.approx(0.7)
    assert nmpc.cfg.energy_measure == "charge_mah"
    assert nmpc.cfg.track_scale == pytest.approx(by_hand["track_scale"], rel=1e-9)
    assert nmpc.cfg.energy_scale == 2.5  # given: replaces the normalised one


def test_unsupervised_nmpc_is_delay_compensated_unless_told_otherwise():
    ref, x0 = MAN.reference(), MAN.x0(P)
    alone = build_supervised_nmpc(P, C, ref, x0, supervised=False, delay_s=0.05)
    assert isinstance(alone, DelayCompensated) and alone.comp.delay_s == 0.05
    bare = build_supervised_nmpc(P, C, ref, x0, supervised=False,
                                 config=SupervisorConfig(delay_compensation=False))  # fmt: skip
    assert type(bare).__name__ == "NMPCController"


def test_a_first_ocp_that_fails_is_an_input_error_naming_the_setting():
    # the ground 5 m above a vehicle hovering at 1 m: the hard row of node 1 is out of reach
    # (a horizon energy cap of 1 mWh once served here; the QP now meets it with its soft row)
    with pytest.raises(InputError, match=r"first OCP .* failed with z_max_m=-6"):
        hover = get_manoeuvre("hover")
        build_supervised_nmpc(P, C, hover.reference(), hover.x0(P),
                              nmpc_options={"z_max_m": -6.0})  # fmt: skip


def test_registry_refuses_unknown_options_and_passes_only_what_a_factory_takes(monkeypatch):
    with pytest.raises(InputError) as e:
        registry.make_controller("pid", P, C, control_rate_hz=50.0, horizon_s=2.0)
    assert "'horizon_s'" in str(e.value) and "'pid'" in str(e.value)
    seen = []

    def factory(params, constraints, *, delay_s=None, gain=1.0):
        seen.append((delay_s, gain))
        return Primary()

    monkeypatch.setitem(registry._FACTORIES, "test-ctrl", (factory, "test"))
    # the simulator's options are offered to every controller; this one takes only delay_s
    registry.make_controller("test-ctrl", P, C, control_rate_hz=100.0, delay_s=0.01, gain=2.0)
    assert seen == [(0.01, 2.0)]
    with pytest.raises(InputError, match=r"controller 'test-ctrl': unknown option 'gian'"):
        registry.make_controller("test-ctrl", P, C, gian=2.0)
    pid = registry.make_controller("pid", P, C, control_rate_hz=100.0, delay_s=0.0)
    assert pid.period_s == pytest.approx(0.01)
