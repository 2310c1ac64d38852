/* energympc_supervisor.h - the supervisor's decision logic in C99 (report 5.2, 6): the mode
 * state machine of energympc/supervisor/modes.py, and the primary and plan checks of
 * energympc/supervisor/checks.py (PrimaryCheck, PlanCheck).
 *
 *     nmpc --(any fault this period)--> fallback --(rearm_after healthy, consistent
 *      ^                                   |        shadow solves in a row)--> nmpc
 *      +-----------------------------------+
 *     nmpc | fallback --(landing ran to its end, on the ground)--> landed   (final)
 *
 * A fault in fallback restarts the re-arm count (hysteresis: one good solve does not re-arm).
 * Every switch records the command blended from over blend_s (unless the fallback takes over
 * bumplessly by itself: a PID with a hand-over).
 *
 * No allocation, no system call, no library call. Fixed worst case per call: ems_modes_update
 * makes at most two switches (a re-arm or a fallback, then a touchdown), each a copy of
 * EMS_SUP_NU doubles; ems_modes_blend is EMS_SUP_NU multiply-adds; ems_check_primary a
 * fixed handful of comparisons; ems_plan_consistent interpolates EMS_PLAN_SAMPLES times on
 * each of the two plans (a binary search over their n and m nodes: O(log n + log m) each).
 */
#ifndef ENERGYMPC_SUPERVISOR_H
#define ENERGYMPC_SUPERVISOR_H

#define EMS_SUP_NU 4 /* commands: dR, dP, dF, dFdiff */

/* modes (energympc.supervisor.config NMPC, FALLBACK, LANDED) */
#define EMS_MODE_NMPC 0
#define EMS_MODE_FALLBACK 1
#define EMS_MODE_LANDED 2

typedef struct {
  /* configuration (ems_modes_init) */
  int rearm_after;       /* consecutive healthy, consistent shadow solves before re-arming */
  double blend_s;        /* blend from the last command after a switch [s] */
  double period_s;       /* control period [s] */
  int bumpless_fallback; /* the fallback initialises itself from the last command */
  /* state */
  int mode;              /* EMS_MODE_* */
  int healthy;           /* healthy, consistent shadow solves in a row (in fallback) */
  double t_switch;       /* time of the last switch [s] (-inf before any) */
  int blending;          /* u_switch holds a command to blend from */
  double u_switch[EMS_SUP_NU];
} ems_modes;

/* Configure and reset (mode nmpc, no blend). */
void ems_modes_init(ems_modes *m, int rearm_after, double blend_s, double period_s,
                    int bumpless_fallback);
void ems_modes_reset(ems_modes *m);

/* 1 when ems_modes_update reads plan_consistent this period with n_faults faults (in
 * fallback without faults), else 0: the caller need not compute it otherwise. */
int ems_modes_wants_plan(const ems_modes *m, int n_faults);

/* One period's transitions at t [s] from this period's n_faults faults, whether the shadow plan
 * agrees with the previous one (read only when ems_modes_wants_plan; < 0: not known yet),
 * whether the vehicle touched down, and the last command sent u_last. Writes the modes
 * entered, in order, to entered[0..1]; returns how many (0, 1 or 2), or -1 (nothing changed)
 * when it needs plan_consistent and was not given it: call again with it. */
int ems_modes_update(ems_modes *m, double t, int n_faults, int plan_consistent,
                     int touched_down, const double *u_last, int *entered);

/* u_out = a u_switch + (1 - a) u, a falling linearly from 1 at the switch to 0 after blend_s
 * (one period of it already elapsed at the switch): a = 1 - (t - t_switch + T) / (blend_s + T).
 * Returns 1 when it blended (u_out written), 0 when u passes unchanged (u_out not written; the
 * blend ends for good once a <= 0). */
int ems_modes_blend(ems_modes *m, double t, const double *u, double *u_out);

/* ---- the primary's step (checks.PrimaryCheck) ---------------------------------------- */
/* faults, as bits of ems_check_primary's result, in the order the supervisor lists them */
#define EMS_FAULT_DEADLINE_MISS 1
#define EMS_FAULT_SOLVER 2              /* the step reported a failure */
#define EMS_FAULT_NONFINITE_COMMAND 4   /* or not one command */
#define EMS_FAULT_BOUND_VIOLATION 8     /* outside [lo - bound_tol, hi + bound_tol] */
#define EMS_FAULT_NONFINITE_PLAN 16
#define EMS_FAULT_PLAN_OUT_OF_ENVELOPE 32 /* above z_max_m + 5 cm, or tilted over the limit */

/* what the step's plan is */
#define EMS_PLAN_NONE 0      /* no plan */
#define EMS_PLAN_NONFINITE 1 /* a plan with a non-finite entry */
#define EMS_PLAN_EMPTY 2     /* a finite plan without nodes (no envelope to check) */
#define EMS_PLAN_FINITE 3    /* a finite plan: its highest NED z and largest tilt are given */

typedef struct {
  double deadline_ms;       /* the command must be ready this long after the sample [ms] */
  double lo_tol[EMS_SUP_NU]; /* input bounds widened by bound_tol */
  double hi_tol[EMS_SUP_NU];
  double z_max_m;           /* highest allowed NED z of a plan [m] (+ 5 cm) */
  double plan_max_tilt_deg; /* largest allowed tilt of a plan [deg] */
} ems_primary_check;

/* The faults of one step of the primary: computed in elapsed_ms [ms], solver_ok whether it
 * reported success, u its command (NULL: not one command of EMS_SUP_NU entries), plan one of
 * EMS_PLAN_*, and for EMS_PLAN_FINITE the plan's highest NED z [m] and largest tilt [rad]. */
int ems_check_primary(const ems_primary_check *c, double elapsed_ms, int solver_ok,
                      const double *u, int plan, double z_max_m, double tilt_max_rad);

/* ---- successive plans (checks.PlanCheck) ---------------------------------------------- */
#define EMS_PLAN_SAMPLES 10 /* times compared, evenly over the overlap */

/* 1 when the positions of the plan (t_new, p_new: n nodes, times increasing, positions [m]
 * row by row, 3 a node) and the previous plan (t_prev, p_prev: m nodes) agree within tol_m [m]
 * at EMS_PLAN_SAMPLES times spread evenly over their overlap (each interpolated linearly
 * between its nodes, as numpy.interp); 0 when they do not or do not overlap. */
int ems_plan_consistent(const double *t_new, const double *p_new, int n, const double *t_prev,
                        const double *p_prev, int m, double tol_m);

#endif
