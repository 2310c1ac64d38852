/* energympc_controller.h - the supervised controller of one control period in C99 (issue 20,
 * report 5.2, 6): the NMPC when it is healthy, the cascaded PID when it is not, composed as
 * energympc/supervisor/supervisor.py (Supervisor.step) composes them, from the C parts:
 * ems_nmpc (rti.c), ems_modes and the checks (ems_supervisor.c), ems_shaper (ems_shaping.c),
 * ems_pid (ems_pid.c), ems_delay and ems_estimate (ems_delay.c), ems_battery (ems_battery.c)
 * and the period's two CasADi-generated kernels (energympc_kernels_dims.h: the jump check and
 * the delay prediction before the NMPC step, the plan's envelope and pack voltages after it).
 *
 * One call a period, ems_controller_step(c, t, x_meas, u, info), in Supervisor.step's order:
 *   1. the estimate: finite, and consistent with the model's prediction from the last one (a
 *      jump is a fault; a non-finite one is replaced by dead reckoning), and the state the
 *      command will meet, x_hat(t + d) under the commands in flight (the pre kernel);
 *   2. the reference: the caller's (the hook below) clamped above the ground, or the
 *      hold-and-land once one started; shifted by the offset integrator for the NMPC;
 *   3. the NMPC step on x_hat at t + d; its plan's envelope and pack voltages (the post
 *      kernel), the battery decision (ems_battery_check: a landing starts now?), the primary
 *      check (deadline on the cost model below, solver status, command, plan);
 *   4. the mode machine and the PID's bumpless hand-over;
 *   5. the command of the mode: the NMPC's, the PID's held to the NMPC's battery limits, or
 *      idle on the ground; blended after a switch; finite (else the last one sent, else the
 *      hover trim) and within the bounds;
 *   6. its release time (the cost model; a late NMPC command goes out at the deadline) into
 *      the delay line, the offset integrator, the estimate kept for the next check, the plan
 *      kept for the next consistency check.
 *
 * The reference is the caller's: reference(user, n, times_s, rows) writes the rows
 * [v (3), omega (3), p (3), q (4)] (energympc.control.reference.Reference.states) at the n
 * times, sampled where the controller needs them: the time now, the NMPC's horizon from the
 * delay-compensated time t + d, the PID's t + d +- 20 ms (at most EMS_CTRL_NREF rows a call).
 *
 * The deadline clock is the cost model of energympc.supervisor.config.SupervisorConfig
 * (modelled_primary_ms): the NMPC's step costs base + per_sqp iterations + per_qp QP
 * iterations [ms], the supervisor's own work compute_supervisor_ms, the PID's step
 * compute_fallback_ms; time comes in as the argument t [s] (no clock is read).
 *
 * No allocation after ems_controller_init (one caller-owned workspace of
 * ems_controller_workspace_size() bytes), no system call. Worst-case work of one period, in
 * units of its parts:
 *   - one NMPC step (energympc_nmpc.h: with ems_set_realtime_cold one linearisation and one
 *     QP; the first period adds the pre-flight solve, the cold-start SQP, when preflight_init);
 *   - one pre and one post kernel call (energympc_kernels_dims.h: fixed work, no loop on data);
 *   - at most two ems_delay_propagate of the supervisor's compensator (the jump check's
 *     prediction when the pre kernel could not make it, and x_hat(t + d) when it could not:
 *     a period each, 1-2 sub-steps a piece of constant input; for a non-finite estimate the
 *     dead reckoning from the last finite one instead, a sub-step per delay_max_step_s of the
 *     dropout) and at most two of the PID's (its step and a hand-over, t..t + d each); each
 *     refuses more than EMS_DELAY_MAX_SUBSTEPS model steps;
 *   - at most one PID step and one hand-over (energympc_pid.h), one ems_battery_within_limits,
 *     one ems_plan_consistent on two plans of EMS_CTRL_NODES nodes, one landing start;
 *   - the reference hook at most five times: 1 row (now), EMS_CTRL_NREF rows (the NMPC's
 *     horizon), 3 rows (the PID's step), 3 rows (the hand-over), 1 row (the integrator, only
 *     when the row of now was not kept), each row clamped or sampled from the landing (PCHIP)
 *     and shifted: O(rows).
 * Every number is computed as the Python supervisor computes it, in its order: built without
 * FMA contraction, a flight is the Python Supervisor's to the last bit (tests/test_controller_c.py).
 */
#ifndef ENERGYMPC_CONTROLLER_H
#define ENERGYMPC_CONTROLLER_H

#include <stddef.h>

#include "energympc_battery.h"
#include "energympc_delay.h"
#include "energympc_kernels_dims.h"
#include "energympc_nmpc.h"
#include "energympc_pid.h"
#include "energympc_shaping.h"
#include "energympc_supervisor.h"

#define EMS_CTRL_NX EMS_DELAY_NX                       /* the plant's state */
#define EMS_CTRL_NU EMS_DELAY_NU                       /* commands */
#define EMS_CTRL_NODES (EMS_N + 1)                     /* nodes of a plan */
#define EMS_CTRL_NREF (EMS_P_XREF_LEN / EMS_SHAPE_NREF) /* reference rows of the NMPC */

/* The caller's reference: rows (n x EMS_SHAPE_NREF, row-major) at the n times_s [s]. */
typedef void (*ems_reference_fn)(void *user, int n, const double *times_s, double *rows);

typedef struct {
  /* SupervisorConfig (energympc/supervisor/config.py) */
  double period_s;      /* control period T [s] */
  double deadline_ms;   /* deadline_fraction T [ms] */
  double compute_base_ms, compute_per_sqp_iteration_ms, compute_per_qp_iteration_ms;
  double compute_supervisor_ms, compute_fallback_ms; /* the cost model [ms] */
  int rearm_after;      /* healthy, consistent shadow solves before re-arming */
  double blend_s;       /* blend after a switch [s] */
  int delay_compensation, preflight_init;
  double delay_s;       /* input delay d [s] */
  double delay_max_step_s; /* longest RK4 sub-step of the prediction and the jump check [s] */
  double jump_position_m, jump_velocity_mps, jump_attitude_deg;
  double plan_consistency_m, plan_max_tilt_deg, bound_tol;
  double integral_gain_per_s, integral_zone_m, integral_max_m, min_altitude_m;
  double land_hold_s, land_descent_mps, flare_m, touchdown_m;
  /* the battery check (ems_battery_init's arguments) and the hover effective throttle */
  int cells;
  double capacity_ah, i_hover_a, v_cutoff_cell_v, v_margin_cell_v;
  int has_v_min, has_reserve;
  double v_min_cell_v, reserve_pct, d_eff_hover;
  /* the vehicle: model parameters, input bounds, hover trim (within them), highest NED z */
  double p[EMS_DELAY_NP];
  double lo[EMS_CTRL_NU], hi[EMS_CTRL_NU], u_trim[EMS_CTRL_NU];
  double z_max_m;
  /* the NMPC (energympc.solvers.embedded.RTISolver.configure, in its order) */
  double nmpc_params[EMS_NP]; /* runtime parameters (its reference is set every step) */
  double nmpc_lo[EMS_CTRL_NU], nmpc_hi[EMS_CTRL_NU], nmpc_u_init[EMS_CTRL_NU];
  double nmpc_z_max_m, nmpc_energy_eps, nmpc_soc_reserve_pct;
  int cold_iterations, qp_max_iter, realtime_cold;
  double sqp_tol, qp_tol, qp_reg, cold_settle_m, max_plan_age_s;
  double nmpc_v_min_cell_v, nmpc_i_max_a, battery_l1, battery_l2;
  double ref_times_s[EMS_CTRL_NREF];  /* the reference's times from the NMPC's time [s] */
  double node_times_s[EMS_CTRL_NODES]; /* the plan's node times from the NMPC's time [s] */
  /* the PID (ems_pid_init's arguments; its own delay line of 0.01 s sub-steps) */
  double pid_gains[EMS_PID_NGAINS];
  double pid_delay_s, pid_period_s, pid_max_step_s;
  int pid_predict_delay;
  /* the reference */
  ems_reference_fn reference;
  void *user;
} ems_controller_config;

/* what a period did (besides the command) */
typedef struct {
  int mode;            /* EMS_MODE_* after the period */
  int n_entered;       /* modes entered this period, in order */
  int entered[2];
  int estimate_faults; /* EMS_EST_NONFINITE, EMS_EST_JUMP */
  int primary_ran;     /* the NMPC stepped (a finite estimate) */
  int primary_faults;  /* EMS_FAULT_* bits of its check */
  int nmpc_status;     /* EMS_* of its step */
  ems_info nmpc;       /* its info */
  double t_hat;        /* the time it solved for [s] (its plan's nodes: + node_times_s) */
  int plan;            /* it planned (info.fly): ems_nmpc_plan holds the plan */
  double nmpc_ms;      /* its time on the deadline clock (+ injected) [ms] */
  double injected_ms;  /* latency injected into it [ms] */
  double step_ms;      /* the period on the deadline clock [ms] */
  double latency_s;    /* release time of the command after t [s] */
  int deadline_miss;
  int fallback_ran;    /* the PID flew this period */
  int pid_saturated;
  double pid_thrust_n, pid_tilt_cmd_deg;
  int held_last_command; /* the mode's command was not finite */
  int landing_limit;   /* EMS_BATT_* that started hold-and-land now (0: none) */
  double soc_predicted_pct, v_cell_predicted_v; /* its note's numbers */
  int clamp_note;      /* the reference's clamp started to bite now */
  int injected_failure; /* the NMPC's step was failed by ems_controller_inject_failure */
  double z_ref_m;      /* the reference's NED z then [m] */
  double offset_m[3];  /* the integrator's reference shift [m] */
} ems_controller_info;

typedef struct ems_controller ems_controller;

/* memory: one workspace (8-byte aligned); NULL when too small, misaligned, or a setting is
 * refused (the NMPC's setters, no reference hook) */
size_t ems_controller_workspace_size(void);
ems_controller *ems_controller_init(void *buffer, size_t size, const ems_controller_config *cfg);

/* A new run from the estimate x0 at t0 (NULL: none): everything forgotten, the NMPC's tuning
 * restored, the commands in flight the hover trim. */
void ems_controller_reset(ems_controller *c, double t0, const double *x0);

/* One control period at t [s] from the state estimate x_meas (EMS_CTRL_NX; NaN allowed): the
 * command into u (EMS_CTRL_NU, finite, within the bounds), what happened into info. Returns
 * the mode flown (EMS_MODE_*). */
int ems_controller_step(ems_controller *c, double t, const double *x_meas, double *u,
                        ems_controller_info *info);

/* Fault injection (energympc.simulation.faults.LatencySpikes): the next NMPC step is reported
 * extra_ms later than it was. */
void ems_controller_inject_latency(ems_controller *c, double extra_ms);

/* Fault injection (energympc.simulation.faults.FailingSolver): this period's NMPC step, when
 * it runs, is discarded: reported failed, its command NaN (its plan is checked as it is). */
void ems_controller_inject_failure(ems_controller *c);

/* The NMPC's loaded-cell-voltage limit [V] from its next step on (its QP rows, and the cap of
 * the fallback's throttle from then; energympc.simulation.battery_estimate.VoltageMargin: the
 * battery estimate's margin); a reset restores the configured one. */
void ems_controller_set_v_min_cell_v(ems_controller *c, double v_min_cell_v);

/* The NMPC inside (its plan: ems_plan), and the deadline misses of the run. */
const ems_nmpc *ems_controller_nmpc(const ems_controller *c);
int ems_controller_deadline_misses(const ems_controller *c);

#endif
