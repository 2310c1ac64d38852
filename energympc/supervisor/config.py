"""The supervisor's thresholds (:class:`SupervisorConfig`), its modes, and the record of a mode
period or of an unexpected exception (:class:`Event`)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

NMPC, FALLBACK, LANDED = "nmpc", "fallback", "landed"
# "cpu": process CPU time. Not time.thread_time: on this class of VM its clock read is a
# ~0.1 ms system call (14 ms under load), which would dominate a 0.5 ms control step; the
# controller runs in one thread, so the process clock measures the same computation.
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
# What a step's computation time [ms] can come from: "model" (default: its own work, priced by
# SupervisorConfig's compute_* constants, so a simulated flight does not depend on the host)
# or the host's clocks above (the flight then depends on the host's timing).
CLOCK_CHOICES = ("model", *CLOCKS)
# Default margin of the supervisor's voltage trigger over the pack's cut-off [V per cell]: a 20 %
# error of the model's R0 (6.25 mOhm per cell, fitted on a 25 % SOC grid) at a 40 A peak moves the
# loaded cell voltage by 0.05 V; the plan is the nominal model's, so the trigger keeps that much
# in hand. (The landing itself draws the hover current, ~18 A: below the plan's peaks.)
V_MARGIN_CELL_V = 0.05
# The NMPC's voltage limit sits this much above the trigger [V per cell]: the limit holds at
# the plan's nodes to rounding, and the trigger compares the same plan with "<".
NMPC_HEADROOM_V = 0.005
# keys of the primary controller's step info the supervisor passes through unchanged
PRIMARY_KEYS = ("throttle_cap", "battery_slack_v", "battery_slack_a", "v_cell_plan_min",
                "voltage_margin_v")  # fmt: skip


@dataclass
class SupervisorConfig:
    """Thresholds of the supervisor (SI units; ``*_deg`` in degrees): deadline (a fraction of
    the control period [s]), re-arm count, blend time [s], estimate-jump limits [m, m/s, deg],
    integrator gain [1/s] and zone [m], minimum altitude [m], battery reserve [%], landing.

    Example::

        cfg = SupervisorConfig(battery_reserve_pct=30.0)  # clock "model": reproducible
        fixed = SupervisorConfig(compute_base_ms=5.0, compute_per_sqp_iteration_ms=0.0,
                                 compute_per_qp_iteration_ms=0.0)  # a fixed 5 ms latency
        ctrl = build_supervised(params, constraints, build_nmpc(params, constraints), config=cfg)
    """

    control_period_s: float = 0.02
    # What a step's computation time (the deadline check and the command's release time) comes
    # from: "model" (default: the cost model below, from the step's own work: identical runs
    # fly identically on any host), "wall" (time.perf_counter, what a dedicated flight computer
    # sees) or "cpu" (the process's CPU time: the computation without the preemption of other
    # processes). With "wall" or "cpu" a simulated flight depends on the host's timing.
    clock: str = "model"
    # The cost model, t_ms = base + per_sqp_iteration * iterations + per_qp_iteration *
    # qp_iterations (+ injected latency) for the primary's step (the embedded NMPC's info;
    # an info without the counts is priced as one RTI iteration with one QP iteration),
    # plus supervisor_ms for the supervisor's own work and fallback_ms when the PID runs.
    # A fixed latency is the model with both per-iteration terms 0. Fitted to the process CPU
    # time on the development machine (2-core AMD EPYC VM, load ~1-2; benchmarks/
    # bench_compute_model.py): 2000 supervised RTI steps of four manoeuvres (always 1 SQP
    # iteration, 1-5 QP iterations: median 0.85 ms, slope 0.13 ms a QP iteration) and 160 cold
    # starts (median 29.5 SQP and 40 QP iterations in 22.3 ms) give 0.60 ms an SQP iteration
    # (a linearisation, its condensing and line search) and 0.13 ms fixed (Python and ctypes);
    # the supervisor's own work took 0.11 ms, a PID step 0.75 ms.
    compute_base_ms: float = 0.13
    compute_per_sqp_iteration_ms: float = 0.60
    compute_per_qp_iteration_ms: float = 0.13
    compute_supervisor_ms: float = 0.11
    compute_fallback_ms: float = 0.75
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

    def modelled_primary_ms(self, info: dict) -> float:
        """Modelled computation time [ms] of the primary's step with ``info``: base + per SQP
        iteration x ``iterations`` + per QP iteration x ``qp_iterations`` (the injected latency
        is added by the caller). A count that is absent or not finite counts as 1 (one RTI
        iteration, one active-set pass): a failed step still did its work."""
        return (self.compute_base_ms
                + self.compute_per_sqp_iteration_ms * _count(info.get("iterations"))
                + self.compute_per_qp_iteration_ms * _count(info.get("qp_iterations")))  # fmt: skip


def fault_scheduled(k: int, t: float, every, t_start_s, t_end_s) -> bool:
    """The injected faults' schedule (energympc.simulation.faults, and the C entry point's
    injection, supervisor.compiled): every ``every``-th call (k counts from 0) and/or t in
    [t_start_s, t_end_s)."""
    hit = every is not None and k % every == every - 1
    if t_start_s is not None:
        hit = hit or (t_start_s <= t < (math.inf if t_end_s is None else t_end_s))
    return hit


def spike_due(k: int, every: int, offset: int) -> bool:
    """LatencySpikes' schedule: call k (from 0) is late when every-th from ``offset`` on."""
    return k >= offset and (k - offset) % every == 0


def _count(v) -> float:
    """An iteration count of a step's info; 1 when absent or not a finite number >= 0."""
    try:
        v = float(v)
    except (TypeError, ValueError):
        return 1.0
    return v if math.isfinite(v) and v >= 0 else 1.0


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
