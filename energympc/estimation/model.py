"""The estimator's equations, built from the one pack model (:mod:`energympc.battery.thevenin`)
and differentiated by CasADi: nothing of the pack is typed here a second time.

State x = [SOC [%], V_RC,1..n [V per cell], s_R [-], s_Q [-], b [A]] for a pack with n RC
pairs: s_R scales the cell's series resistance R0(SOC) (an aged, cold or different pack), s_Q
the capacity (the real pack holds s_Q times the set capacity), and b is the current sensor's
offset, so the pack carries I = I_m - b when the sensor reads I_m.

    x+ = f(x, I_m, dt):  (SOC, V_RC)+ = exact_step(SOC, V_RC, I_m - b, dt) with Q -> s_Q Q,
                         (s_R, s_Q, b)+ = (s_R, s_Q, b)
    V  = h(x, I_m)     = terminal_voltage_v(SOC, V_RC, I_m - b) with R0 -> s_R R0

with the Jacobians F = df/dx, G = df/dI_m, H = dh/dx, D = dh/dI_m. R0 enters the model as the
knot weights of its B-spline, which the curve is linear in, so scaling the weights by s_R
scales R0(SOC) exactly.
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
            "capacity_scale", "current_bias_a")  # fmt: skip


@lru_cache(maxsize=MAX_RC + 1)
def _functions(n_rc: int) -> tuple[ca.Function, ca.Function]:
    """(x, I_m, dt, p) -> (f, F, G) and (x, I_m, p) -> (h, H, D) for ``n_rc`` pairs."""
    x = ca.SX.sym("x", n_rc + 4)
    i_m, dt = ca.SX.sym("i_m"), ca.SX.sym("dt")
    p = ca.SX.sym("p", len(layout.PARAM_NAMES))
    bs = dict(layout.symbols(p, _INDEX))
    soc, v_rc, scale, cap, bias = x[0], x[1 : 1 + n_rc], x[1 + n_rc], x[2 + n_rc], x[3 + n_rc]
    bs["r0_e"] = bs["r0_e"] * scale
    bs["capacity_ah"] = bs["capacity_ah"] * cap
    current = i_m - bias
    soc_n, v_rc_n = thevenin.exact_step(soc, v_rc, current, dt, bs)
    f = ca.vertcat(soc_n, v_rc_n, scale, cap, bias)
    h = thevenin.terminal_voltage_v(soc, v_rc, current, bs)
    step = ca.Function("ekf_f", [x, i_m, dt, p], [f, ca.jacobian(f, x), ca.jacobian(f, i_m)])
    meas = ca.Function("ekf_h", [x, i_m, p], [h, ca.jacobian(h, x), ca.jacobian(h, i_m)])
    return step, meas


class PackModel:
    """The equations of the module docstring for pack ``bp``, as numbers in, numbers out."""

    def __init__(self, bp: BatteryParams):
        self.bp = bp
        self.n_rc = len(bp.rc)
        self.names = state_names(self.n_rc)
        self._p = pack_vector(bp)
        self._step, self._meas = _functions(self.n_rc)

    def step(self, x, current_a: float, dt_s: float):
        """(f, F, G): the state after ``dt_s`` [s] under measured current ``current_a`` [A]."""
        f, F, G = self._step(x, current_a, dt_s, self._p)
        return np.array(f).ravel(), np.array(F), np.array(G).ravel()

    def measure(self, x, current_a: float):
        """(h, H, D): the predicted terminal voltage [V] and its derivatives."""
        h, H, D = self._meas(x, current_a, self._p)
        return float(h), np.array(H).ravel(), float(D)

    def ocv_pack_v(self, soc_pct: float) -> float:
        """Open-circuit pack voltage [V] at ``soc_pct`` (rest, no RC voltage)."""
        return self.bp.n_series * float(thevenin.ocv_cell_v(soc_pct, self.bp))

    def soc_at_rest_pct(self, voltage_v: float) -> float:
        """SOC [%] whose open-circuit pack voltage is ``voltage_v`` (the OCV is monotone;
        clamped to [0, 100])."""
        grid = np.linspace(0.0, 100.0, 1001)
        ocv = self.bp.n_series * np.asarray(thevenin.ocv_cell_v(grid, self.bp))
        return float(np.interp(voltage_v, np.maximum.accumulate(ocv), grid))
