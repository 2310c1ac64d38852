"""The simulator's parts alone: the delay line, the command sanitiser, the wind model, the plant
propagator, the run's argument checks, the records and the summary metrics."""

import math

import numpy as np
import pandas as pd
import pytest
from conftest import ideal_supply

from energympc.control.reference import SetPoint
from energympc.errors import InputError
from energympc.simulation import (
    CommandSanitiser,
    DelayLine,
    ExceptionLog,
    Plant,
    PlantRecord,
    Wind,
    assemble_result,
    control_row,
    initial_state,
    prepare_run,
    release_latency_s,
    simulate,
    summarise,
)
from energympc.vehicle.model import ISOC, NU, NX, STATE_NAMES, hover_trim, param_vector
from energympc.vehicle.parameters import load_constraints, load_params

# ------------------------------------------------------------------------------ delay line


def _applied_pieces(line, t_grid):
    """(start, end, command id) of every piece over the grid, adjacent equal ids merged."""
    pieces = []
    for t0, t1 in zip(t_grid[:-1], t_grid[1:], strict=True):
        tau = t0
        for h, u in line.segments(t0, t1):
            uid = int(u[0])
            if pieces and pieces[-1][2] == uid and abs(pieces[-1][1] - tau) < 1e-12:
                pieces[-1][1] = tau + h
            else:
                pieces.append([tau, tau + h, uid])
            tau += h
        assert tau == pytest.approx(t1, abs=1e-12)  # the pieces cover the plant step
    return pieces


def test_delay_line_applies_each_command_exactly_delay_later():
    """Commands issued on a 20 ms grid with a 28 ms delay, a 5 ms plant grid: command k holds
    from t_k + 28 ms to t_{k+1} + 28 ms, splitting plant steps at instants off their grid."""
    dt, delay = 0.005, 0.028
    line = DelayLine(np.array([-1.0]), delay)
    t_grid = np.arange(0, 41) * dt  # 0 .. 0.2 s
    issue = [0.0, 0.02, 0.04, 0.06, 0.08, 0.10]
    for k, t in enumerate(issue):
        assert line.push(t, np.array([float(k)])) == pytest.approx(t + delay, abs=1e-15)
    pieces = _applied_pieces(line, t_grid)
    assert pieces[0][2] == -1 and pieces[0][1] == pytest.approx(delay, abs=1e-12)
    for k, (start, end, uid) in enumerate(pieces[1:]):
        assert uid == k
        assert start == pytest.approx(issue[k] + delay, abs=1e-12)
        if k + 1 < len(issue):
            assert end == pytest.approx(issue[k + 1] + delay, abs=1e-12)
    assert len(line) == 0 and line.applied[0] == len(issue) - 1


def test_delay_line_never_lets_a_late_command_overtake():
    """Commands every 20 ms released after random latencies of up to 60 ms: none arrives before
    the one issued ahead of it, each is held from its arrival instant, in the order issued."""
    rng = np.random.default_rng(7)
    line = DelayLine(np.array([-1.0]), 0.01)
    t_issue = np.arange(30) * 0.02
    latency = rng.uniform(0.0, 0.06, t_issue.size)
    arrivals = [line.push(t, np.array([float(k)]), lat)
                for k, (t, lat) in enumerate(zip(t_issue, latency, strict=True))]  # fmt: skip
    assert np.any(t_issue[1:] + latency[1:] < t_issue[:-1] + latency[:-1])  # overtaking tried
    assert np.all(np.diff(arrivals) >= 0.0)
    assert np.all(np.asarray(arrivals) >= t_issue + latency + 0.01 - 1e-15)
    pieces = _applied_pieces(line, np.arange(0, 161) * 0.005)
    ids = [uid for *_, uid in pieces]
    # held in issue order (one whose successor arrives at the same instant is never held)
    assert ids == sorted(ids) and ids[-1] == 29
    for start, _, uid in pieces[1:]:
        assert start == pytest.approx(arrivals[uid], abs=1e-12)


def test_delay_line_without_delay_applies_at_once_and_on_grid_arrivals_at_the_step_end():
    line = DelayLine(np.array([0.0]), 0.0)
    line.push(0.0, np.array([1.0]))
    assert [(h, u[0]) for h, u in line.segments(0.0, 0.005)] == [(0.005, 1.0)]
    # a command arriving exactly at the end of the step: not during it, held from then on
    line = DelayLine(np.array([0.0]), 0.005)
    line.push(0.0, np.array([1.0]))
    assert [u[0] for _, u in line.segments(0.0, 0.005)] == [0.0]
    assert line.applied[0] == 1.0 and len(line) == 0


def test_release_latency_is_clipped_to_one_period_and_nan_is_none():
    assert release_latency_s(0.005, 0.02) == 0.005
    assert release_latency_s(0.5, 0.02) == 0.02 and release_latency_s(math.inf, 0.02) == 0.02
    assert release_latency_s(-0.01, 0.02) == 0.0 and release_latency_s(None, 0.02) == 0.0
    assert release_latency_s(math.nan, 0.02) == 0.0


def test_a_nan_latency_does_not_hold_up_later_commands():
    """A controller reporting a NaN latency once: its later commands still reach the plant
    (a NaN arrival time at the head of the link used to block every one after it)."""
    params = load_params()
    trim = hover_trim(param_vector(params))

    class Once:
        name = "once"

        def reset(self, x0, t0=0.0):
            self.k = 0

        def step(self, t, x, ref):
            self.k += 1
            u = trim.copy()
            u[2] = 0.9
            return u, {"latency_s": math.nan if self.k == 1 else 0.0}

    res = simulate(Once(), SetPoint(), 0.2, params)
    assert res.df["dF"].iloc[-1] == 0.9 and res.controls["latency_s"].iloc[0] == 0.0


# --------------------------------------------------------------------------- sanitiser


def test_sanitiser_keeps_the_last_finite_command_and_clips():
    lo, hi = np.array([-1.0, -1.0, 0.0, -0.5]), np.array([1.0, 1.0, 1.0, 0.5])
    s = CommandSanitiser(lo, hi, [0.0, 0.0, 2.0, 0.0])
    assert np.array_equal(s.last, [0.0, 0.0, 1.0, 0.0])  # the initial input is clipped too
    u, bad = s([0.2, -3.0, 0.4, 0.1])
    assert not bad and np.array_equal(u, [0.2, -1.0, 0.4, 0.1])
    for cmd in ([np.nan, 0.0, 0.9, 0.0], [0.0, np.inf, 0.9, 0.0], [0.5, 0.5], None):
        u, bad = s(cmd)
        assert bad and np.array_equal(u, [0.2, -1.0, 0.4, 0.1])  # the last good one, clipped
    u, bad = s(np.array([0.3, 0.3, 0.3, 0.3]))
    assert not bad and np.array_equal(s.last, [0.3, 0.3, 0.3, 0.3])


def test_sanitiser_output_does_not_alias_the_controllers_array():
    s = CommandSanitiser(-np.ones(NU), np.ones(NU), np.zeros(NU))
    cmd = np.full(NU, 0.5)
    u, _ = s(cmd)
    cmd[:] = 7.0  # a controller reusing its buffer must not change what was sent
    assert np.array_equal(u, np.full(NU, 0.5)) and np.array_equal(s.last, np.full(NU, 0.5))


# -------------------------------------------------------------------------------- wind


def test_wind_mean_blows_from_the_named_direction():
    assert np.allclose(Wind(3.0, 0.0).mean_velocity_mps, [-3.0, 0.0, 0.0])  # from N: to S
    assert np.allclose(Wind(2.0, 90.0).mean_velocity_mps, [0.0, -2.0, 0.0])  # from E: to W
    draw = Wind(2.0, 90.0).sampler(0.005, seed=1)
    assert all(np.allclose(draw(), [0.0, -2.0, 0.0]) for _ in range(10))  # no gusts: constant


def test_wind_gusts_are_seeded_and_have_the_stated_statistics():
    """Gauss-Markov gusts: mean wind, std sigma (sigma / 3 vertically), lag-one correlation
    exp(-dt / tau); the same seed gives the same sequence."""
    w = Wind(speed_mps=4.0, from_deg=30.0, gust_std_mps=0.8, gust_tau_s=0.5)
    dt, n = 0.05, 100_000
    a, b, c = (w.sampler(dt, seed) for seed in (11, 11, 12))
    va = np.array([a() for _ in range(n)])
    vb = np.array([b() for _ in range(50)])
    vc = np.array([c() for _ in range(50)])
    assert np.array_equal(va[:50], vb) and not np.allclose(va[:50], vc)
    g = va - w.mean_velocity_mps
    phi = math.exp(-dt / w.gust_tau_s)
    n_eff = n * (1 - phi) / (1 + phi)  # effective independent samples of an AR(1) sequence
    std = np.array([0.8, 0.8, 0.8 / 3])
    assert np.all(np.abs(g.mean(axis=0)) < 4 * std / math.sqrt(n_eff))
    assert np.allclose(g.std(axis=0), std, rtol=0.05)
    rho = [np.corrcoef(g[:-1, j], g[1:, j])[0, 1] for j in range(3)]
    assert np.allclose(rho, phi, atol=0.01)


@pytest.mark.parametrize("field,value", [("speed_mps", -1.0), ("gust_std_mps", np.nan),
                                         ("gust_tau_s", 0.0), ("from_deg", np.inf)])  # fmt: skip
def test_wind_refuses_bad_values(field, value):
    with pytest.raises(InputError, match=field):
        Wind(**{field: value})


# ------------------------------------------------------------------------------- plant


@pytest.fixture(scope="module")
def ideal():
    return ideal_supply()


def test_plant_holds_the_hover_trim_in_still_air(ideal):
    plant = Plant(ideal)
    x = initial_state(ideal, (0.0, 0.0, -2.0))
    u = hover_trim(param_vector(ideal), x)
    for _ in range(200):  # 1 s
        x = plant.advance(x, u, np.zeros(3), 0.005)
        assert not plant.settle(x)
    assert np.max(np.abs(x[0:6])) < 1e-6 and np.allclose(x[6:9], [0.0, 0.0, -2.0], atol=1e-6)
    assert plant.energy_j > 0


def test_plant_is_pushed_downwind(ideal):
    plant = Plant(ideal)
    x = initial_state(ideal, (0.0, 0.0, -2.0))
    u, wind = hover_trim(param_vector(ideal), x), Wind(4.0, 90.0).mean_velocity_mps  # to West
    for _ in range(40):
        x = plant.advance(x, u, wind, 0.005)
    assert x[1] < -1e-3 and abs(x[0]) < 1e-3 * abs(x[1]) + 1e-9  # body e-velocity: westward


def test_plant_energy_agrees_with_the_charge_drawn():
    """The left-point energy sum V I h and the model's coulomb-counted SOC: E / Q is the mean
    terminal voltage (within 1 %) over a second of hover on the real pack."""
    params = load_params()
    plant = Plant(params)
    x = initial_state(params, (0.0, 0.0, -2.0))
    u = hover_trim(param_vector(params), x)
    soc0, volts = x[ISOC], []
    for _ in range(200):
        volts.append(plant.outputs(x, u, np.zeros(3))[1])
        x = plant.advance(x, u, np.zeros(3), 0.005)
    charge_c = (soc0 - x[ISOC]) / 100.0 * params.battery["capacity_ah"] * 3600.0
    assert charge_c > 0
    assert plant.energy_j / charge_c == pytest.approx(np.mean(volts), rel=0.01)
    assert 0 < plant.loss_j < 0.2 * plant.energy_j  # the pack's own losses: a small share


def test_plant_settle_normalises_and_stops_on_the_ground():
    plant = Plant(load_params())
    x = np.zeros(NX)
    x[0:6] = [0.5, 0.2, 3.0, 0.1, 0.1, 0.1]
    x[8], x[9:13] = 0.01, [2.0, 0.0, 0.0, 0.0]  # 1 cm below ground, unnormalised quaternion
    assert plant.settle(x)
    assert x[8] == 0.0 and np.all(x[0:6] == 0.0) and np.array_equal(x[9:13], [1, 0, 0, 0])
    assert plant.max_impact_mps == 3.0
    y = np.zeros(NX)
    y[2], y[8], y[9] = 1.0, -0.5, 1.0  # in the air: untouched
    assert not plant.settle(y) and y[2] == 1.0 and plant.max_impact_mps == 3.0
    y[8] = np.nan  # a diverged state is not ground contact
    assert not plant.settle(y)


# ---------------------------------------------------------------------------- arguments


def test_prepare_run_defaults():
    params, c = load_params(), load_constraints()
    cfg = prepare_run(SetPoint((1.0, 2.0, -1.5)), 5.0, params)
    assert (cfg.n_steps, cfg.ratio, cfg.dt) == (1000, 4, 0.005)
    assert cfg.delay_s == params.input_delay_s and cfg.delay_s > 0
    assert np.allclose(cfg.x0[6:9], [1.0, 2.0, -1.5]) and cfg.x0.shape == (NX,)
    assert np.all(cfg.u_start >= c.u_lower) and np.all(cfg.u_start <= c.u_upper)
    clipped = prepare_run(SetPoint(), 1.0, params, u0=[9.0, -9.0, 9.0, 0.0])
    assert np.array_equal(clipped.u_start, np.clip([9.0, -9.0, 9.0, 0.0], c.u_lower, c.u_upper))


@pytest.mark.parametrize("kw,match", [
    (dict(duration_s=0.0), "duration"),
    (dict(duration_s=1e9), "limit"),
    (dict(plant_rate_hz=200.0, control_rate_hz=1e-308), "integer multiple"),
    (dict(plant_rate_hz=200.0, control_rate_hz=60.0), "integer multiple"),
    (dict(delay_s=-0.01), "delay"),
    (dict(u0=[0.0, 0.0]), "u0"),
    (dict(u_bounds=([0.0], [1.0])), "bound"),
    (dict(x0=np.full(NX, np.nan)), "initial state"),
])  # fmt: skip
def test_prepare_run_refuses_bad_arguments(kw, match):
    kw = {"duration_s": 1.0, **kw}
    with pytest.raises(InputError, match=match):
        prepare_run(SetPoint(), kw.pop("duration_s"), load_params(), **kw)


# ------------------------------------------------------------------------------ records


def test_exception_log_counts_each_traceback_once_from_its_first_time():
    log = ExceptionLog()
    log.add(0.0, {"status": "ok"})
    log.add(0.02, {"status": "fallback", "traceback": "Traceback A"})
    log.add(0.04, {"status": "fallback", "traceback": "Traceback B"})
    log.add(0.06, {"status": "other", "traceback": "Traceback A"})
    a, b = log.entries()
    assert (a["t_s"], a["count"], a["status"], a["traceback"]) == (0.02, 2, "fallback",
                                                                    "Traceback A")  # fmt: skip
    assert (b["t_s"], b["count"]) == (0.04, 1)


def test_control_row_names_every_input():
    kw = dict(
        status="ok",
        solve_ms=1.0,
        wall_ms=2.0,
        iterations=3,
        cost=0.5,
        sanitised=False,
        mode="pid",
        latency_s=0.0,
    )
    row = control_row(0.1, [1.0, 2.0, 3.0, 4.0], **kw)
    assert [row[f"cmd_{n}"] for n in ("dR", "dP", "dF", "dFdiff")] == [1.0, 2.0, 3.0, 4.0]
    with pytest.raises(ValueError):
        control_row(0.1, [1.0], **kw)


# ------------------------------------------------------------------------------ summary


def _crafted(params, n=101, dt=0.01):
    """SYNTHETIC run: 1 m above a set point at (0, 0, -1), 0.1 m off in north for the first 40
    rows then on it; yawed 10 deg off the reference for the first 40 rows and rolled 20 deg at
    row 5; 10 A at 16 V except 30 A at 14 V at row 7; SOC 90 % -> 80 %."""
    rec = PlantRecord(n - 1)
    for k in range(n):
        x = np.zeros(NX)
        x[6:9] = [0.1 if k < 40 else 0.0, 0.0, -1.0]
        a = math.radians(10.0 if k < 40 else 0.0)
        x[9:13] = [math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)]  # yaw about z: no tilt
        if k == 5:
            r = math.radians(20.0)
            x[9:13] = [math.cos(r / 2), math.sin(r / 2), 0.0, 0.0]
        x[ISOC] = 90.0 - 10.0 * k / (n - 1)
        cur, volt = (30.0, 14.0) if k == 7 else (10.0, 16.0)
        rec.put(k, x, np.zeros(NU), np.zeros(3), cur, volt)
    controls = pd.DataFrame([control_row(0.02 * j, np.zeros(NU), status="ok" if j % 3 else "qp",
                                         solve_ms=float(j), wall_ms=0.0, iterations=1, cost=0.0,
                                         sanitised=False, mode="m", latency_s=0.0)
                             for j in range(9)])  # fmt: skip
    return assemble_result(rec.x, rec.u, rec.i, rec.v, rec.w, rec.ground, dt,
                           SetPoint((0.0, 0.0, -1.0)), controls, [], params, 7200.0, 0.05, 0.0,
                           loss_j=360.0)  # fmt: skip


def test_summarise_gives_the_known_numbers_of_a_crafted_run():
    params = load_params()
    m = _crafted(params).metrics
    assert m["tracking_rms_m"] == pytest.approx(math.sqrt(40 * 0.01 / 101), rel=1e-12)
    assert m["max_position_error_m"] == pytest.approx(0.1) and m["final_position_error_m"] == 0
    assert m["settling_time_s"] == pytest.approx(0.40)  # first row back inside 5 cm
    att_sq = (39 * 10.0**2 + 20.0**2) / 101  # 39 yawed rows, one rolled (row 5)
    assert m["attitude_rms_deg"] == pytest.approx(math.sqrt(att_sq), rel=1e-9)
    assert m["max_tilt_deg"] == pytest.approx(20.0, rel=1e-9)
    assert m["energy_used_wh"] == pytest.approx(2.0) and m["loss_wh"] == pytest.approx(0.1)
    assert m["soc_used_pct"] == pytest.approx(10.0) and m["soc_final_pct"] == pytest.approx(80.0)
    cap = params.battery["capacity_ah"]
    assert m["charge_used_mah"] == pytest.approx(0.1 * cap * 1000.0)
    assert m["peak_current_a"] == 30.0
    assert m["mean_current_a"] == pytest.approx((100 * 10.0 + 30.0) / 101)
    assert m["min_cell_voltage_v"] == pytest.approx(14.0 / params.battery["cells"])
    assert m["controller_failures"] == 3  # j = 0, 3, 6
    assert m["solve_ms_max"] == 8.0 and m["solve_ms_median"] == 4.0
    assert m["finite"] and not m["ground_contact"] and m["duration_s"] == pytest.approx(1.0)


def test_summarise_settling_time_when_never_off_and_when_never_back():
    params = load_params()
    res = _crafted(params)
    df = res.df.copy()
    df["pn_m"] = 0.0
    assert summarise(df, res.controls, params, 0.0)["settling_time_s"] == 0.0
    df.loc[df.index[-1], "pn_m"] = 1.0
    assert math.isnan(summarise(df, res.controls, params, 0.0)["settling_time_s"])
    df.loc[df.index[3], STATE_NAMES[0]] = np.nan
    assert not summarise(df, res.controls, params, 0.0)["finite"]


def test_compiled_loop_shares_the_argument_checks():
    """The C closed loop checks its run as the Python loop does (it used to start allocating a
    1e9 s run, and an infinite rate ratio raised OverflowError)."""
    from energympc.control.nmpc import NMPCConfig, NMPCController
    from energympc.simulation.compiled import simulate_compiled

    params = load_params()
    ctrl = NMPCController(NMPCConfig.from_constraints(), params=params)
    with pytest.raises(InputError, match="limit"):
        simulate_compiled(ctrl, SetPoint(), 1e9, params)
    with pytest.raises(InputError, match="integer multiple"):
        simulate_compiled(ctrl, SetPoint(), 1.0, params, control_rate_hz=1e-308)
