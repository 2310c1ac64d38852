"""Issue 19, Build 4: the controller flies on the battery estimate, not on the simulator's truth.

The power module is streamed sample by sample through a running flight
(:class:`energympc.simulation.sensors.SampleStream`), an estimator turns its samples into the SOC
and RC voltages the controller reads (:class:`energympc.simulation.battery_estimate.
BatteryObserver`), and the estimate's uncertainty widens the NMPC's voltage limit
(:class:`~energympc.simulation.battery_estimate.VoltageMargin`)."""

from __future__ import annotations

import io
import json
import math
from contextlib import redirect_stderr, redirect_stdout
from functools import lru_cache

import numpy as np
import pytest

from energympc.cli import main
from energympc.errors import InputError
from energympc.simulation import simulate
from energympc.simulation.battery_estimate import (
    KINDS,
    BatteryObserver,
    VoltageMargin,
    battery_observer,
)  # fmt: skip
from energympc.simulation.flight import (
    HOST_KEYS,
    FlightRequest,
    build_controller,
    prepare_flight,
)  # fmt: skip
from energympc.simulation.sensors import PowerModule, SampleStream
from energympc.vehicle import model as M
from energympc.vehicle.parameters import load_params


# the streamed power module -----------------------------------------------------------------
def _stream(pm: PowerModule, duration_s=60.0, dt=0.005):
    """Samples of a streamed ramp V = 16 - 0.01 t, I = 10 + 0.1 t, fed at the plant's rate and
    collected as they arrive (a collection time per plant step)."""
    s = SampleStream(pm, 0.0, seed=3)
    out = []
    for t in np.arange(0.0, duration_s + 1e-9, dt):
        s.feed(float(t), 16.0 - 0.01 * t, 10.0 + 0.1 * t)
        out += [(float(t), *r) for r in s.arrived(float(t))]
    return np.array(out)  # (arrived by, t_taken, V, I)


def test_stream_rate_latency_noise_and_quantisation_are_the_batch_model():
    pm = PowerModule(latency_jitter_s=0.0)
    a = _stream(pm)
    t_k = a[:, 1]
    assert np.allclose(np.diff(t_k), 0.1)  # 10 Hz, in order without jitter
    late = a[:, 0] - t_k
    assert np.all(late >= pm.latency_s - 1e-12) and np.all(late < pm.latency_s + 0.005 + 1e-9)
    ev = a[:, 2] - (16.0 - 0.01 * t_k)
    ei = a[:, 3] - (10.0 + 0.1 * t_k)
    assert abs(ev.mean()) < 0.003 and abs(ei.mean()) < 0.05
    assert 0.8 < ev.std() / math.hypot(0.01, 0.0146 / math.sqrt(12)) < 1.2
    assert 0.85 < ei.std() / 0.3 < 1.15
    k = a[:, 2] / pm.voltage_resolution_v
    assert np.allclose(k, np.round(k), atol=1e-6)  # on the ADC's grid


def test_stream_bias_dropouts_and_reordering():
    biased = _stream(PowerModule(current_bias_a=0.8, latency_jitter_s=0.0))
    ei = biased[:, 3] - (10.0 + 0.1 * biased[:, 1])
    assert abs(ei.mean() - 0.8) < 0.05
    lossy = _stream(PowerModule(dropout_probability=0.05, dropout_mean_s=1.0))
    assert len(lossy) < 0.9 * 600 and np.diff(np.sort(lossy[:, 1])).max() >= 0.5
    jittery = _stream(PowerModule(latency_jitter_s=0.2))
    assert (np.diff(jittery[:, 1]) < 0).sum() > 10  # taken in one order, arrived in another
    assert np.all(np.diff(jittery[:, 0]) >= 0)


# the estimate in the loop ------------------------------------------------------------------
class _Seen:
    """Records the state the controller is given."""

    def __init__(self, inner):
        self.inner, self.name, self.seen = inner, inner.name, []

    def reset(self, x0=None, t0=0.0):
        self.seen = []
        self.inner.reset(x0, t0)

    def step(self, t, x, reference):
        self.seen.append(np.array(x, float))
        return self.inner.step(t, x, reference)


@lru_cache(maxsize=1)
def _prep():
    req = FlightRequest(manoeuvre="relocate_2m", duration_s=2.0)
    return req, prepare_flight(req)


def _fly(kind: str, seed: int = 0):
    req, prep = _prep()
    obs = battery_observer(kind, prep.params, seed=seed)
    ctrl = _Seen(build_controller(req, prep, obs))
    res = simulate(ctrl, prep.reference, prep.duration_s, prep.params, x0=prep.x0,
                   plant_params=prep.plant_params, delay_s=prep.delay_s, wind=prep.wind,
                   battery=obs)  # fmt: skip
    return res, ctrl.seen, obs


def test_the_controller_reads_the_estimate_not_the_truth():
    res, seen, obs = _fly("ekf")
    est = np.array([r[1] for r in obs.rows])
    true = np.array([r[2] for r in obs.rows])
    soc_seen = np.array([x[M.ISOC] for x in seen])
    assert np.array_equal(soc_seen, est)  # what the controller read is the estimate ...
    assert np.all(est != true)  # ... which is never the simulator's number
    truth_run = res.df["soc_pct"].to_numpy()
    assert np.allclose(true, truth_run[:: len(truth_run) // len(true)][: len(true)], atol=1e-9)
    assert res.metrics["battery_estimate"] == "ekf"
    assert res.metrics["battery_samples"] >= 10 * (2.0 + 1.0) - 1  # the flight and the pre-roll
    assert 0 < res.metrics["soc_estimate_error_max_pct"] < 5.0
    assert res.metrics["final_position_error_m"] < 1.0  # it flies


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_baselines_without_rc_states_give_the_rc_pairs_at_equilibrium(kind):
    _, seen, obs = _fly(kind)
    bp = obs.bp
    i_cell = obs.current_a / bp.n_parallel
    want = [i_cell * r for r, _ in bp.rc]
    assert np.allclose(seen[-1][M.NX_BASE : M.NX_BASE + len(want)], want)
    assert obs.margin_v == 0.0  # no covariance: no widening


def test_truth_is_the_run_without_an_observer():
    req, prep = _prep()
    a = simulate(build_controller(req, prep), prep.reference, prep.duration_s, prep.params,
                 x0=prep.x0, plant_params=prep.plant_params, delay_s=prep.delay_s,
                 wind=prep.wind)  # fmt: skip
    assert battery_observer("truth", prep.params) is None
    b, _, _ = _fly("truth")
    assert a.df.equals(b.df)


def test_uncertainty_widens_the_voltage_margin_and_a_reset_restores_it():
    _, prep = _prep()
    obs = BatteryObserver("ekf", prep.params)
    obs.start(0.0, 15.6, 12.0, prep.x0)
    x = obs.measure(0.2, prep.x0)
    first = obs.margin_v
    assert math.isfinite(x[M.ISOC]) and first > 0.0
    for k in range(1, 300):  # 30 s more of the same reading: the filter grows surer
        obs.observe(0.1 * k, 15.6 - 0.0005 * k, 12.0 + 3.0 * math.sin(0.3 * k))
    obs.measure(30.0, prep.x0)
    assert 0.0 < obs.margin_v < first

    class Nmpc:
        def __init__(self):
            from energympc.ocp import NMPCConfig

            cfg = NMPCConfig.from_constraints().replace(v_min_cell_v=3.355)
            self.cfg, self.name, self.calls = cfg, "nmpc", []

        def set_v_min_cell_v(self, v):
            self.cfg = self.cfg.replace(v_min_cell_v=v)

        def reset(self, x0=None, t0=0.0):
            pass

        def step(self, t, x, reference):
            self.calls.append(self.cfg.v_min_cell_v)
            return np.zeros(4), {"ok": True}

    inner = Nmpc()
    base = inner.cfg.v_min_cell_v
    assert base == 3.355
    m = VoltageMargin(inner, obs)
    _, info = m.step(0.0, x, None)
    assert inner.calls[-1] == pytest.approx(base + obs.margin_v, abs=1e-4)
    assert info["voltage_margin_v"] == pytest.approx(obs.margin_v, abs=1e-4)
    m.reset()
    assert inner.cfg.v_min_cell_v == base


def test_same_seed_same_flight_other_seed_other_samples():
    a, _, _ = _fly("ekf", seed=0)
    b, _, _ = _fly("ekf", seed=0)
    c, _, _ = _fly("ekf", seed=1)

    def flown(m):  # the host's timings apart (they are not part of the flight)
        return {k: v for k, v in m.items() if k not in HOST_KEYS}

    assert a.df.equals(b.df) and flown(a.metrics) == flown(b.metrics)
    assert a.metrics["soc_estimate_error_max_pct"] != c.metrics["soc_estimate_error_max_pct"]


def test_unknown_kind_is_one_line():
    with pytest.raises(InputError, match=r"--battery-estimate: expected one of ekf, px4"):
        battery_observer("kalman", load_params())
    assert KINDS == ("ekf", "px4", "ardupilot", "truth")
    for cmd in (["run", "--manoeuvre", "relocate_2m"], ["simulate"], ["robustness"], ["pareto"]):
        err = io.StringIO()
        with redirect_stderr(err), redirect_stdout(io.StringIO()), pytest.raises(SystemExit) as e:
            main([*cmd, "--battery-estimate", "kalman"])
        assert e.value.code == 2 and len(err.getvalue().strip().splitlines()) == 1
        assert "--battery-estimate" in err.getvalue()


def test_run_reports_the_estimate_it_flew_on(tmp_path):
    out = io.StringIO()
    with redirect_stdout(out), redirect_stderr(io.StringIO()):
        rc = main(["run", "--manoeuvre", "relocate_2m", "--duration", "1.0", "--json",
                   "--no-report", "--out", str(tmp_path / "r")])  # fmt: skip
    d = json.loads(out.getvalue())
    m = d.get("metrics", d)
    assert rc == 0 and m["battery_estimate"] == "ekf"
    assert m["voltage_margin_v_max"] > 0 and m["soc_estimate_error_rms_pct"] < 5.0
