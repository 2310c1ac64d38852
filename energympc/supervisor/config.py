"""The supervisor's thresholds (:class:`SupervisorConfig`), its modes, and the record of a mode
period or of an unexpected exception (:class:`Event`)."""

from __future__ import annotations

import time
from dataclasses import dataclass

NMPC, FALLBACK, LANDED = "nmpc", "fallback", "landed"
# "cpu": process CPU time. Not time.thread_time: on this class of VM its clock read is a
# ~0.1 ms system call (14 ms under load), which would dominate a 0.5 ms control step; the
# controller runs in one thread, so the process clock measures the same computation.
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
# Default margin of the supervisor's voltage trigger over the pack's cut-off [V per cell]: a 20 %
# error of the model's R0 (6.25 mOhm per cell, fitted on a 25 % SOC grid) at a 40 A peak moves the
# loaded cell voltage by 0.05 V; the plan is the nominal model's, so the trigger keeps that much
# in hand. (The landing itself draws the hover current, ~18 A: below the plan's peaks.)
V_MARGIN_CELL_V = 0.05
# The NMPC's voltage limit sits this much above the trigger [V per cell]: the limit holds at
# the plan's nodes to rounding, and the trigger compares the same plan with "<".
NMPC_HEADROOM_V = 0.005
# keys of the primary controller's step info the supervisor passes through unchanged
PRIMARY_KEYS = ("throttle_cap", "battery_slack_v", "battery_slack_a")


@dataclass
class SupervisorConfig:
    """Thresholds of the supervisor (SI units; ``*_deg`` in degrees): deadline (a fraction of
    the control period [s]), re-arm count, blend time [s], estimate-jump limits [m, m/s, deg],
    integrator gain [1/s] and zone [m], minimum altitude [m], battery reserve [%], landing.

    Example::

        cfg = SupervisorConfig(clock="cpu", battery_reserve_pct=30.0)
        ctrl = build_supervised(params, constraints, build_nmpc(params, constraints), config=cfg)
    """

    control_period_s: float = 0.02
    # What a solve's duration is measured with: "wall" (time.perf_counter, what a dedicated
    # flight computer sees) or "cpu" (this thread's CPU time: the controller's own computation,
    # unaffected by other processes sharing the machine; used by the Monte Carlo study).
    clock: str = "wall"
    deadline_fraction: float = 0.8  # the NMPC's command must be ready 0.8 T after the sample
    rearm_after: int = 10  # consecutive healthy, consistent shadow solves before re-arming
    blend_s: float = 0.04  # bumpless blend from the last command after a switch
    delay_compensation: bool = True
    # Solve once, untimed, before the first control period: the NMPC is initialised (converged
    # on the initial state) before the flight starts, as it would be on the ground before
    # arming; without it the cold first solve (tens of SQP iterations) misses the deadline.
    preflight_init: bool = True
    delay_s: float | None = None  # default: the identified input delay of the parameters
    # Longest RK4 sub-step of the delay prediction and the jump check [s]. Their pieces of
    # constant input are cut at every command switch and at the next period (8-12 ms each);
    # one step a piece is within 4e-9 m/s and 3e-10 m of 1 ms steps on random flying states.
    delay_max_step_s: float = 0.02
    # one-period consistency of the estimate with the model (a jump = broken estimate)
    jump_position_m: float = 0.05
    jump_velocity_mps: float = 1.0
    jump_attitude_deg: float = 8.0
    # re-arm: successive shadow plans agree this well where they overlap
    plan_consistency_m: float = 0.15
    plan_max_tilt_deg: float = 80.0
    bound_tol: float = 1e-6
    # Offset-free action: a slow integrator of the position error shifts the reference the NMPC
    # tracks (wind and mass errors otherwise leave a steady offset: the NMPC's model has
    # neither). Runs only while the NMPC flies a set point near it (no windup in transients).
    integral_gain_per_s: float = 1.0
    integral_zone_m: float = 0.4
    integral_max_m: float = 0.5
    # reference safety
    min_altitude_m: float = 0.2  # below-ground references are clamped to z <= -min_altitude
    battery_reserve_pct: float | None = None
    # Loaded cell voltage [V] below which the vehicle holds and lands (None: the pack's
    # battery.v_min_cell_v + V_MARGIN_CELL_V; -inf disables the check).
    v_min_cell_v: float | None = None
    land_hold_s: float = 1.0
    land_descent_mps: float = 0.3
    flare_m: float = 0.15
    touchdown_m: float = 0.03  # landed when this close to the ground after the descent

    @property
    def deadline_ms(self) -> float:
        return self.deadline_fraction * self.control_period_s * 1e3


@dataclass
class Event:
    """A period in fallback (or another mode) with its cause; or (mode ``"exception"``) an
    unexpected exception raised by a controller step, with its traceback (``detail``), first
    time and number of occurrences."""

    t_s: float
    reason: str
    mode: str = FALLBACK
    end_s: float | None = None
    detail: str | None = None
    count: int = 1

    def as_dict(self, t_now: float | None = None) -> dict:
        end = self.end_s if self.end_s is not None else t_now
        d = {
            "t_s": round(self.t_s, 6),
            "reason": self.reason,
            "mode": self.mode,
            "duration_s": None if end is None else round(end - self.t_s, 6),
            "ended": self.end_s is not None,
        }
        if self.detail is not None:
            d.update(traceback=self.detail, count=self.count)
        return d
