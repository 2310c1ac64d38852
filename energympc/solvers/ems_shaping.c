/* ems_shaping.c - the supervisor's reference shaping (energympc_shaping.h).
 *
 * ReferenceShaper, Clamped and Shifted of energympc/supervisor/shaping.py call this code; the
 * numbers are computed in the order that file documents (Python's min(a, b) is a unless b < a,
 * max(a, b) a unless b > a; math.hypot is CPython's own algorithm, not libm's hypot), so a
 * build without FMA contraction gives the numbers Python gave bit for bit. */
#include <float.h>
#include <math.h>

#include "energympc_shaping.h"
#include "ems_pymath.h"

#define IV 0 /* v_w: entries 0..2 of a state or reference row */
#define IP 6 /* p_w: 6..8 */
#define IQ 9 /* q: 9..12 */

static double py_min(double a, double b) { return b < a ? b : a; }
static double py_max(double a, double b) { return b > a ? b : a; }

void ems_shaper_reset(ems_shaper *s) {
  int i;
  s->landing = 0;
  s->landing_end_s = HUGE_VAL;
  s->clamped = 0;
  for (i = 0; i < 3; ++i) s->offset_m[i] = 0.0;
  for (i = 0; i < 4; ++i) s->land_t_s[i] = 0.0;
  for (i = 0; i < 12; ++i) s->land_p_m[i] = 0.0;
  s->land_yaw_rad = 0.0;
}

int ems_shaper_safe(ems_shaper *s, double z_ref_m) {
  int below, bits;
  if (s->landing) return EMS_SHAPE_LANDING;
  below = z_ref_m > s->z_limit_m;
  bits = below ? EMS_SHAPE_CLAMPED : 0;
  if (below && !s->clamped) bits |= EMS_SHAPE_NOTE;
  s->clamped = below;
  return bits;
}

void ems_shape_clamp(double z_limit_m, double *states, int n) {
  int k;
  for (k = 0; k < n; ++k) {
    double *row = states + k * EMS_SHAPE_NREF;
    if (row[IP + 2] > z_limit_m) {
      row[IP + 2] = z_limit_m;
      /* numpy.minimum(v_d, 0.0): v_d when it is the smaller or NaN, else 0.0 (-0.0 too) */
      if (!(row[IV + 2] < 0.0 || isnan(row[IV + 2]))) row[IV + 2] = 0.0;
    }
  }
}

void ems_shape_shift(const double *offset_m, double *states, int n) {
  int k, i;
  for (k = 0; k < n; ++k)
    for (i = 0; i < 3; ++i) states[k * EMS_SHAPE_NREF + IP + i] += offset_m[i];
}

void ems_landing_phases(const ems_shaper *s, double height_m, double *out) {
  double z = fabs(height_m), flare = py_min(s->flare_m, z);
  out[0] = flare;
  out[1] = py_max((z - flare) / s->land_descent_mps, 0.1);
  out[2] = py_max(flare / (0.25 * s->land_descent_mps), 0.1);
}

double ems_landing_time_s(const ems_shaper *s, const double *x) {
  double ph[3];
  ems_landing_phases(s, x[IP + 2], ph);
  return s->land_hold_s + ph[1] + ph[2];
}

void ems_shaper_start_landing(ems_shaper *s, double t, const double *x) {
  const double *q = x + IQ;
  double ph[3], t1;
  int k, i;
  ems_landing_phases(s, x[IP + 2], ph);
  t1 = t + s->land_hold_s;
  s->land_t_s[0] = t;
  s->land_t_s[1] = t1;
  s->land_t_s[2] = t1 + ph[1];
  s->land_t_s[3] = t1 + ph[1] + ph[2];
  for (k = 0; k < 4; ++k)
    for (i = 0; i < 3; ++i) s->land_p_m[3 * k + i] = x[IP + i];
  s->land_p_m[3 * 2 + 2] = -ph[0];
  s->land_p_m[3 * 3 + 2] = 0.0;
  /* quaternion.to_euler's yaw */
  s->land_yaw_rad =
      atan2(2.0 * (q[0] * q[3] + q[1] * q[2]), 1.0 - 2.0 * (q[2] * q[2] + q[3] * q[3]));
  s->landing = 1;
  s->landing_end_s = s->land_t_s[3];
  for (i = 0; i < 3; ++i) s->offset_m[i] = 0.0;
}

int ems_shaper_touched_down(const ems_shaper *s, double t, const double *x) {
  return s->landing && t >= s->landing_end_s && x[IP + 2] > -s->touchdown_m;
}

int ems_shaper_integrating(const ems_shaper *s) {
  return !(s->integral_gain_per_s <= 0.0 || s->landing);
}

int ems_shaper_integrate(ems_shaper *s, const double *x, const double *r, int clamp) {
  double e[3], rc[EMS_SHAPE_NREF], k = s->integral_gain_per_s, lim = s->integral_max_m;
  double T = s->period_s;
  int i;
  if (!ems_shaper_integrating(s)) return 0;
  if (clamp) {
    for (i = 0; i < EMS_SHAPE_NREF; ++i) rc[i] = r[i];
    ems_shape_clamp(s->z_limit_m, rc, 1);
    r = rc;
  }
  for (i = 0; i < 3; ++i) e[i] = r[IP + i] - x[IP + i];
  if (!(ems_py_hypot(e, 3) < s->integral_zone_m && ems_py_hypot(x + IV, 3) < 0.5 &&
        ems_py_hypot(r + IV, 3) < 0.05))
    return 0;
  for (i = 0; i < 3; ++i) s->offset_m[i] = py_min(py_max(s->offset_m[i] + k * e[i] * T, -lim), lim);
  return 1;
}
