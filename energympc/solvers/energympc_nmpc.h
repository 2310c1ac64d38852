/* energympc_nmpc.h - the embedded NMPC of energympc: real-time iteration (RTI) Gauss-Newton SQP
 * on the multiple-shooting OCP of energympc/ocp.py (report eq. 14-19), in C99.
 *
 * Sizes and the layout of the runtime parameter vector come from "energympc_dims.h", generated
 * by energympc for one OCP structure (number of nodes, RK4 substeps, model): EMS_N nodes,
 * EMS_NX states, EMS_NU inputs, EMS_NW = (N+1) NX + N NU decision variables
 * w = [x_0, u_0, x_1, u_1, ..., x_N], EMS_NP runtime parameters.
 *
 * Runtime parameter vector P (ParamLayout of energympc/ocp.py; offsets EMS_P_<NAME>, lengths
 * EMS_P_<NAME>_LEN in energympc_dims.h):
 *   H (1)            interval length h = horizon / N [s]
 *   XREF ((N+1)*13)  reference [v (3), omega (3), p (3), q (4)] per node, node after node
 *   Q (13), R (NU)   tracking weights; MAYER (1) terminal factor; U_S (NU) input offset
 *   P (EMS_NMODEL)   model parameters (energympc.vehicle.model.PARAM_NAMES order)
 *   WIND (3)         mean wind velocity [m/s, NED] of the model
 *   W_TRACK, W_ENERGY (1 each), MEASURE (3, one-hot: SOC %, mAh, Wh), TRACK_SCALE,
 *   ENERGY_SCALE (1 each): J = w_track J_track / track_scale + w_energy J_energy / energy_scale
 *   RHO (1)          exact L1 penalty of the soft constraints; REG (1) QP Levenberg term
 *
 * Use (no allocation after ems_create / ems_init; one workspace of ems_workspace_size() bytes):
 *   ems_nmpc *m = ems_create();          (or ems_init(buffer, ems_workspace_size()))
 *   ems_set_params(m, P);                 all runtime parameters at once, or the setters below
 *   ems_set_input_bounds(m, lo, hi); ems_set_limits(m, z_max, eps, reserve);
 *   ems_set_initial_input(m, u_hover);    input of the cold-start guess (and of the fallback)
 *   ems_set_clock(m, ems_clock_monotonic_ms);   optional: timings in the info (ems_platform.c)
 *   every control period at time t:
 *     ems_set_reference(m, xref);  ems_prepare(m, t);     (preparation: before x is known)
 *     ems_set_state(m, x);         ems_feedback(m);       (feedback: x -> u0, one QP)
 *     ems_get_u0(m, u);                                   (or ems_step = all of it)
 *
 * Warm start: the previous plan shifted to the new time by the elapsed time (states linearly
 * interpolated between nodes, quaternion renormalised; inputs held), the input active set and
 * the rows' multipliers (emsqp_shift_duals) shifted by round(elapsed / h) nodes; a plan older
 * than the maximum age (ems_set_max_plan_age) is not shifted: the step is cold. Cold start (no
 * plan, after ems_create or ems_reset, or a plan too old): guess = measured state held,
 * initial input on every interval; Gauss-Newton SQP with a backtracking line search on the L1
 * merit function, at most cold_iterations iterations (ems_set_options); EMS_MAX_ITER if it
 * stops there, and the last iterate (finite) is then stored as the plan, its first input
 * returned and info.fly = 1 when every QP of it converged; the same after a failed line search
 * (EMS_LINE_SEARCH: the last accepted iterate). A failed QP is never flown. In flight, with
 * ems_set_realtime_cold, a cold start is one Gauss-Newton step a period instead (see there).
 *
 * On any other status than EMS_OK (and EMS_MAX_ITER or EMS_LINE_SEARCH of a cold start) the
 * plan is not updated: ems_get_u0 returns the previous plan's input for the current time (the
 * initial input if there is none or it is older than the maximum plan age), clipped to the
 * input bounds, and info.fly = 0. Status codes reach the caller unchanged. */
#ifndef ENERGYMPC_NMPC_H
#define ENERGYMPC_NMPC_H

#include <stddef.h>

#include "energympc_dims.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Work per control period (fixed worst case): with ems_set_realtime_cold(m, 1, .) every step
 * in flight, warm or cold, is one linearisation and one QP; the first step after ems_create /
 * ems_reset (before the flight), and any cold start without it, runs at most cold_iterations
 * SQP iterations, each at most 17 linearisations (16 line-search halvings). Every QP at most max_iter input active-set
 * iterations (ems_set_qp_options), each one Riccati factorisation O(N (NX+NU)^3) and at most
 * 4 EMS_NA_MAX dual iterations (each a vector pass O(N NX^2) and a Cholesky of at most
 * EMS_NA_MAX rows). No allocation after ems_init / ems_create; no system call (time through
 * ems_set_clock). */

/* status codes (every function that can fail returns one) */
#define EMS_OK 0            /* converged QP, finite plan */
#define EMS_MAX_ITER 1      /* the cold-start SQP reached its iteration cap (every QP converged) */
#define EMS_INFEASIBLE 2    /* a hard constraint the free inputs cannot satisfy */
#define EMS_NONFINITE 3     /* NaN/Inf in the state, the linearisation or the step */
#define EMS_FACTORIZATION 4 /* a stage KKT matrix (or the rows' Schur complement) is not PD */
#define EMS_BAD_INPUT 5     /* a setter got a bad argument (nothing changed) */
#define EMS_QP_MAX_ITER 6   /* the QP's active set did not settle within its caps */
#define EMS_LINE_SEARCH 7   /* the cold-start SQP found no step that does not increase the merit */
#define EMS_WARMING 8       /* a real-time cold start whose plan has not settled yet: not flown */

typedef struct ems_nmpc ems_nmpc;

/* What the last step did. fly is the policy: 1 if u0 comes from a plan this step produced (a
 * converged step, or a cold start at its SQP cap or a failed line search with every QP
 * converged: the last accepted iterate); 0 if u0 is the
 * fallback (the last plan's input while it is younger than the maximum plan age, else the
 * initial input): the caller's safety layer takes over. Timings come from the clock hook
 * (ems_set_clock; 0 without one). */
typedef struct {
  int status;        /* EMS_* of the last ems_feedback / ems_step */
  int qp_status;     /* EMS_* of the last QP */
  int cold_start;    /* 1 if the last step started from no plan */
  int iterations;    /* SQP iterations of the last step (1 for a warm RTI step) */
  int qp_iterations; /* the QP's outer (input active-set) iterations, summed over the SQP */
  int plan_valid;    /* 1 if there is a stored plan younger than the maximum age */
  int fly;           /* 1: fly u0 (see above); 0: fall back */
  int qp_dual_iterations; /* the QP's dual active-set iterations, summed */
  int factorizations;     /* Riccati factorisations, summed */
  double prep_ms;    /* preparation: shift + linearisation (+ line searches of a cold start) */
  double feedback_ms;
  double cost;    /* J at the last linearisation point (without the soft-constraint penalty) */
  double energy;  /* energy used over the horizon at that point, in the selected measure */
  double step;    /* max |dw| of the last QP step */
  double t_plan;  /* time of the stored plan [s] */
  double plan_age_s;  /* t - t_plan (INFINITY without a plan) */
  double slack_v;     /* largest slack of the cell-voltage rows of the last QP [V] */
  double slack_i;     /* largest slack of the pack-current rows [A] */
  double slack_e;     /* slack of the energy row (selected measure) */
  double slack_r;     /* slack of the SOC reserve row [%] */
  double v_cell_plan; /* lowest linearised loaded cell voltage of the last QP's plan [V] */
} ems_info;

/* memory */
size_t ems_workspace_size(void);               /* bytes of the single workspace */
ems_nmpc *ems_init(void *buffer, size_t size); /* NULL if too small or misaligned (8 bytes) */
ems_nmpc *ems_create(void);                    /* ems_init on one calloc'ed block */
void ems_free(ems_nmpc *m);                    /* only for ems_create */
void ems_reset(ems_nmpc *m);                   /* forget the plan: the next step is cold */
void ems_discard_plan(ems_nmpc *m); /* in flight: forget the plan, the next step is a cold start
                                       (a real-time one with ems_set_realtime_cold) */

/* setters (EMS_OK or EMS_BAD_INPUT); changing P after ems_prepare undoes the preparation
 * (ems_feedback then returns EMS_BAD_INPUT: prepare again) */
int ems_set_params(ems_nmpc *m, const double *P);                   /* EMS_NP values */
int ems_set_param_block(ems_nmpc *m, int offset, int n, const double *values);
int ems_set_state(ems_nmpc *m, const double *x);                    /* EMS_NX; NaN allowed */
int ems_set_reference(ems_nmpc *m, const double *xref);             /* (N+1) x 13 row-major */
int ems_set_weights(ems_nmpc *m, const double *Q, const double *R, double mayer);
int ems_set_model_params(ems_nmpc *m, const double *p);             /* EMS_NMODEL */
int ems_set_input_bounds(ems_nmpc *m, const double *lo, const double *hi);
/* z <= z_max [m, NED] on nodes 1..N; energy used <= eps and SOC_N >= reserve (soft; +-INFINITY
 * or |value| >= EMS_NO_LIMIT = none) */
int ems_set_limits(ems_nmpc *m, double z_max, double energy_eps, double soc_reserve);
int ems_set_initial_input(ems_nmpc *m, const double *u);
/* cold-start SQP: at most cold_iterations, stop when max |dw| < tol */
int ems_set_options(ems_nmpc *m, int cold_iterations, double tol);
/* real-time cold start (on = 1; default 0): a cold start in flight (the plan lost: too old,
 * after a plan was stored since ems_reset) is one full Gauss-Newton step from the cold guess,
 * the work of a warm step, instead of the cold-start SQP. Its iterates are stored and shifted
 * like plans but not flown (EMS_WARMING, info.fly = 0, u0 = the initial input) until a step
 * moves the positions of nodes 1..N by at most settle_m [m] (> 0). The first step after
 * ems_create / ems_reset (before the flight) stays the whole cold-start SQP. */
int ems_set_realtime_cold(ems_nmpc *m, int on, double settle_m);
/* QP: active-set iterations, tolerance, Levenberg term (> 0; ems_set_params sets it from REG) */
int ems_set_qp_options(ems_nmpc *m, int max_iter, double tol, double reg);
/* battery rows on the predicted states, nodes 0..N-1: loaded cell voltage >= v_min_cell [V]
 * and pack current <= i_max [A] (+-INFINITY or |value| >= EMS_NO_LIMIT = none), soft: a violation s
 * costs l1 s + 1/2 l2 s^2 (l1, l2 >= 0) */
int ems_set_battery_limits(ems_nmpc *m, double v_min_cell, double i_max, double l1, double l2);
/* a plan older than age_s [s] is never flown nor shifted: the fallback is the initial input
 * and the next step is a cold start (default: no limit) */
int ems_set_max_plan_age(ems_nmpc *m, double age_s);
/* the time hook for the timings [ms, monotonic] (the core makes no system call; NULL: none).
 * ems_platform.c has a POSIX one, ems_clock_monotonic_ms. */
void ems_set_clock(ems_nmpc *m, double (*clock_ms)(void));
double ems_clock_monotonic_ms(void);

/* the real-time iteration */
int ems_prepare(ems_nmpc *m, double t); /* shift + linearise (cold: needs the state set) */
int ems_feedback(ems_nmpc *m);          /* QP with x_0 = the state; the step's status */
int ems_step(ems_nmpc *m, double t);    /* ems_prepare + ems_feedback */
/* one call per control step: ems_set_state(x), ems_set_reference(xref) unless xref is NULL,
 * ems_step(t) */
int ems_step_measured(ems_nmpc *m, double t, const double *x, const double *xref);

/* getters */
void ems_get_u0(const ems_nmpc *m, double *u);   /* EMS_NU: the input to apply now */
void ems_get_plan(const ems_nmpc *m, double *w); /* EMS_NW: the stored plan */
const double *ems_plan(const ems_nmpc *m);       /* the stored plan in place (read only) */
const double *ems_iterate(const ems_nmpc *m);    /* EMS_NW: the current SQP iterate (after
                                                    ems_prepare: the shifted plan) */
void ems_get_info(const ems_nmpc *m, ems_info *info);
const double *ems_params(const ems_nmpc *m); /* the runtime parameter vector in place */
const double *ems_u0(const ems_nmpc *m);     /* the input to apply now, in place */
const ems_info *ems_last_info(const ems_nmpc *m); /* the info in place */
/* (J_track, J_energy) of the stored plan under the current P: the unweighted tracking cost
 * sum h l + mayer l_nc (eq. 14-19) and the energy used over the horizon in the selected
 * measure (energympc's MultipleShootingOCP.cost_terms_function); EMS_BAD_INPUT if no plan */
int ems_plan_cost_terms(ems_nmpc *m, double *out);

#ifdef __cplusplus
}
#endif
#endif
