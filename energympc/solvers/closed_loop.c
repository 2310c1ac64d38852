/* closed_loop.c - the closed loop of energympc/simulation.py in C: the plant (the CasADi-
 * generated RK4 step ``ems_plant`` of energympc.vehicle.model) at 1/dt, the NMPC (ems_step) every
 * ``ratio`` plant steps, each command applied ``delay_s`` after it was computed (a plant step
 * containing a switching instant is split there: the delay is exact), ground contact at z = 0
 * (NED), the quaternion renormalised after every plant step. Commands are sanitised like the
 * simulator's: a non-finite entry keeps the previous command, all are clipped to [u_lo, u_hi].
 * Used by energympc's studies (one call per run) and by example_closed_loop.c. */
#define _POSIX_C_SOURCE 199309L /* clock_gettime in strict C99 */
#include <math.h>
#include <string.h>
#include <time.h>

#include "energympc_closed_loop.h"

int ems_plant(const double **arg, double **res, long long *iw, double *w, int mem);
int ems_plant_work(long long *sz_arg, long long *sz_res, long long *sz_iw, long long *sz_w);

#define NX EMS_NX_PLANT /* the plant's state; the NMPC's (EMS_NX) is its first EMS_NX entries */
#define NU EMS_NU
#define QMAX 64 /* pending commands: > delay / control period + 2 */

typedef struct { /* work of the generated plant step (sizes from energympc_dims.h) */
  const double *arg[EMS_PLANT_SZ_ARG + 1];
  double *res[EMS_PLANT_SZ_RES + 1];
  long long iw[EMS_PLANT_SZ_IW + 1];
  double w[EMS_PLANT_SZ_W + 1];
} plant_mem;

/* x_next, current [A], terminal voltage [V], internal losses [W] after dt (dt = 0: at x) */
static int plant_step(plant_mem *pm, const double *x, const double *u, const double *p,
                      const double *wind, double dt, double *xn, double *cur, double *volt,
                      double *loss) {
  pm->arg[0] = x, pm->arg[1] = u, pm->arg[2] = p, pm->arg[3] = wind, pm->arg[4] = &dt;
  pm->res[0] = xn, pm->res[1] = cur, pm->res[2] = volt, pm->res[3] = loss;
  return ems_plant(pm->arg, pm->res, pm->iw, pm->w, 0);
}

static double wall_ms(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return 1e3 * (double)ts.tv_sec + 1e-6 * (double)ts.tv_nsec;
}

static double clipd(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

int ems_closed_loop(ems_nmpc *m, const ems_closed_loop_case *c, ems_closed_loop_record *r) {
  static plant_mem pm; /* static: no allocation, and kept off small stacks */
  long long sa, sr, si, sw;
  ems_plant_work(&sa, &sr, &si, &sw);
  if (sa > EMS_PLANT_SZ_ARG || sr > EMS_PLANT_SZ_RES || si > EMS_PLANT_SZ_IW ||
      sw > EMS_PLANT_SZ_W)
    return -1;
  if (c->ratio < 1 || c->n_steps < 1 || !(c->dt > 0) || !(c->delay_s >= 0)) return -1;
  if (c->delay_s * (1.0 / (c->dt * c->ratio)) + 2 > QMAX) return -1;
  double x[NX], xn[NX], u_applied[NU], u_last[NU], cur, volt, loss;
  double q_t[QMAX], q_u[QMAX][NU];
  int q_head = 0, q_len = 0, n_ctrl = 0, rows = c->n_steps + 1;
  double energy_j = 0.0, loss_j = 0.0, max_impact = 0.0;
  memcpy(x, c->x0, sizeof(x));
  for (int i = 0; i < NU; ++i) u_applied[i] = clipd(c->u_start[i], c->u_lo[i], c->u_hi[i]);
  memcpy(u_last, u_applied, sizeof(u_last));
  ems_reset(m);
  const double *wv = c->wind;
  memcpy(r->x, x, sizeof(x));
  memcpy(r->u, u_applied, sizeof(u_applied));
  r->ground[0] = 0;
  plant_step(&pm, x, u_applied, c->plant_params, wv, 0.0, xn, &cur, &volt, &loss);
  r->current[0] = cur, r->voltage[0] = volt;
  for (int k = 0; k < c->n_steps; ++k) {
    const double t = k * c->dt;
    if (k % c->ratio == 0) {
      double *row = r->controls + n_ctrl * EMS_CL_NCOL, u_cmd[NU];
      ems_set_state(m, x); /* reads x[0 .. EMS_NX-1]: a reduced OCP drops the RC voltages */
      if (c->xref) ems_set_reference(m, c->xref + (size_t)n_ctrl * EMS_P_XREF_LEN);
      double t0 = wall_ms();
      int status = ems_step(m, t);
      double step_ms = wall_ms() - t0;
      ems_info info;
      ems_get_info(m, &info);
      ems_get_u0(m, u_cmd);
      int sanitised = 0;
      for (int i = 0; i < NU; ++i) sanitised |= !isfinite(u_cmd[i]);
      if (sanitised) memcpy(u_cmd, u_last, sizeof(u_cmd));
      for (int i = 0; i < NU; ++i) u_cmd[i] = clipd(u_cmd[i], c->u_lo[i], c->u_hi[i]);
      memcpy(u_last, u_cmd, sizeof(u_last));
      double t_arrive = t + 0.0 + c->delay_s; /* the NMPC reports no latency (simulation.py) */
      if (q_len && q_t[(q_head + q_len - 1) % QMAX] > t_arrive)
        t_arrive = q_t[(q_head + q_len - 1) % QMAX];
      q_t[(q_head + q_len) % QMAX] = t_arrive;
      memcpy(q_u[(q_head + q_len) % QMAX], u_cmd, sizeof(u_cmd));
      ++q_len;
      row[0] = t;
      for (int i = 0; i < NU; ++i) row[1 + i] = u_cmd[i];
      row[NU + 1] = status;
      row[NU + 2] = info.iterations;
      row[NU + 3] = info.qp_iterations;
      row[NU + 4] = info.cost;
      row[NU + 5] = step_ms;
      row[NU + 6] = info.prep_ms;
      row[NU + 7] = info.feedback_ms;
      row[NU + 8] = sanitised;
      row[NU + 9] = info.qp_status;
      row[NU + 10] = info.cold_start;
      double ct[2] = {NAN, NAN};
      if (ems_plan_cost_terms(m, ct) != EMS_OK) ct[0] = ct[1] = NAN;
      row[NU + 11] = ct[0];
      row[NU + 12] = ct[1];
      if (r->plans) ems_get_plan(m, r->plans + (size_t)n_ctrl * EMS_NW);
      ++n_ctrl;
    }
    /* integrate over [t, t + dt], split at the instants delayed commands take effect */
    double tau = t, t_end = t + c->dt;
    while (tau < t_end - 1e-12) {
      double t_next = t_end;
      if (q_len && q_t[q_head] <= tau + 1e-12) {
        memcpy(u_applied, q_u[q_head], sizeof(u_applied));
        q_head = (q_head + 1) % QMAX, --q_len;
        continue;
      }
      if (q_len && q_t[q_head] < t_end) t_next = q_t[q_head];
      double h = t_next - tau;
      plant_step(&pm, x, u_applied, c->plant_params, wv, h, xn, &cur, &volt, &loss);
      energy_j += volt * cur * h; /* left point (the pack moves little in one step) */
      loss_j += loss * h;
      memcpy(x, xn, sizeof(x));
      tau = t_next;
    }
    while (q_len && q_t[q_head] <= t_end + 1e-12) {
      memcpy(u_applied, q_u[q_head], sizeof(u_applied));
      q_head = (q_head + 1) % QMAX, --q_len;
    }
    double nq = 0;
    for (int i = EMS_IQ; i < EMS_IQ + 4; ++i) nq += x[i] * x[i];
    nq = sqrt(nq);
    for (int i = EMS_IQ; i < EMS_IQ + 4; ++i) x[i] /= nq;
    r->ground[k + 1] = 0;
    if (x[EMS_IZ] > 0.0) { /* ground contact: stop on the ground */
      if (x[EMS_IVD] > max_impact) max_impact = x[EMS_IVD];
      x[EMS_IZ] = 0.0;
      for (int i = 0; i < 6; ++i) x[i] = 0.0;
      r->ground[k + 1] = 1;
    }
    wv = c->wind + (size_t)(k + 1) * 3;
    plant_step(&pm, x, u_applied, c->plant_params, wv, 0.0, xn, &cur, &volt, &loss);
    memcpy(r->x + (size_t)(k + 1) * NX, x, sizeof(x));
    memcpy(r->u + (size_t)(k + 1) * NU, u_applied, sizeof(u_applied));
    r->current[k + 1] = cur, r->voltage[k + 1] = volt;
    int finite = 1;
    for (int i = 0; i < NX; ++i) finite &= isfinite(x[i]) != 0;
    if (!finite) {
      rows = k + 2;
      break;
    }
  }
  r->energy_j = energy_j;
  r->loss_j = loss_j;
  r->max_impact_mps = max_impact;
  r->n_controls = n_ctrl;
  return rows;
}
