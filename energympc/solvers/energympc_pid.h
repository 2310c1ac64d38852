/* energympc_pid.h - the cascaded PID of energympc/control/pid.py in C99 (the supervisor's
 * fallback, report 5.2, 6): position P -> velocity PI -> thrust vector and attitude -> rate PI
 * -> torque -> actuators (the exact inverse of the model's eq. 3-5, 7, 8, 12), anti-windup,
 * and the bumpless hand-over (see pid.py's docstring for the equations).
 *
 * The delay prediction and the reference are the caller's: a step takes the state predicted
 * delay_s ahead under the commands in flight (energympc/control/delay.py; the state itself when
 * the predictor is off) and the reference at the time the command acts (its state and its
 * acceleration). The model's thrust and effective commands at the pack's state are the
 * CasADi-generated ems_pid_wrench and ems_pid_effective (energympc_pid_dims.h).
 *
 * No allocation, no system call. Fixed worst case per ems_pid_step: one evaluation of the
 * cascade (5 passes of the gimbal solve, one 2x2 eigenvalue problem, one pack-voltage solve in
 * closed form), one ems_pid_wrench and one ems_pid_effective; ems_pid_handover is two
 * evaluations and three model calls. No loop depends on the data (the balancing of the 2x2
 * eigenvalue problem is capped at EMS_PID_BALANCE_SWEEPS sweeps).
 */
#ifndef ENERGYMPC_PID_H
#define ENERGYMPC_PID_H

#include "energympc_pid_dims.h"

#define EMS_PID_BALANCE_SWEEPS 64

typedef struct {
  /* configuration (ems_pid_init) */
  double gains[EMS_PID_NGAINS]; /* PIDGains' fields, in order (EMS_PID_G_*) */
  double p[EMS_PID_NP];         /* model parameter vector (energympc.vehicle.model) */
  double lo[EMS_PID_NU], hi[EMS_PID_NU], u_trim[EMS_PID_NU];
  double delay_s;    /* input delay compensated by the caller's prediction [s] */
  int predict_delay; /* the caller predicts: take the integrators' share out of it */
  double period_s;   /* call period [s]: the first step's dt, then the measured one */
  /* state */
  double i_v[3], i_w[3]; /* velocity and rate integrators [m/s^2, rad/s^2] */
  int have_t_last;
  double t_last, tz_prev, t_bump;
  double bump[EMS_PID_NU]; /* hand-over residual, faded out over handover_tau_s */
  int have_xb;             /* xb: the battery state of the propulsion maps */
  double xb[EMS_PID_NX];
  /* work of the generated functions */
  const double *arg[EMS_PID_SZ_ARG];
  double *res[EMS_PID_SZ_RES];
  long long iw[EMS_PID_SZ_IW];
  double w[EMS_PID_SZ_W];
} ems_pid;

/* what a step reports besides the command */
typedef struct {
  int saturated;       /* an input or the tilt limit saturated (the integrators froze) */
  double thrust_n;     /* thrust magnitude commanded [N] */
  double tilt_cmd_deg; /* tilt of the commanded thrust vector [deg] */
} ems_pid_info;

void ems_pid_init(ems_pid *c, const double *gains, const double *p, const double *lo,
                  const double *hi, const double *u_trim, double delay_s, int predict_delay,
                  double period_s);
/* Zero the integrators and the hand-over residual (the battery state is kept). */
void ems_pid_reset(ems_pid *c);

/* One period at t [s]: xs the state predicted delay_s ahead (or the state), ref the
 * reference's state (EMS_PID_NX entries: position, velocity, attitude, body rate) and a_ref its
 * acceleration [m/s^2] at the time the command acts. Writes the command (within [lo, hi]). */
void ems_pid_step(ems_pid *c, double t, const double *xs, const double *ref,
                  const double *a_ref, double *u, ems_pid_info *info);

/* Hand-over at t from a controller whose last command was u_prev, in two calls around the
 * caller's delay prediction: ems_pid_handover_begin resets the state and writes u_prev within
 * the bounds (the command in flight the prediction must use); ems_pid_handover (that command,
 * x the state, xs its prediction) sets the vertical integrator so that the collective thrust
 * is u_prev's, and writes the PID's first command (its throttle u_prev's up to the bounds; the
 * residual fades out over handover_tau_s in the following steps). */
void ems_pid_handover_begin(ems_pid *c, const double *u_prev, double *u_prev_clipped);
void ems_pid_handover(ems_pid *c, double t, const double *u_prev, const double *x,
                      const double *xs, const double *ref, const double *a_ref, double *u);

/* Inputs (not clipped) for thrust T_axis [N] along the body axis and body moment M [N m];
 * out = (T [N], T_z [N m], cos(tx) cos(ty)). At the battery state of the last step (the bench
 * voltage before any). */
void ems_pid_invert_wrench(ems_pid *c, double T_axis, const double *M, double tz_guess,
                           double *u_raw, double *out);

#endif
