"""The estimator's equations, built from the one pack model (:mod:`energympc.battery.thevenin`)
and differentiated by CasADi: nothing of the pack is typed here a second time.

State x = [SOC [%], V_RC,1..n [V per cell], s_R [-], s_Q [-], b [A], I [A]] for a pack with n
RC pairs: s_R scales the cell's series resistance R0(SOC) (an aged, cold or different pack), s_Q
the capacity (the real pack holds s_Q times the set capacity), b is the current sensor's offset
and I the current the pack carries, so the sensor reads I_m = I + b (+ noise).

The pack current is a state, not the measured input, because the sensor's noise is not in the
pack: a filter that put the noisy I_m into h would regress V on that noise and pull s_R towards
0 (errors in variables; at rest, where the noise is all the current variation there is, it did).

    x+ = f(x, dt):  (SOC, V_RC)+ = exact_step(SOC, V_RC, I, dt) with Q -> s_Q Q,
                    (s_R, s_Q, b, I)+ = (s_R, s_Q, b, I)
    V   = h(x)    = terminal_voltage_v(SOC, V_RC, I) with R0 -> s_R R0
    I_m = I + b

with the Jacobians F = df/dx, H = dh/dx and the Hessian H_xx (the column of F for I is the
response to the current held over dt, G). R0 enters the model as the knot weights of its
B-spline, which the curve is linear in, so scaling the weights by s_R scales R0(SOC) exactly.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ..battery import layout, thevenin
from ..battery.parameters import MAX_RC, BatteryParams
from ..battery.simulate import pack_vector

_INDEX = {n: i for i, n in enumerate(layout.PARAM_NAMES)}


def state_names(n_rc: int) -> tuple:
    """Names of the state vector's entries for ``n_rc`` RC pairs."""
    return ("soc_pct", *(f"v_rc{i}_v" for i in range(1, n_rc + 1)), "r0_scale",
            "capacity_scale", "current_bias_a", "current_a")  # fmt: skip


@lru_cache(maxsize=MAX_RC + 1)
def _functions(n_rc: int) -> tuple[ca.Function, ca.Function]:
    """(x, dt, p) -> (f, F) and (x, p) -> (h, H, H_xx) for ``n_rc`` pairs."""
    x = ca.SX.sym("x", n_rc + 5)
    dt = ca.SX.sym("dt")
    p = ca.SX.sym("p", len(layout.PARAM_NAMES))
    bs = dict(layout.symbols(p, _INDEX))
    soc, v_rc, scale, cap = x[0], x[1 : 1 + n_rc], x[1 + n_rc], x[2 + n_rc]
    bs["r0_e"] = bs["r0_e"] * scale
    bs["capacity_ah"] = bs["capacity_ah"] * cap
    current = x[4 + n_rc]
    soc_n, v_rc_n = thevenin.exact_step(soc, v_rc, current, dt, bs)
    f = ca.vertcat(soc_n, v_rc_n, x[1 + n_rc :])
    h = thevenin.terminal_voltage_v(soc, v_rc, current, bs)
    step = ca.Function("ekf_f", [x, dt, p], [f, ca.jacobian(f, x)])
    meas = ca.Function("ekf_h", [x, p], [h, ca.jacobian(h, x), ca.hessian(h, x)[0]])
    return step, meas


class PackModel:
    """The equations of the module docstring for pack ``bp``, as numbers in, numbers out."""

    def __init__(self, bp: BatteryParams):
        self.bp = bp
        self.n_rc = len(bp.rc)
        self.names = state_names(self.n_rc)
        self._p = pack_vector(bp)
        self._step, self._meas = _functions(self.n_rc)

    def step(self, x, dt_s: float):
        """(f, F): the state after ``dt_s`` [s], the pack current held at the state's."""
        f, F = self._step(x, dt_s, self._p)
        return np.array(f).ravel(), np.array(F)

    def measure(self, x):
        """(h, H, H_xx): the predicted terminal voltage [V], its gradient and its Hessian."""
        h, H, Hxx = self._meas(x, self._p)
        return float(h), np.array(H).ravel(), np.array(Hxx)

    def ocv_pack_v(self, soc_pct: float) -> float:
        """Open-circuit pack voltage [V] at ``soc_pct`` (rest, no RC voltage)."""
        return self.bp.n_series * float(thevenin.ocv_cell_v(soc_pct, self.bp))

    def soc_at_rest_pct(self, voltage_v: float) -> float:
        """SOC [%] whose open-circuit pack voltage is ``voltage_v`` (the OCV is monotone;
        clamped to [0, 100])."""
        grid = np.linspace(0.0, 100.0, 1001)
        ocv = self.bp.n_series * np.asarray(thevenin.ocv_cell_v(grid, self.bp))
        return float(np.interp(voltage_v, np.maximum.accumulate(ocv), grid))
