"""Supervisor: runs the NMPC when it is healthy and the cascaded PID when it is not (report 5.2, 6).

The report stopped short of flight because nothing decided "whether the MPC is deactivated for a
reason, for how long, and how to reactivate it". Every control period the supervisor

1. checks the state estimate (finite; consistent with the model's one-period prediction from the
   previous estimate under the inputs actually sent: a jump means a broken estimate),
2. makes the reference safe (below-ground set points clamped to ``min_altitude_m``, flagged;
   hold-and-land once the predicted SOC would cross the battery reserve, or the predicted loaded
   cell voltage the cut-off ``v_min_cell_v``: the model's voltage at every node of the NMPC's plan
   and at the present measurement under the last command; the note names the limit),
3. solves the NMPC from the delay-compensated state (:mod:`energympc.control.delay`), measures
   the solve (wall time + any injected latency) against the deadline, and checks status, finiteness,
   input bounds and the plan (finite, above ground),
4. on any fault switches *in the same period* to the PID (bumpless: ``handover(u_prev, x)`` on the
   PID plus a short blend from the last command sent); the late or bad NMPC command is never
   released. In fallback the NMPC keeps solving in shadow; after ``rearm_after`` consecutive
   healthy solves whose plans agree with each other it is re-armed (blended back in),
5. sends a command that is always finite and within bounds, and reports in ``info["latency_s"]``
   when it was released (the simulator then applies it that much later, plus the input delay).

Every mode switch is an event (start time, reason, duration).

The parts, each testable without a solver: :mod:`.config` (thresholds, events),
:mod:`.checks` (1, 3 and the battery predictions of 2), :mod:`.shaping` (the reference of 2 and
the offset-free integrator), :mod:`.modes` (the mode state machine of 4) and
:mod:`.supervisor` (the :class:`Supervisor` composing them).

In C (issue 20, Build 1; the code the exported C project builds): the mode machine, the
primary's and the plans' checks (``ems_supervisor.c``, :mod:`energympc.solvers.supervisor_c`),
the PID fallback (``ems_pid.c``, :mod:`energympc.solvers.pid_c`), the reference shaping's
decisions and the landing reference's interpolation (``ems_shaping.c``,
:mod:`energympc.solvers.shaping_c`), the delay compensation and the estimate check
(``ems_delay.c``, :mod:`energympc.solvers.delay_c`), the battery check's decisions and the
fallback's throttle cap (``ems_battery.c``, :mod:`energympc.solvers.battery_c`; the voltages it
compares are compiled CasADi calls); the classes here call them and keep the records (events,
fault names) and the reference objects. The composition of a period is in C too
(``ems_controller.c``: ``ems_controller_step``, with the period's two kernels as generated C,
:mod:`.kernels_c`, :mod:`.controller_c`): :class:`.compiled.CompiledSupervisor` flies it, and
:class:`Supervisor` flies its runs through it whenever its primary is the embedded RTI NMPC
and its fallback the cascaded PID on the "model" clock (bit for bit the flight of its own
composition, which flies any other primary, clock or fault wrapper).
"""

from .config import CLOCKS, FALLBACK, LANDED, NMPC, V_MARGIN_CELL_V, Event, SupervisorConfig
from .supervisor import Supervisor

__all__ = [
    "CLOCKS",
    "FALLBACK",
    "LANDED",
    "NMPC",
    "V_MARGIN_CELL_V",
    "Event",
    "Supervisor",
    "SupervisorConfig",
]
