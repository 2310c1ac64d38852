"""The energy budget of a flight (issue 18, build 5): fly a manoeuvre of ``end_s`` seconds on at
most ``budget_wh`` Wh at the pack's terminals, with the NMPC's soft energy row (``energy_eps``,
``ems_set_limits``) set every control step by this governor.

The OCP's row bounds the energy the plan uses over its horizon ``H``; the manoeuvre is longer than
``H``, so each step the row gets what is left of the budget minus a *terminal reserve* for the
flight after the horizon:

    eps_k = (E - E_used(t_k) - P(x_k, u_{k-1}) (t_p - t_k)) - P_hover(x_p) (T_end - t_p - H)

with ``t_p``, ``x_p`` the time and state the plan starts from (the delay-compensated ones under
the supervisor: the command in the delay line is already spent), ``E_used`` the terminal energy
integral V I dt so far, and ``P_hover`` the model's pack power at the hover trim. The reserve
assumes the vehicle at least hovers for the rest of the flight: the manoeuvres end at rest at
their target, and at the terminals the power depends on the thrust alone (the hover power is the
least that keeps the vehicle up), so it is the cheapest flight after the horizon; when the
horizon reaches past ``T_end`` the reserve is negative: the hover the plan flies after the end is
not part of the budget. The row is soft (exact L1 penalty ``slack_penalty``); its slack, the
plan's energy over its horizon above ``eps``, is reported.

The row alone does not hold a budget in closed loop: one real-time iteration sees the energy
row linearised, and a plan above eps is pushed back in one full step; on relocate_2m at 1.05x
the optimum the throttle then alternated between 0 and 1 from step to step and the flight used
1.45x its budget (1.8x with ``slack_penalty`` 100 or 1000). So the governor also carries the
row's multiplier between steps as an energy *price* pi [tracking cost per Wh] in the objective,
J = (J_track + pi J_energy) / track_scale, raised by dual ascent while the plan exceeds eps
(:func:`next_price`): the QP then starts each step near the multiplier it needs, and the row
is the backstop. The same flight then used 0.997x its budget.

``E_used`` is what the flight computer can know: the model's pack power V I at the measured state
under the command last sent, integrated by the trapezoid rule between control steps (no reading
of the simulator). The command reaches the motors one input delay later; that shift is not
modelled (under 0.2 % of the energy of a relocation).

The wrappers: :class:`BudgetRow` wraps the NMPC (it sets eps before each step and reports the
slack), :class:`BudgetGoverned` wraps the whole controller (supervised or not: it sees the
measurement and the command sent, and integrates ``E_used``). Both share one
:class:`EnergyBudget`::

    budget = EnergyBudget(0.37, man.duration_s, params)
    ctrl = budget.governed(build_supervised(params, c, budget.row(nmpc)))
    res = simulate(ctrl, man.reference(), man.duration_s, params, x0=man.x0(params))
    budget.summary(res.metrics)     # budget_wh, energy_used_wh, budget_slack_wh_max, held
"""

from __future__ import annotations

import math
from functools import lru_cache

import casadi as ca
import numpy as np

from ..errors import InputError
from ..solvers.codegen import DEFAULT_FLAGS
from ..solvers.fastcall import FastFunction
from ..vehicle import model as M
from ..vehicle.parameters import Params

WH_PER_J = 1.0 / 3600.0
# The energy price's integral gain [(tracking cost / Wh) per Wh of plan above eps, per step] and
# its cap (about 8x the heaviest weight of the weighted-sum front on relocate_2m, ~1200 / Wh).
PRICE_GAIN_PER_WH2 = 1e4
PRICE_MAX_PER_WH = 1e4


def budget_eps_wh(budget_wh: float, used_wh: float, committed_wh: float, t_plan_s: float,
                  end_s: float, horizon_s: float, hover_power_w: float) -> float:  # fmt: skip
    """eps of the horizon's energy row [Wh] (module docstring): the budget left after the energy
    used and committed (the command in the delay line), minus the hover reserve
    ``P_hover (T_end - t_p - H)`` (negative past the end of the flight)."""
    reserve_wh = hover_power_w * (end_s - t_plan_s - horizon_s) * WH_PER_J
    return budget_wh - used_wh - committed_wh - reserve_wh


def next_price(price_per_wh: float, excess_wh: float) -> float:
    """The energy price after a step whose plan used ``excess_wh`` more than eps over its horizon
    (negative: less): dual ascent ``pi <- clip(pi + k (E_plan - eps), 0, pi_max)``."""
    return min(max(price_per_wh + PRICE_GAIN_PER_WH2 * excess_wh, 0.0), PRICE_MAX_PER_WH)


@lru_cache(maxsize=2)
def _power_function() -> FastFunction:
    """(x (16), u, p) -> pack power V I [W] at the terminals, compiled once."""
    x, u, p = ca.SX.sym("x", M.NX), ca.SX.sym("u", M.NU), ca.SX.sym("p", M.NP)
    v, i_a, _, _ = M.operating_point(x, u, p)
    g = ca.Function("budget_pack_power", [x, u, p], [v * i_a], ["x", "u", "p"], ["P"])
    return FastFunction(g, flags=DEFAULT_FLAGS)


class EnergyBudget:
    """The governor's state for one flight: ``budget_wh`` [Wh] over ``end_s`` [s] with the
    vehicle ``params`` (the controller's model). See the module docstring."""

    def __init__(self, budget_wh: float, end_s: float, params: Params):
        ok = not isinstance(budget_wh, bool) and isinstance(budget_wh, int | float)
        if not (ok and math.isfinite(budget_wh) and budget_wh > 0):
            raise InputError(f"--energy-budget-wh: expected a positive energy [Wh], got "
                             f"{budget_wh!r}")  # fmt: skip
        self.budget_wh, self.end_s = float(budget_wh), float(end_s)
        self.pv = M.param_vector(params)
        self.reset()

    def reset(self) -> None:
        self.used_wh = 0.0
        self._last = None  # (t [s], x, u sent, P at (x, u) [W])
        self.slack_max_wh = 0.0
        self.slack_steps = 0
        self.eps_min_wh = math.inf
        self.price = 0.0  # the row's multiplier carried between steps [tracking cost / Wh]

    # the energy used --------------------------------------------------------------------------
    def power_w(self, x: np.ndarray, u: np.ndarray) -> float:
        """The model's pack power V I [W] at state ``x`` (16) under the input ``u``."""
        f = _power_function()
        f.arg["x"][:], f.arg["u"][:], f.arg["p"][:] = x, u, self.pv
        f.call()
        return float(f.res["P"][0])

    def measured(self, t: float, x: np.ndarray) -> None:
        """Integrate E_used up to ``t`` from the last step under the command sent then."""
        x = np.asarray(x, float)
        if self._last is None or x.shape != (M.NX,) or not np.all(np.isfinite(x)):
            return  # no command sent yet, or no usable estimate: wait for the next one
        t0, _, u, p0 = self._last
        p1 = self.power_w(x, u)
        self.used_wh += 0.5 * (p0 + p1) * (t - t0) * WH_PER_J
        self._last = (t, x, u, p1)

    def sent(self, t: float, x: np.ndarray, u: np.ndarray) -> None:
        """The command sent at ``t`` from the measured state ``x``."""
        x, u = np.asarray(x, float), np.asarray(u, float)
        if x.shape == (M.NX,) and np.all(np.isfinite(x)) and np.all(np.isfinite(u)):
            self._last = (t, x, u, self.power_w(x, u))
        elif self._last is not None:  # keep integrating under the command the vehicle flies
            self._last = (t, *self._last[1:])

    # the row ------------------------------------------------------------------------------------
    def eps_wh(self, t_plan: float, x_plan: np.ndarray, horizon_s: float) -> float:
        """eps of the plan starting at ``t_plan`` from ``x_plan`` (:func:`budget_eps_wh`)."""
        x_plan = np.asarray(x_plan, float)
        x_hover = x_plan if x_plan.shape == (M.NX,) else self._padded(x_plan)
        hover_w = self.power_w(x_hover, M.hover_trim(self.pv, x_hover))
        committed = 0.0
        if self._last is not None:
            t0, _, _, p0 = self._last
            committed = p0 * max(t_plan - t0, 0.0) * WH_PER_J
        return budget_eps_wh(self.budget_wh, self.used_wh, committed, t_plan, self.end_s,
                             horizon_s, hover_w)  # fmt: skip

    @staticmethod
    def _padded(x: np.ndarray) -> np.ndarray:
        out = np.zeros(M.NX)
        out[: min(len(x), M.NX)] = x[: M.NX]
        return out

    def row(self, nmpc) -> BudgetRow:
        return BudgetRow(nmpc, self)

    def governed(self, controller) -> BudgetGoverned:
        return BudgetGoverned(controller, self)

    def summary(self, metrics: dict) -> dict:
        """The budget's report: the budget, the energy used (the run's ``energy_used_wh``) and
        the governor's own estimate of it, the largest slack of the row [Wh] and the steps with
        one, the smallest eps set, and whether the budget held (used <= budget)."""
        used = float(metrics["energy_used_wh"])
        return {
            "energy_budget_wh": self.budget_wh,
            "energy_used_wh": used,
            "budget_energy_estimate_wh": self.used_wh,
            "budget_slack_wh_max": self.slack_max_wh,
            "budget_slack_steps": self.slack_steps,
            "budget_eps_min_wh": self.eps_min_wh if math.isfinite(self.eps_min_wh) else None,
            "budget_used_fraction": used / self.budget_wh,
            "budget_held": bool(used <= self.budget_wh),
        }


class _Wrapper:
    """Forwards the public attributes of the wrapped controller (tuning, config, the
    supervisor's record); private ones are not forwarded, so nothing mistakes the wrapper for
    the plain embedded RTI (whose closed loop could run in C, without the governor)."""

    _c_rti = False

    def __init__(self, inner, budget: EnergyBudget):
        self.inner, self.budget = inner, budget
        self.name = getattr(inner, "name", "controller")

    def __getattr__(self, name):
        if name.startswith("_") or name in ("inner", "budget"):
            raise AttributeError(name)
        return getattr(self.inner, name)


class BudgetRow(_Wrapper):
    """The NMPC with its energy row set by the budget before each step; ``info`` gets
    ``budget_eps_wh``, ``budget_plan_energy_wh`` (the plan's energy over its horizon, the OCP's
    own measure) and ``budget_slack_wh`` (the plan's energy above eps)."""

    def __init__(self, nmpc, budget: EnergyBudget):
        if nmpc.cfg.energy_measure != "energy_wh":
            raise InputError("--energy-budget-wh: expected the energy measure (--measure "
                             f"energy), got {nmpc.cfg.energy_measure!r}")  # fmt: skip
        super().__init__(nmpc, budget)

    def reset(self, x0, t0: float = 0.0) -> None:
        self.inner.reset(x0, t0)

    def step(self, t: float, x: np.ndarray, reference):
        nmpc = self.inner
        b, cfg = self.budget, nmpc.cfg
        eps = b.eps_wh(t, x, cfg.horizon_s)
        # J = (J_track + price J_energy) / track_scale: the price in tracking cost per Wh
        w_energy = b.price * cfg.energy_scale / cfg.track_scale
        nmpc.update_tuning(energy_eps=eps, w_track=1.0, w_energy=w_energy)
        b.eps_min_wh = min(b.eps_min_wh, eps)
        u, info = nmpc.step(t, x, reference)
        info.update(budget_eps_wh=eps, budget_price_per_wh=b.price)
        if info.get("ok") and info.get("predicted_u") is not None:
            _, plan_wh = nmpc.plan_cost_terms(info, reference)
            slack = max(0.0, plan_wh - eps)
            info.update(budget_plan_energy_wh=plan_wh, budget_slack_wh=slack)
            b.slack_max_wh = max(b.slack_max_wh, slack)
            b.slack_steps += int(slack > 0.0)
            b.price = next_price(b.price, plan_wh - eps)
        return u, info


class BudgetGoverned(_Wrapper):
    """The controller (supervised or not) whose measurements and commands feed the budget's
    E_used; ``info["budget_used_wh"]`` is E_used at the step."""

    def reset(self, x0, t0: float = 0.0) -> None:
        self.budget.reset()
        self.inner.reset(x0, t0)

    def step(self, t: float, x: np.ndarray, reference):
        self.budget.measured(t, x)
        u, info = self.inner.step(t, x, reference)
        self.budget.sent(t, x, u)
        info = dict(info or {})
        info["budget_used_wh"] = self.budget.used_wh
        return u, info
