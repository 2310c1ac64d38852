"""The supervisor's compiled period (supervisor.kernels, energympc.solvers.fastcall): the ctypes
path, the CasADi-Function path and the general per-part path of the checks give the same numbers, on
random (seeded) states, plans and command histories; without a compiler it still works."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from energympc.control.delay import DelayCompensator, InputHistory
from energympc.solvers.codegen import _compiler
from energympc.solvers.fastcall import FastFunction
from energympc.supervisor import SupervisorConfig
from energympc.supervisor.checks import BatteryCheck, PrimaryCheck
from energympc.supervisor.kernels import PRE_SEGMENTS, StepKernels
from energympc.vehicle import quaternion as quat
from energympc.vehicle.model import ISOC, NU, NX, get_model, hover_trim, param_vector
from energympc.vehicle.parameters import load_constraints, load_params

P = load_params()
PV = param_vector(P)
C = load_constraints()
LO, HI = np.asarray(C.u_lower, float), np.asarray(C.u_upper, float)
TRIM = np.clip(hover_trim(PV), LO, HI)
CFG = SupervisorConfig()
RNG_SEED = 11
# the compiled path needs a C compiler (the others run without)
needs_cc = pytest.mark.skipif(_compiler() is None, reason="no C compiler")


def random_state(rng, n_rc: int = NX - 14) -> np.ndarray:
    """A flying state: position, velocity, rates, a tilted attitude, SOC and RC voltages."""
    x = np.zeros(14 + n_rc)
    x[0:3] = rng.uniform(-2, 2, 3)
    x[3:6] = rng.uniform(-1, 1, 3)
    x[6:9] = rng.uniform(-1, 1, 3) + (0, 0, -1.5)
    x[9:13] = quat.from_euler(*rng.uniform(-0.6, 0.6, 3))
    x[ISOC] = rng.uniform(20, 95)
    x[14:] = rng.uniform(0, 0.05, n_rc)
    return x


def random_command(rng) -> np.ndarray:
    return np.clip(TRIM + rng.uniform(-0.3, 0.3, NU) * (HI - LO), LO, HI)


def compensator(rng, t_now: float) -> DelayCompensator:
    """Commands sent every 20 ms up to ``t_now``, released 0..3 ms late (some late enough to be
    held back behind the previous one)."""
    comp = DelayCompensator(P)
    comp.reset(TRIM)
    for t in np.arange(0.0, t_now + 1e-9, 0.02):
        comp.record(t, random_command(rng), rng.uniform(0.0, 0.003))
    return comp


def reference_propagate(comp: DelayCompensator, t0: float, x0: np.ndarray, t1: float,
                        cut: float | None = None):  # fmt: skip
    """The prediction step by step through the model's CasADi ``step`` (no padding, no
    compiled code): what every fast path must reproduce."""
    x = np.array(x0, float)
    for u, dt in comp.substeps(t0, t1, cut):
        x = np.asarray(get_model().step(x, u, PV, np.zeros(3), dt)).ravel()
    x[9:13] /= np.linalg.norm(x[9:13])
    return x


def kernels(comp: DelayCompensator, compiled: bool) -> StepKernels:
    battery = BatteryCheck(P, CFG, TRIM, PV)
    return StepKernels(CFG, comp, battery, LO, HI, compiled=compiled)


# --------------------------------------------------------------------------------------------
def test_input_history_pieces_are_the_switch_times_and_the_inputs_in_force():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(30):
        h = InputHistory(np.zeros(4), keep_s=0.2)
        t = 0.0
        for _ in range(int(rng.integers(0, 30))):
            # late and equal effect times included (held back to the previous one)
            t += float(rng.choice([0.0, 1e-13, 0.004, 0.02]))
            h.add(t - float(rng.choice([0.0, 0.01])), rng.normal(size=4))
        for _ in range(10):
            t0 = float(rng.uniform(-0.05, t + 0.05))
            t1 = t0 + float(rng.uniform(0.0, 0.08))
            # and an extra cut, inside, outside or on a switch time
            cut = float(rng.choice([t0 + 0.5 * (t1 - t0), t1 + 0.01, *h.switch_times(t0, t1)]))
            for c in (None, cut):
                sw = h.switch_times(t0, t1)  # equal ones included: zero-length pieces
                inside = c is not None and t0 + 1e-12 < c < t1 - 1e-12
                inner = [c] if inside and all(abs(c - s) > 1e-12 for s in sw) else []
                cuts = [t0, *sorted(sw + inner), t1]
                expected = [(a, b, h.input_at(a)) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
                got = h.pieces(t0, t1, c)
                assert [(a, b) for a, b, _ in got] == [(a, b) for a, b, _ in expected]
                assert all(u is v for (_, _, u), (_, _, v) in zip(got, expected, strict=True))


def test_the_ring_gives_the_sub_steps_of_the_history_bit_for_bit():
    """The compiled prediction's sub-steps, made from the ring of recent commands
    (delay.ring_substeps), are the Python path's (DelayCompensator.substeps, fill), to the
    bit: random histories with late commands held back (equal effect times), cuts inside,
    outside and on a switch, and a ring that no longer reaches back far enough."""
    from energympc.control.delay import ring_substeps

    rng = np.random.default_rng(RNG_SEED + 2)
    R, S = 4, 3
    f = ring_substeps(R, S)
    checked = 0
    for _ in range(40):
        comp = DelayCompensator(P)
        comp.reset(random_command(rng))
        times, inputs = np.zeros(R + 1), np.zeros((R, NU))
        ring = comp.history.track(times, inputs)
        t = 0.0
        for _ in range(int(rng.integers(0, 12))):
            t += float(rng.choice([0.02, 0.02, 0.004]))
            comp.record(t, random_command(rng), float(rng.choice([0.0, 0.002, 0.03])))
        t0 = t + float(rng.uniform(-0.01, 0.02))
        t1 = t0 + comp.delay_s
        sw = comp.history.switch_times(t0, t1)
        for cut in (t0 + 0.02, t1 + 0.01, *sw):
            if not ring.covers(t0):
                assert times[ring.head] > t0  # too old for the ring: the Python path
                continue
            U, DT, before, fits = (np.asarray(v) for v in f(times, inputs.T, [t0, t1, cut],
                                                            comp.max_step_s))  # fmt: skip
            assert fits.item() == 1.0
            steps = comp.substeps(t0, t1, cut)
            live = DT.ravel() != 0
            assert DT.ravel()[live].tolist() == [dt for _, dt in steps if dt != 0]
            assert np.array_equal(U.T[live], np.array([u for u, dt in steps if dt != 0]))
            if t0 - 1e-12 <= cut <= t1 + 1e-12:  # the sub-steps of the pieces up to the cut
                k_cut = sum(comp._split(a, b)[0] for a, b, _ in
                            comp.history.pieces(t0, t1, cut) if b <= cut + 1e-12)  # fmt: skip
                assert sum(dt != 0 for _, dt in steps[:k_cut]) == int(before.ravel()[live].sum())
            checked += 1
    assert checked > 60
    # R commands later the ring no longer holds the input in force at the first one's time
    comp = compensator(rng, 0.2)
    ring = comp.history.track(np.zeros(R + 1), np.zeros((R, NU)))
    assert ring.covers(0.2) and not ring.covers(0.2 - 0.02 * R)
    k = kernels(comp, True)
    _, x_hat, _ = k.predict(0.2 - 0.02 * R, random_state(rng), None, 0.2 - 0.02 * R + 0.028)
    assert x_hat is None  # left to the general path


@needs_cc
def test_prediction_and_jump_distances_agree_on_every_path():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(8):
        t = 0.5 + float(rng.uniform(0, 0.02))
        comp = compensator(rng, t - 0.001)
        fast, slow = kernels(comp, True), kernels(comp, False)
        assert fast.pre.compiled and not slow.pre.compiled
        x_last, x_meas = random_state(rng), random_state(rng)
        t0, t_hat = t - 0.02, t + comp.delay_s
        x_pred = reference_propagate(comp, t0, x_last, t)
        x_hat = reference_propagate(comp, t, x_meas, t_hat)
        jump = (np.linalg.norm(x_meas[6:9] - x_pred[6:9]),
                np.linalg.norm(x_meas[0:3] - x_pred[0:3]),
                float(quat.angle_error_rad(x_meas[9:13], x_pred[9:13])))  # fmt: skip
        for k in (fast, slow):
            j, xh, xn = k.predict(t, x_meas, (t0, x_last, None), t_hat)
            assert np.max(np.abs(xh - x_hat)) < 1e-10 and xn is None
            assert np.max(np.abs(np.subtract(j, jump))) < 1e-10
            assert np.max(np.abs(k.pre.res["x_pred"] - x_pred)) < 1e-10
        # and the delay compensator's own (chunked, compiled) propagation
        assert np.max(np.abs(comp.propagate(t, x_meas, t_hat) - x_hat)) < 1e-10
        # an interval with more sub-steps than the call holds is left to the general path
        long_ago = t - 0.011 * (PRE_SEGMENTS + 1)
        j, xh, _ = fast.predict(t, x_meas, (long_ago, x_last, None), t_hat)
        assert j is None and np.max(np.abs(xh - x_hat)) < 1e-10
        assert np.max(np.abs(comp.propagate(long_ago, x_last, t)
                             - reference_propagate(comp, long_ago, x_last, t))) < 1e-10  # fmt: skip


@needs_cc
def test_the_next_jump_check_compares_with_the_state_the_delay_prediction_passes():
    """The delay prediction at t, cut at the next period's time t + T, passes through the
    state the next jump check needs: the inputs over [t, t + T] were all sent before t (the
    delay is longer than a period). The kept state gives that check's distances (and the cut
    prediction the general path's x_hat) without integrating the interval again."""
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(6):
        t = 0.5 + float(rng.uniform(0, 0.02))
        comp = compensator(rng, t - 0.001)
        assert comp.delay_s > 0.02
        fast, slow = kernels(comp, True), kernels(comp, False)
        x_prev = random_state(rng)
        t_hat, t_next = t + comp.delay_s, t + 0.02
        x_hat = reference_propagate(comp, t, x_prev, t_hat, cut=t_next)
        assert np.max(np.abs(comp.predict(t, x_prev, t_next)[1] - x_hat)) < 1e-10
        kept = []
        for k in (fast, slow):
            _, xh, xn = k.predict(t, x_prev, None, t_hat, t_next)
            assert np.max(np.abs(xh - x_hat)) < 1e-10
            x_at_next = xn.copy()
            x_at_next[9:13] /= np.linalg.norm(x_at_next[9:13])
            assert np.max(np.abs(x_at_next - reference_propagate(comp, t, x_prev, t_next))) < 1e-10
            kept.append(xn)
        # the next period: this period's command goes out, the next measurement comes in
        comp.record(t, random_command(rng), 0.002)
        x_meas = reference_propagate(comp, t, x_prev, t_next)
        x_meas[0:9] += rng.normal(0, 0.01, 9)
        q = x_meas[9:13] + rng.normal(0, 0.01, 4)
        x_meas[9:13] = q / np.linalg.norm(q)
        for k, xn in zip((fast, slow), kept, strict=True):
            fresh, _, _ = k.predict(t_next, x_meas, (t, x_prev, None), t_next + comp.delay_s)
            reused, _, _ = k.predict(t_next, x_meas, (t, x_prev, xn), t_next + comp.delay_s)
            assert np.max(np.abs(np.subtract(reused, fresh))) < 1e-10
            assert min(fresh) > 0.0  # the measurement was off the prediction: real distances


def test_a_kept_prediction_is_used_only_for_the_next_check_after_a_finite_estimate():
    from energympc.supervisor.checks import EstimateCheck

    est = EstimateCheck(CFG, lambda t0, x0, t1: x0)
    x, x_next = random_state(np.random.default_rng(RNG_SEED)), np.full(NX, 0.5)
    est.reset(0.0, x)
    est.accept(0.02, x, [], (0.04, x_next))
    assert est.start(0.04)[2] is x_next
    assert est.start(0.05)[2] is None  # a late period: predicted afresh
    est.accept(0.04, x, ["nonfinite_state"], (0.06, x_next))
    assert est.start(0.06) is None  # after a dead-reckoned period: nothing to check against
    est.accept(0.06, x, [])
    assert est.start(0.08)[2] is None


def plan_info(rng, n: int = 26, n_rc: int = 2, with_u: bool = True) -> dict:
    px = np.array([random_state(rng, n_rc) for _ in range(n)])
    info = {"predicted_x": px, "predicted_t": 0.5 + 0.08 * np.arange(n)}
    if with_u:
        info["predicted_u"] = np.array([random_command(rng) for _ in range(n - 1)])
    return info


@pytest.mark.parametrize("n_rc, with_u", [(2, True), (0, True), (2, False)])
def test_plan_envelope_voltages_and_command_flags_agree_with_the_checks(n_rc, with_u):
    rng = np.random.default_rng(RNG_SEED + n_rc)
    comp = compensator(rng, 0.5)
    fast, slow = kernels(comp, True), kernels(comp, False)
    battery, primary = BatteryCheck(P, CFG, TRIM, PV), PrimaryCheck(CFG, LO, HI, C.z_max_m)
    for i in range(6):
        x, u_last = random_state(rng), random_command(rng)
        info = plan_info(rng, n_rc=n_rc, with_u=with_u)
        if i == 1:
            info["predicted_x"][3, 8] = 0.3  # above the ground: out of the envelope
        if i == 2:
            info["predicted_x"][4, 9:13] = quat.from_euler(1.5, 0.0, 0.0)  # 86 deg tilt
        if i == 3:
            info["predicted_x"][5, 0] = np.nan  # a non-finite plan
        u = {4: HI + 0.01, 5: np.r_[np.nan, TRIM[1:]]}.get(i, random_command(rng))
        v_ref = battery.cell_voltage_v(x, info, u_last)  # the general path
        faults_ref = primary(u, info, 1.0)
        for k in (fast, slow):
            nums = k.plan(x, info, u_last, u)
            assert abs(nums.v_cell_min_v - v_ref) < 1e-10
            assert primary(u, info, 1.0, nums) == faults_ref
            px = info["predicted_x"]
            assert nums.plan_finite == bool(np.all(np.isfinite(px)))
            if nums.plan_finite:
                assert abs(nums.z_max_m - px[:, 8].max()) < 1e-12
                assert abs(nums.tilt_max_rad - quat.tilt_rad(px[:, 9:13]).max()) < 1e-10
            assert nums.u_finite == bool(np.all(np.isfinite(u)))
        assert {4: ["bound_violation"], 5: ["nonfinite_command"]}.get(i, []) == [
            f for f in faults_ref if "command" in f or "bound" in f
        ]
    # a plan of another form (no such node count of inputs) is left to the general path
    info = plan_info(rng, n_rc=n_rc)
    info["predicted_u"] = info["predicted_u"][:3]
    assert fast.plan(random_state(rng), info, TRIM) is None


@needs_cc
def test_supervised_flight_is_the_same_with_and_without_compiled_calls():
    from energympc.bench.case import benchmark_case
    from energympc.control.pid import CascadedPID
    from energympc.simulation import simulate
    from energympc.supervisor import Supervisor
    from energympc.supervisor.build import build_nmpc

    x0, ref = benchmark_case(P)
    runs = []
    for compiled in (True, False):
        fallback = CascadedPID(P, C, delay_s=P.input_delay_s)
        cfg = SupervisorConfig(delay_s=P.input_delay_s)
        # a frozen clock: the release latency (the step's duration) is zero in both runs, else
        # the slower path's later commands would fly a (slightly) different trajectory
        sup = Supervisor(build_nmpc(P, C), fallback, P, C, cfg, clock=lambda: 0.0,
                         compiled=compiled)  # fmt: skip
        assert sup.kernels.pre.compiled is compiled
        runs.append(simulate(sup, ref, 0.6, P, x0=x0))
    a, b = (r.df.iloc[:, 1 : 1 + NX].to_numpy() for r in runs)
    assert np.max(np.abs(a - b)) < 1e-9
    status = [s["status"] for s in runs[0].steps]
    assert status == [s["status"] for s in runs[1].steps]
    assert status.count("ok") > 0.9 * len(status)  # the NMPC flew (the checks ran every step)


@needs_cc
def test_without_a_compiler_the_casadi_functions_run_on_the_same_buffers(monkeypatch):
    monkeypatch.setenv("ENERGYMPC_NO_CODEGEN", "1")
    x, A = ca.SX.sym("x", 3), ca.SX.sym("A", 2, 3)
    f = ca.Function("fastcall_test", [x, A], [ca.mtimes(A, ca.sin(x)), ca.sum2(A)],
                    ["x", "A"], ["y", "s"])  # fmt: skip
    fc = FastFunction(f)
    assert not fc.compiled
    rng = np.random.default_rng(RNG_SEED)
    xv, Av = rng.normal(size=3), rng.normal(size=(2, 3))
    fc.arg["x"][:] = xv
    fc.arg["A"][...] = Av
    fc()
    assert np.allclose(fc.res["y"], Av @ np.sin(xv), rtol=0, atol=1e-14)
    assert np.allclose(fc.res["s"], Av.sum(axis=1), rtol=0, atol=1e-14)
    # and the supervisor's period: the same numbers as the compiled call
    monkeypatch.delenv("ENERGYMPC_NO_CODEGEN")
    comp = compensator(rng, 0.5)
    fast = kernels(comp, None)
    monkeypatch.setenv("ENERGYMPC_NO_CODEGEN", "1")
    slow = kernels(comp, None)
    assert fast.pre.compiled and not slow.pre.compiled
    x_meas, x_last = random_state(rng), random_state(rng)
    out = [k.predict(0.51, x_meas, (0.49, x_last, None), 0.51 + comp.delay_s)
           for k in (fast, slow)]  # fmt: skip
    assert np.max(np.abs(out[0][1] - out[1][1])) < 1e-10
    assert math.isclose(out[0][0][0], out[1][0][0], abs_tol=1e-10)


@needs_cc
def test_compiled_call_matches_the_function_and_refuses_sparse_inputs():
    x = ca.SX.sym("x", 4)
    f = ca.Function("fastcall_test_c", [x], [ca.vertcat(ca.exp(x[0]) * x[1], ca.dot(x, x))])
    fc = FastFunction(f, compiled=True)
    assert fc.compiled
    xv = np.array([0.3, -1.2, 2.0, 0.5])
    fc.arg[0][:] = xv
    fc.call()
    assert np.allclose(fc.res[0], np.asarray(f(xv)).ravel(), rtol=1e-15, atol=0)
    sparse = ca.Function("fastcall_sparse", [x], [ca.diag(x)])
    with pytest.raises(ValueError, match="not dense"):
        FastFunction(sparse)


def test_an_unusable_library_falls_back_to_the_casadi_function(monkeypatch, tmp_path):
    import energympc.solvers.fastcall as fastcall

    bogus = tmp_path / "not_a_library.so"
    bogus.write_text("not ELF")
    monkeypatch.setattr(fastcall, "_library", lambda f, flags: str(bogus))
    x = ca.SX.sym("x", 2)
    with pytest.warns(RuntimeWarning, match="not usable"):
        fc = FastFunction(ca.Function("fastcall_bogus", [x], [2 * x]), compiled=True)
    assert not fc.compiled
    fc.arg[0][:] = (1.0, -3.0)
    fc()
    assert fc.res[0].tolist() == [2.0, -6.0]
