/* ems_supervisor.c - the supervisor's decision logic (energympc_supervisor.h).
 *
 * The mode machine of energympc/supervisor/modes.py and the primary and plan checks of
 * energympc/supervisor/checks.py, which call this code; the numbers are computed in the order
 * those files document (the interpolation as numpy.interp, the norms as numpy's), so a build
 * without FMA contraction gives the numbers Python gave bit for bit. */
#include <math.h>

#include "energympc_supervisor.h"

void ems_modes_init(ems_modes *m, int rearm_after, double blend_s, double period_s,
                    int bumpless_fallback) {
  m->rearm_after = rearm_after;
  m->blend_s = blend_s;
  m->period_s = period_s;
  m->bumpless_fallback = bumpless_fallback != 0;
  ems_modes_reset(m);
}

void ems_modes_reset(ems_modes *m) {
  int i;
  m->mode = EMS_MODE_NMPC;
  m->healthy = 0;
  m->t_switch = -HUGE_VAL; /* never switched */
  m->blending = 0;
  for (i = 0; i < EMS_SUP_NU; ++i) m->u_switch[i] = 0.0;
}

int ems_modes_wants_plan(const ems_modes *m, int n_faults) {
  return m->mode == EMS_MODE_FALLBACK && n_faults == 0;
}

static int switch_to(ems_modes *m, double t, int mode, const double *u_last) {
  int i;
  /* into the fallback with a hand-over: it starts from the last command itself */
  m->blending = !(mode == EMS_MODE_FALLBACK && m->bumpless_fallback);
  if (m->blending)
    for (i = 0; i < EMS_SUP_NU; ++i) m->u_switch[i] = u_last[i];
  m->mode = mode;
  m->healthy = 0;
  m->t_switch = t;
  return mode;
}

int ems_modes_update(ems_modes *m, double t, int n_faults, int plan_consistent,
                     int touched_down, const double *u_last, int *entered) {
  int n = 0;
  if (plan_consistent < 0 && ems_modes_wants_plan(m, n_faults)) return -1;
  if (m->mode == EMS_MODE_NMPC && n_faults > 0) {
    entered[n++] = switch_to(m, t, EMS_MODE_FALLBACK, u_last);
  } else if (m->mode == EMS_MODE_FALLBACK) {
    int ok = n_faults == 0 && plan_consistent > 0;
    m->healthy = ok ? m->healthy + 1 : 0;
    if (m->healthy >= m->rearm_after) entered[n++] = switch_to(m, t, EMS_MODE_NMPC, u_last);
  }
  if (touched_down && m->mode != EMS_MODE_LANDED)
    entered[n++] = switch_to(m, t, EMS_MODE_LANDED, u_last);
  return n;
}

int ems_modes_blend(ems_modes *m, double t, const double *u, double *u_out) {
  double a;
  int i;
  if (!m->blending || m->blend_s <= 0.0) return 0;
  a = 1.0 - (t - m->t_switch + m->period_s) / (m->blend_s + m->period_s);
  if (a <= 0.0) {
    m->blending = 0;
    return 0;
  }
  for (i = 0; i < EMS_SUP_NU; ++i) u_out[i] = a * m->u_switch[i] + (1.0 - a) * u[i];
  return 1;
}

/* ---- the primary's step --------------------------------------------------------------- */
int ems_check_primary(const ems_primary_check *c, double elapsed_ms, int solver_ok,
                      const double *u, int plan, double z_max_m, double tilt_max_rad) {
  int faults = 0, i, finite = u != 0, outside = 0;
  if (elapsed_ms > c->deadline_ms) faults |= EMS_FAULT_DEADLINE_MISS;
  if (!solver_ok) faults |= EMS_FAULT_SOLVER;
  for (i = 0; finite && i < EMS_SUP_NU; ++i) finite = isfinite(u[i]);
  for (i = 0; finite && i < EMS_SUP_NU; ++i) outside |= u[i] < c->lo_tol[i] || u[i] > c->hi_tol[i];
  if (!finite)
    faults |= EMS_FAULT_NONFINITE_COMMAND;
  else if (outside)
    faults |= EMS_FAULT_BOUND_VIOLATION;
  if (plan == EMS_PLAN_NONFINITE) {
    faults |= EMS_FAULT_NONFINITE_PLAN;
  } else if (plan == EMS_PLAN_FINITE) {
    /* math.degrees: x * (180 / pi) */
    if (z_max_m > c->z_max_m + 0.05 ||
        tilt_max_rad * (180.0 / 3.14159265358979323846) > c->plan_max_tilt_deg)
      faults |= EMS_FAULT_PLAN_OUT_OF_ENVELOPE;
  }
  return faults;
}

/* ---- successive plans ----------------------------------------------------------------- */
/* numpy.interp(x, t, column k of p (3 a row)) for increasing t of n >= 1 entries */
static double interp(double x, const double *t, const double *p, int n, int k) {
  int lo = 0, hi = n - 1, j;
  double slope, r;
  if (isnan(x)) return x;
  if (x > t[n - 1]) return p[3 * (n - 1) + k];
  if (x < t[0]) return p[k];
  while (lo < hi) { /* the last j with t[j] <= x */
    int mid = lo + (hi - lo + 1) / 2;
    if (t[mid] <= x)
      lo = mid;
    else
      hi = mid - 1;
  }
  j = lo;
  if (j == n - 1 || t[j] == x) return p[3 * j + k];
  slope = (p[3 * (j + 1) + k] - p[3 * j + k]) / (t[j + 1] - t[j]);
  r = slope * (x - t[j]) + p[3 * j + k];
  if (isnan(r)) { /* a non-finite slope: from the other end, or the flat value */
    r = slope * (x - t[j + 1]) + p[3 * (j + 1) + k];
    if (isnan(r) && p[3 * j + k] == p[3 * (j + 1) + k]) r = p[3 * j + k];
  }
  return r;
}

int ems_plan_consistent(const double *t_new, const double *p_new, int n, const double *t_prev,
                        const double *p_prev, int m, double tol_m) {
  /* Python's max(a, b) / min(a, b) of the ends: the first unless the second is beyond it */
  double lo = t_prev[0] > t_new[0] ? t_prev[0] : t_new[0];
  double hi = t_prev[m - 1] < t_new[n - 1] ? t_prev[m - 1] : t_new[n - 1];
  double step, worst = 0.0;
  int i, k, nan = 0;
  if (n < 1 || m < 1 || !(hi > lo)) return 0;
  step = (hi - lo) / (EMS_PLAN_SAMPLES - 1);
  for (i = 0; i < EMS_PLAN_SAMPLES; ++i) {
    /* numpy.linspace(lo, hi, EMS_PLAN_SAMPLES): i step + lo, the last exactly hi */
    double t, d2 = 0.0, d;
    if (i == EMS_PLAN_SAMPLES - 1)
      t = hi;
    else if (step == 0.0)
      t = (double)i / (EMS_PLAN_SAMPLES - 1) * (hi - lo) + lo;
    else
      t = (double)i * step + lo;
    for (k = 0; k < 3; ++k) {
      double e = interp(t, t_new, p_new, n, k) - interp(t, t_prev, p_prev, m, k);
      d2 = d2 + e * e; /* numpy's norm along a row: (e0^2 + e1^2) + e2^2 */
    }
    d = sqrt(d2);
    if (isnan(d)) nan = 1;
    if (d > worst) worst = d;
  }
  return !nan && worst <= tol_m;
}
