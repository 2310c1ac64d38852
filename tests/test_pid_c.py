"""The cascaded PID in C (ems_pid.c) called directly: the hover equilibrium is the model's trim,
the actuator inverse is the model's numeric inverse (model.propulsion_commands, which stays in
Python for the trim and the analyses) bit for bit, anti-windup and integrator clamps, the
hand-over's throttle, and the strict C99 build of its exported files."""

import re
import shutil
import subprocess
from dataclasses import fields

import numpy as np
import pytest

from energympc.control.pid import PIDGains
from energympc.solvers import pid_c
from energympc.solvers.library import STRICT_FLAGS
from energympc.vehicle.model import (
    NU,
    hover_state,
    hover_trim,
    param_vector,
    propulsion_commands,
    servo_for_angles,
)
from energympc.vehicle.parameters import load_constraints, load_params

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
P = load_params()
PV = param_vector(P)
C = load_constraints()
LO, HI = np.array(C.u_lower, float), np.array(C.u_upper, float)
TRIM = np.clip(hover_trim(PV), LO, HI)
T = 0.02


def make(gains=None, predict=False):
    return pid_c.PidC(gains or PIDGains(), PV, LO, HI, TRIM, 0.028, predict, T)


def step(c, t, x, r0, a_ref=(0.0, 0.0, 0.0)):
    c.xs[:] = x
    c.ref[:] = r0
    c.a_ref[:] = a_ref
    p = c.p
    c.lib.ems_pid_step(c.ptr, t, p["xs"], p["ref"], p["a_ref"], p["u"], p["info"])
    return c.u.copy()


def state(c):
    c.lib.ems_pid_binding_state(c.ptr, c.p["state"])
    return c.state[0:3].copy(), c.state[3:6].copy()


def at_rest(soc_pct=70.0, position=(0.0, 0.0, -1.0)):
    x = hover_state(PV, soc_pct, position)
    return x, x[:13].copy()  # the reference: the same pose, at rest


@pytest.mark.parametrize("soc_pct", [100.0, 60.0, 25.0])
def test_at_rest_on_the_reference_it_commands_the_models_trim_at_that_pack_state(soc_pct):
    c = make()
    x, r0 = at_rest(soc_pct)
    for k in range(5):  # no error: nothing integrates, the command stays the trim
        u = step(c, k * T, x, r0)
        assert np.array_equal(u, np.clip(hover_trim(PV, x), LO, HI))
    i_v, i_w = state(c)
    assert not i_v.any() and not i_w.any()
    assert c.info.thrust_n == PV[0] * PV[17]  # m g, exactly


def test_actuator_inverse_is_the_models_numeric_inverse_bit_for_bit():
    """A pure yaw moment M_z and a thrust: T and T_z come out unchanged (the gimbal at zero),
    and (dF, dFdiff) are model.propulsion_commands' at the bench voltage, over the whole range of
    yaw torques (past the parabola's vertex too, where the quadratic has no real root)."""
    c = make()
    rng = np.random.default_rng(0)
    u_raw, out = np.zeros(NU), np.zeros(3)
    for tz in np.concatenate([rng.uniform(-0.3, 0.3, 300), np.linspace(-0.09, -0.08, 50)]):
        T_axis = rng.uniform(3.0, 20.0)
        M = np.array([0.0, 0.0, -tz])
        c.lib.ems_pid_invert_wrench(c.ptr, T_axis, M.ctypes.data, 0.0, u_raw.ctypes.data,
                                    out.ctypes.data)  # fmt: skip
        assert out[0] == T_axis and out[1] == tz and out[2] == 1.0
        assert tuple(u_raw[2:]) == propulsion_commands(T_axis, tz, PV)
        assert tuple(u_raw[:2]) == servo_for_angles(0.0, 0.0, PV)


def test_far_from_the_reference_the_position_integrators_do_not_wind_up():
    c = make()
    x, r0 = at_rest()
    r0[6:9] = (40.0, -30.0, -20.0)  # speed-limited on every axis
    for k in range(100):
        u = step(c, k * T, x, r0)
        assert np.all(u >= LO) and np.all(u <= HI)
    i_v, _ = state(c)
    assert np.array_equal(i_v, np.zeros(3))
    assert c.info.saturated == 1  # the tilt limit holds the horizontal demand


def test_the_vertical_integrator_grows_with_a_steady_velocity_error_and_stops_at_its_clamp():
    g = PIDGains()
    c = make(g)
    x, r0 = at_rest()
    r0[2] = -0.2  # a climb rate the vehicle (held here) does not follow
    i_z = []
    for k in range(400):
        step(c, k * T, x, r0)
        i_z.append(state(c)[0][2])
    i_z = np.array(i_z)
    # ki_z e_v dt a period (the first period's dt: the configured one) until the clamp:
    # ki_z * 0.2 m/s for 8 s = 6.4 m/s^2 > i_max_z
    assert i_z[0] == pytest.approx(g.ki_z * -0.2 * T, rel=1e-12)
    np.testing.assert_allclose(np.diff(i_z[:40]), g.ki_z * -0.2 * T, rtol=1e-9)
    assert np.all(np.diff(i_z) <= 0.0) and i_z[-1] == -g.i_max_z_mps2
    assert state(c)[0][0] == state(c)[0][1] == 0.0  # no horizontal error, nothing there


def test_handover_takes_the_previous_throttle_and_fades_the_residual_out():
    g = PIDGains()
    c = make(g)
    x, r0 = at_rest()
    # far more throttle than hover: the vertical integrator cannot hold it all (clamped), the
    # rest is the residual that fades out
    u_prev = np.array([0.2, -0.3, TRIM[2] + 0.3, 0.05])
    p = c.p
    c.u_prev[:] = u_prev
    c.lib.ems_pid_handover_begin(c.ptr, p["u_prev"], p["u_prev"])
    c.x[:] = x
    c.xs[:] = x
    c.ref[:] = r0
    c.a_ref[:] = 0.0
    c.lib.ems_pid_handover(c.ptr, 1.0, p["u_prev"], p["x"], p["xs"], p["ref"], p["a_ref"],
                           p["u"])  # fmt: skip
    first = c.u.copy()
    assert first[2] == pytest.approx(u_prev[2], abs=1e-12)
    # the servo channels are the PID's own at once (not u_prev's): at rest on the reference, the
    # gimbal at zero
    np.testing.assert_allclose(first[:2], servo_for_angles(0.0, 0.0, PV), rtol=0, atol=1e-12)
    i_v, _ = state(c)
    assert i_v[2] == -g.i_max_z_mps2  # the extra thrust taken as a steady force, clamped
    # at rest on the reference nothing else changes: the throttle's excess over its final
    # value falls by exp(-T / tau) a period
    d = np.array([step(c, 1.0 + k * T, x, r0)[2] for k in range(1, 400)])
    excess = d[:20] - d[-1]
    assert excess[0] > 0.05
    np.testing.assert_allclose(excess[1:] / excess[:-1], np.exp(-T / g.handover_tau_s), rtol=1e-6)


def test_pid_c_files_build_strictly_and_call_no_system(tmp_path):
    names = tuple(f.name for f in fields(PIDGains))
    files = pid_c.project_files(names)
    assert f"EMS_PID_NGAINS {len(names)}" in files["energympc_pid_dims.h"]
    src = files["ems_pid.c"]
    assert not re.search(r"\b(malloc|calloc|realloc|free|printf|fopen|clock_gettime)\b", src)
    assert set(re.findall(r"#include <(\w+)\.h>", src)) == {"float", "math"}
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    for f in ("ems_pid.c", "ems_pid_model.c"):
        assert "alloc(" not in files[f], f
        build = subprocess.run(["gcc", *STRICT_FLAGS.split(), "-c", f], cwd=tmp_path,
                               capture_output=True, text=True)  # fmt: skip
        assert build.returncode == 0 and not build.stderr, build.stderr


def test_the_gains_vector_is_in_the_order_of_the_fields_the_header_names():
    names = [f.name for f in fields(PIDGains)]
    g = PIDGains(**{n: float(i) for i, n in enumerate(names)})
    assert g.vector() == [float(i) for i in range(len(names))]
    header = pid_c.dims_header(tuple(names))
    for i, n in enumerate(names):
        assert f"#define EMS_PID_G_{n.upper()} {i}\n" in header
