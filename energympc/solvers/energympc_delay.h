/* energympc_delay.h - input-delay compensation in C99 (report 2.2.7, 5.2, 6): the code
 * energympc/control/delay.py (InputHistory, Ring, DelayCompensator) calls.
 *
 * A command computed at t acts from t + d; the inputs acting over [t, t + d] were all sent
 * before t. ems_delay_propagate predicts a state over [t0, t1] under those inputs: the interval
 * cut at every instant a sent command takes effect (and at an optional cut time), each piece
 * of constant input in equal RK4 sub-steps of at most max_step_s, each sub-step one call of the
 * CasADi-generated model step (ems_delay_step, ems_delay_model.c; no wind), the quaternion
 * normalised at the end.
 *
 * No allocation (the caller owns the structs), no system call. Fixed worst case per call:
 * ems_history_add: EMS_DELAY_NU copies to each of at most EMS_DELAY_MAX_RINGS rings, and drops
 * at most EMS_DELAY_CAPACITY old commands; the history's queries visit at most its
 * EMS_DELAY_CAPACITY commands; ems_delay_propagate makes at most EMS_DELAY_MAX_SUBSTEPS model
 * steps (longer intervals are refused: it returns -1).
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

#endif
