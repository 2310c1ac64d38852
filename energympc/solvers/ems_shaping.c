/* ems_shaping.c - the supervisor's reference shaping (energympc_shaping.h).
 *
 * ReferenceShaper, Clamped, Shifted and Landing of energympc/supervisor/shaping.py call this
 * code; the numbers are computed in the order that file documents (Python's min(a, b) is a
 * unless b < a, max(a, b) a unless b > a; math.hypot is CPython's own algorithm, not libm's
 * hypot; the landing's interpolation in the order of scipy.interpolate.PchipInterpolator's
 * documented steps, which the Python evaluated before), so a build without FMA contraction
 * gives the numbers Python gave bit for bit. */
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
  for (i = 0; i < EMS_LAND_NKNOT; ++i) s->land_t_s[i] = 0.0;
  for (i = 0; i < 3 * EMS_LAND_NKNOT; ++i) s->land_p_m[i] = 0.0;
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

/* numpy.sign: -1, 0 or 1, NaN for NaN (so that a NaN's sign differs from every sign) */
static double np_sign(double x) {
  return x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : (x == 0.0 ? 0.0 : NAN));
}

/* The end derivative of a PCHIP from the end interval (length h0, secant m0) and its
 * neighbour (h1, m1): the one-sided three-point estimate ((2 h0 + h1) m0 - h0 m1) / (h0 + h1),
 * zero when its sign differs from m0's, 3 m0 when the secants change sign and it exceeds
 * 3 |m0| (Moler, Numerical Computing with MATLAB, 3.6: the shape kept). */
static double pchip_end(double h0, double h1, double m0, double m1) {
  double d = ((2.0 * h0 + h1) * m0 - h0 * m1) / (h0 + h1);
  if (np_sign(d) != np_sign(m0)) return 0.0;
  if (np_sign(m0) != np_sign(m1) && fabs(d) > 3.0 * fabs(m0)) return 3.0 * m0;
  return d;
}

/* The cubic Hermite coefficients c[4 k .. 4 k + 3] (highest power first, in s = t - t_k) of
 * the PCHIP through (t[k], y[k]) (EMS_LAND_NKNOT knots, y read with stride ys): the
 * derivatives at interior knots are the weighted harmonic mean of the secants m_{k-1}, m_k
 * (Fritsch-Butland: (w1 + w2) / d_k = w1 / m_{k-1} + w2 / m_k, w1 = 2 h_k + h_{k-1},
 * w2 = h_k + 2 h_{k-1}) where they are nonzero and of one sign, else zero; at the ends
 * pchip_end; then on each interval with secant m and end derivatives d0, d1:
 * c = ((d0 + d1 - 2 m) / h^2, (m - d0) / h - (d0 + d1 - 2 m) / h, d0, y_k). */
static void pchip_coefficients(const double *t, const double *y, int ys, double *c) {
  double h[EMS_LAND_NKNOT - 1], m[EMS_LAND_NKNOT - 1], d[EMS_LAND_NKNOT];
  int k, last = EMS_LAND_NKNOT - 1;
  for (k = 0; k < last; ++k) {
    h[k] = t[k + 1] - t[k];
    m[k] = (y[(k + 1) * ys] - y[k * ys]) / h[k];
  }
  for (k = 1; k < last; ++k) {
    if (np_sign(m[k]) != np_sign(m[k - 1]) || m[k] == 0.0 || m[k - 1] == 0.0) {
      d[k] = 0.0;
    } else {
      double w1 = 2.0 * h[k] + h[k - 1], w2 = h[k] + 2.0 * h[k - 1];
      d[k] = 1.0 / ((w1 / m[k - 1] + w2 / m[k]) / (w1 + w2));
    }
  }
  d[0] = pchip_end(h[0], h[1], m[0], m[1]);
  d[last] = pchip_end(h[last - 1], h[last - 2], m[last - 1], m[last - 2]);
  for (k = 0; k < last; ++k) {
    double w = (d[k] + d[k + 1] - 2.0 * m[k]) / h[k];
    c[4 * k] = w / h[k];
    c[4 * k + 1] = (m[k] - d[k]) / h[k] - w;
    c[4 * k + 2] = d[k];
    c[4 * k + 3] = y[k * ys];
  }
}

void ems_landing_states(const ems_shaper *s, const double *t_s, int n, double *states) {
  /* 4 coefficients an interval, EMS_LAND_NKNOT - 1 intervals, for p_n, p_e, p_d and the yaw */
  double c[4][4 * (EMS_LAND_NKNOT - 1)], yaw[EMS_LAND_NKNOT], half = NAN, cq = NAN, sq = NAN;
  const double *t = s->land_t_s, t0 = t[0], t1 = t[EMS_LAND_NKNOT - 1];
  int j, k, i;
  for (i = 0; i < EMS_LAND_NKNOT; ++i) yaw[i] = s->land_yaw_rad;
  for (j = 0; j < 3; ++j) pchip_coefficients(t, s->land_p_m + j, 3, c[j]);
  pchip_coefficients(t, yaw, 1, c[3]);
  for (k = 0; k < n; ++k) {
    double *row = states + k * EMS_SHAPE_NREF, tk = t_s[k], tc, moving, val[4], der[4], h;
    /* numpy.clip(t, t0, t1) (NaN stays); the velocities are zero outside [t0, t1] */
    tc = isnan(tk) ? tk : (tk > t0 ? tk : t0);
    tc = isnan(tc) ? tc : (tc < t1 ? tc : t1);
    moving = (tk >= t0 && tk <= t1) ? 1.0 : 0.0;
    /* the interval [t_i, t_i+1) holding tc, the last one closed */
    for (i = 0; i < EMS_LAND_NKNOT - 2 && tc >= t[i + 1]; ++i) {
    }
    for (j = 0; j < 4 && isnan(tc); ++j) val[j] = der[j] = NAN; /* PPoly's out of bounds */
    for (j = 0; j < 4 && !isnan(tc); ++j) {
      const double *ci = c[j] + 4 * i;
      double ds = tc - t[i], z = ds, v = 0.0, dv = 0.0;
      /* scipy.interpolate.PPoly's sum from the lowest power, not Horner's rule (powers
       * ds, ds ds, ds ds ds); its derivative's coefficients (3 c0, 2 c1, c2) */
      v = v + ci[3];
      dv = dv + ci[2];
      v = v + ci[2] * z;
      dv = dv + 2.0 * ci[1] * z;
      z *= ds;
      v = v + ci[1] * z;
      dv = dv + 3.0 * ci[0] * z;
      z *= ds;
      v = v + ci[0] * z;
      val[j] = v;
      der[j] = dv;
    }
    for (j = 0; j < 3; ++j) {
      row[IV + j] = der[j] * moving;
      row[IP + j] = val[j];
    }
    row[3] = row[4] = 0.0;
    row[5] = der[3] * moving; /* yaw rate */
    /* upright at the yaw (control.reference._upright_quat); the yaw is held, so its cos and
     * sin are those of the row before (unless it differs, in value or in a zero's sign) */
    h = val[3] / 2.0;
    if (!(h == half && signbit(h) == signbit(half))) {
      half = h;
      cq = cos(half);
      sq = sin(half);
    }
    row[IQ] = cq;
    row[IQ + 1] = row[IQ + 2] = 0.0;
    row[IQ + 3] = sq;
  }
}
