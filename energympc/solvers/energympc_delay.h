/* energympc_delay.h - input-delay compensation and the state-estimate check in C99 (report
 * 2.2.7, 5.2, 6): the code energympc/control/delay.py (InputHistory, Ring, DelayCompensator) and
 * energympc/supervisor/checks.py (EstimateCheck) call.
 *
 * A command computed at t acts from t + d; the inputs acting over [t, t + d] were all sent
 * before t. ems_delay_propagate predicts a state over [t0, t1] under those inputs: the interval
 * cut at every instant a sent command takes effect (and at an optional cut time), each piece
 * of constant input in equal RK4 sub-steps of at most max_step_s, each sub-step one call of the
 * CasADi-generated model step (ems_delay_step, ems_delay_model.c; no wind), the quaternion
 * normalised at the end.
 *
 * The estimate check: a non-finite estimate is replaced by dead reckoning from the last finite
 * one; a finite one more than jump_position_m / jump_velocity_mps / jump_attitude_deg off the
 * one-period prediction from the previous period's estimate is a state jump.
 *
 * No allocation (the caller owns the structs), no system call. Fixed worst case per call:
 * ems_history_add: EMS_DELAY_NU copies to each of at most EMS_DELAY_MAX_RINGS rings, and drops
 * at most EMS_DELAY_CAPACITY old commands; the history's queries visit at most its
 * EMS_DELAY_CAPACITY commands; ems_delay_propagate makes at most EMS_DELAY_MAX_SUBSTEPS model
 * steps (longer intervals are refused: it returns -1); ems_estimate_* a copy of EMS_DELAY_NX
 * doubles and three norms, plus one ems_delay_propagate in ems_estimate_check.
 */
#ifndef ENERGYMPC_DELAY_H
#define ENERGYMPC_DELAY_H

#include "energympc_delay_dims.h"

#define EMS_DELAY_CAPACITY 1024      /* commands kept (more within keep_s: the oldest go) */
#define EMS_DELAY_MAX_RINGS 2        /* tracked rings (ems_history_track) */
#define EMS_DELAY_MAX_SUBSTEPS 100000 /* model steps of one ems_delay_propagate */
#define EMS_DELAY_EPS_S 1e-12        /* times closer than this count as equal [s] */
#define EMS_DELAY_PAD_S -1e9         /* effect time of a ring slot holding the initial input */

/* A ring: the last n commands in caller-owned buffers (effect times [s] in times[0..n-1],
 * inputs in the rows of inputs (n, EMS_DELAY_NU), the oldest slot's index in times[n]). */
typedef struct {
  double *times;
  double *inputs;
  int n;
} ems_ring;

/* The commands sent, as (effect time [s], u) in time order; u_initial holds before them. */
typedef struct {
  double keep_s; /* commands older than this before the newest are dropped (two are kept) */
  double u_initial[EMS_DELAY_NU];
  double t[EMS_DELAY_CAPACITY]; /* circular: entry k (0 oldest) at (first + k) % capacity */
  double u[EMS_DELAY_CAPACITY][EMS_DELAY_NU];
  int first, count;
  long dropped; /* commands dropped since the reset (the first one's number) */
  int n_rings;
  ems_ring rings[EMS_DELAY_MAX_RINGS];
} ems_history;

void ems_history_init(ems_history *h, const double *u_initial, double keep_s);
/* Forget the commands (the rings refilled); u_initial: the new initial input, or NULL. */
void ems_history_reset(ems_history *h, const double *u_initial);
/* A command acting from t_effect_s (never before the previous one: a late command cannot
 * overtake an earlier one on the actuator link); returns how many old ones it dropped. */
int ems_history_add(ems_history *h, double t_effect_s, const double *u);
/* Also keep the last n commands in (times (n + 1), inputs (n, NU)), filled now and updated by
 * every add; 0, or -1 when EMS_DELAY_MAX_RINGS rings are tracked already. */
int ems_history_track(ems_history *h, double *times, double *inputs, int n);
/* The last n commands into a ring's buffers (padded with u_initial from EMS_DELAY_PAD_S). */
void ems_ring_fill(const ems_history *h, double *times, double *inputs, int n);
/* 1 when the ring holds the input in force at t and every later one. */
int ems_ring_covers(const double *times, int n, double t);
/* The input in force at t (u_initial before the first command); the entry: its index from
 * the oldest, -1 for u_initial. */
const double *ems_history_input_at(const ems_history *h, double t);
int ems_history_entry_at(const ems_history *h, double t);
/* The last command sent (u_initial without one). */
const double *ems_history_last(const ems_history *h);
/* Effect times in (t0, t1) (EMS_DELAY_EPS_S inside) into out[0..max-1]; returns how many. */
int ems_history_switch_times(const ems_history *h, double t0, double t1, double *out, int max);
/* [t0, t1] cut at the switch times (and at cut when has_cut and it falls inside), each piece
 * [a[k], b[k]] with the entry whose input is in force at its start (as ems_history_entry_at);
 * returns how many pieces (at most 2 count + 2), or -1 when more than max. */
int ems_history_pieces(const ems_history *h, double t0, double t1, int has_cut, double cut,
                       double *a, double *b, int *entry, int max);

/* The compensator: the model's parameters, the delay and the history. */
typedef struct {
  double p[EMS_DELAY_NP];
  double delay_s;    /* input delay d [s] */
  double max_step_s; /* longest RK4 sub-step [s] */
  ems_history history;
  /* work of the generated step */
  const double *arg[EMS_DELAY_SZ_ARG];
  double *res[EMS_DELAY_SZ_RES];
  long long iw[EMS_DELAY_SZ_IW];
  double w[EMS_DELAY_SZ_W];
} ems_delay;

void ems_delay_init(ems_delay *d, const double *p, double delay_s, double max_step_s,
                    const double *u_initial, double keep_s);
/* A command released latency_s after t_sent_s acts from (t_sent_s + latency_s) + delay_s
 * (ems_history_add). */
int ems_delay_record(ems_delay *d, double t_sent_s, const double *u, double latency_s);
/* A piece [a, b] in n = max(1, ceil((b - a) / max_step_s - 1e-9)) equal sub-steps of dt;
 * returns n, or -1 (a non-finite length, or more than EMS_DELAY_MAX_SUBSTEPS). */
int ems_delay_split(const ems_delay *d, double a, double b, double *dt);
/* The RK4 sub-steps over [t0, t1] (cut at cut when has_cut): inputs in u (max, NU), lengths
 * in dt, the first max of them; returns how many there are, or -1 (refused). */
int ems_delay_substeps(const ems_delay *d, double t0, double t1, int has_cut, double cut,
                       double *u, double *dt, int max);
/* The sub-steps of [t0, t1] in u (max, NU), dt (max), the rest of dt zeros (padding: skipped);
 * 1, or 0 when they are more than max (then the buffers are unusable). */
int ems_delay_fill(const ems_delay *d, double t0, double t1, double *u, double *dt, int max);
/* x at t1 from x0 at t0 under the recorded inputs (x = x0 when t1 <= t0; else the quaternion
 * normalised); 0, or -1 (x untouched) when it needs more than EMS_DELAY_MAX_SUBSTEPS steps. */
int ems_delay_propagate(ems_delay *d, double t0, const double *x0, double t1, int has_cut,
                        double cut, double *x);

/* ---- the estimate check -------------------------------------------------------------- */
#define EMS_EST_OK 0           /* ems_estimate_begin: finite, nothing to check against */
#define EMS_EST_CHECK 1        /* finite: predict (t0, x0) -> t and call ems_estimate_jump */
#define EMS_EST_DEAD_RECKON 2  /* non-finite: the state is the prediction (t0, x0) -> t */
#define EMS_EST_HOVER 3        /* non-finite, never a finite one: the state is x0 (hover) */
#define EMS_EST_NONFINITE 1    /* fault bits of ems_estimate_check */
#define EMS_EST_JUMP 2

typedef struct {
  double jump_position_m, jump_velocity_mps, jump_attitude_deg; /* thresholds */
  int has_t, has_good_t, has_x, has_next;
  double last_t;      /* the last period's time [s] */
  double last_good_t; /* the last period with a finite estimate [s] */
  double last_x[EMS_DELAY_NX]; /* the last finite estimate */
  double next_t;      /* a prediction from last_x kept for the next check: its time [s] */
  double next_x[EMS_DELAY_NX];
} ems_estimate;

void ems_estimate_init(ems_estimate *e, double jump_position_m, double jump_velocity_mps,
                       double jump_attitude_deg);
/* Forget the past; x0 (NULL: none; kept when finite) is the estimate at t0. */
void ems_estimate_reset(ems_estimate *e, double t0, const double *x0);
/* Where the jump check at t predicts from: 0 (nothing to check), else (t0, x0) and 1, or 2
 * with x_pred the state at t kept by the last accept (within 1e-9 s of t). */
int ems_estimate_start(const ems_estimate *e, double t, double *t0, double *x0,
                       double *x_pred);
/* What the check of x_meas at t needs (EMS_EST_*; x_meas NULL: not a state of EMS_DELAY_NX
 * entries), and (t0, x0) to predict from. */
int ems_estimate_begin(const ems_estimate *e, double t, const double *x_meas, double *t0,
                       double *x0);
/* The distances (dp [m], dv [m/s], da [rad]) of x_meas from x_pred into jump; 1 when beyond a
 * threshold (ems_estimate_jump_fault). */
int ems_estimate_jump(const ems_estimate *e, const double *x_meas, const double *x_pred,
                      double *jump);
int ems_estimate_jump_fault(const ems_estimate *e, const double *jump);
/* End of the period at t: x becomes the next check's reference unless it was non-finite;
 * x_next (NULL: none): the state at t_next predicted from x, kept for the next check. */
void ems_estimate_accept(ems_estimate *e, double t, const double *x, int nonfinite,
                         double t_next, const double *x_next);
/* The whole check of x_meas at t (jump: the distances computed already, or NULL) with d's
 * predictions: the state to control from into x, the EMS_EST_NONFINITE / EMS_EST_JUMP bits
 * returned (-1: a prediction was refused, x not set). */
int ems_estimate_check(const ems_estimate *e, ems_delay *d, double t, const double *x_meas,
                       const double *jump, double *x);

#endif
