/* ems_pid.c - the cascaded PID (energympc_pid.h), the code energympc/control/pid.py calls.
 *
 * Every expression is written in the order pid.py documents it (and the model's numeric
 * helpers, energympc/vehicle/model.py, energympc/battery/propulsion.py, compute it), so that
 * a build without FMA contraction gives the numbers the Python of issue 18 gave bit for bit:
 * x**2 of a Python number is pow(x, 2) (not x * x: they differ in the last bit now and then);
 * numpy's dot product and norm of a short vector are one fused multiply-add per entry, in
 * order (OpenBLAS's ddot); np.roots of a quadratic is LAPACK's eigenvalues of the balanced
 * companion matrix (dgebal, then dlanv2). */
#include <float.h>
#include <math.h>

#include "energympc_pid.h"
#include "ems_pymath.h"

#define G(k) (c->gains[EMS_PID_G_##k])
#define P(k) (c->p[EMS_PID_P_##k])
#define PI_ 3.14159265358979323846
#define IV 0 /* state layout (energympc.vehicle.model): velocity, rate, position, quaternion */
#define IW 3
#define IP 6
#define IQ 9
#define ISOC 13
#define IDF 2
#define IDFDIFF 3

/* x**2 of a Python or numpy number: libm's pow(x, 2), which is not always x * x; the exponent is
 * read from a volatile so that the compiler cannot turn the call into x * x */
static double py_square(double x) {
  volatile double two = 2.0;
  return pow(x, two);
}
/* np.clip of a number: NaN passes */
static double clip(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }
/* Python's min(a, b) and max(a, b): the first unless the second is strictly smaller/larger */
static double py_min(double a, double b) { return b < a ? b : a; }
static double py_max(double a, double b) { return b > a ? b : a; }
/* Python's float x % y (the sign of y) */
static double py_mod(double x, double y) {
  double m = fmod(x, y);
  if (m != 0.0) {
    if ((y < 0.0) != (m < 0.0)) m += y;
  } else {
    m = copysign(0.0, y);
  }
  return m;
}
/* Python's math.hypot(x, y) (ems_pymath.h: CPython's algorithm, not libm's hypot) */
static double py_hypot(double x, double y) {
  double v[2];
  v[0] = x;
  v[1] = y;
  return ems_py_hypot(v, 2);
}
static double dot(const double *a, const double *b, int n) {
  double s = 0.0;
  int i;
  for (i = 0; i < n; ++i) s = fma(a[i], b[i], s);
  return s;
}
static double norm(const double *a, int n) { return sqrt(dot(a, a, n)); }
static void cross(const double *a, const double *b, double *out) {
  out[0] = a[1] * b[2] - a[2] * b[1];
  out[1] = a[2] * b[0] - a[0] * b[2];
  out[2] = a[0] * b[1] - a[1] * b[0];
}
/* a o b (energympc.vehicle.model.quat_mul) */
static void quat_mul(const double *a, const double *b, double *q) {
  q[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
  q[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
  q[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
  q[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
}
static void quat_conj(const double *q, double *out) {
  out[0] = q[0];
  out[1] = -q[1];
  out[2] = -q[2];
  out[3] = -q[3];
}
/* R(q) e3, the body z axis in the world (numpy's R(q) @ e3: + 0.0 as its sum of products) */
static void body_z(const double *q, double *b3) {
  double w = q[0], x = q[1], y = q[2], z = q[3];
  b3[0] = 2.0 * (x * z + w * y) + 0.0;
  b3[1] = 2.0 * (y * z - w * x) + 0.0;
  b3[2] = 1.0 - 2.0 * (x * x + y * y) + 0.0;
}

/* ---- the model's maps (energympc.vehicle.model, energympc.battery) ---------------------- */
static double thrust_magnitude(const ems_pid *c, double dF) {
  return -(P(THRUST_C2) * py_square(dF) + P(THRUST_C1) * dF + P(THRUST_C0));
}
static double diff_torque(const ems_pid *c, double dd) {
  return P(TZ_C2) * py_square(dd) + P(TZ_C1) * dd + P(TZ_C0);
}

/* Thrust magnitude [N] of throttle dF at the battery state (|F_b| of the model's wrench) */
static double thrust_at(ems_pid *c, double dF) {
  double u[EMS_PID_NU] = {0.0, 0.0, 0.0, 0.0}, F[3];
  if (!c->have_xb) return thrust_magnitude(c, dF);
  u[IDF] = dF;
  c->arg[0] = c->xb;
  c->arg[1] = u;
  c->arg[2] = c->p;
  c->res[0] = F;
  ems_pid_wrench(c->arg, c->res, c->iw, c->w, 0);
  return norm(F, 3);
}

/* Yaw torque [N m] of dFdiff at the battery state (the model's effective command) */
static double diff_torque_at(ems_pid *c, double dd) {
  double u[EMS_PID_NU], de, dde;
  if (!c->have_xb) return diff_torque(c, dd);
  u[0] = u[1] = 0.0;
  u[IDF] = c->u_trim[IDF];
  u[IDFDIFF] = dd;
  c->arg[0] = c->xb;
  c->arg[1] = u;
  c->arg[2] = c->p;
  c->res[0] = &de;
  c->res[1] = &dde;
  ems_pid_effective(c->arg, c->res, c->iw, c->w, 0);
  return diff_torque(c, dde);
}

/* LAPACK's dlapy2: sqrt(x^2 + y^2) as max * sqrt(1 + (min / max)^2) */
static double lapy2(double x, double y) {
  double w = fmax(fabs(x), fabs(y)), z = fmin(fabs(x), fabs(y)), r;
  if (isnan(x)) return x;
  if (isnan(y)) return y;
  if (z == 0.0 || w > DBL_MAX) return w;
  r = z / w;
  return w * sqrt(1.0 + r * r);
}

/* eigenvalues of the real 2x2 [[a, b], [cc, d]] as LAPACK's dgeev (balancing, then dlanv2);
 * returns 1 and (wr[0], wr[1]) when they are real, 0 when complex */
static int eig2(double a, double b, double cc, double d, double *wr) {
  /* LAPACK's DLAMCH: 'S' = DBL_MIN, 'P' (eps times the base) = DBL_EPSILON */
  const double sfmin1 = DBL_MIN / DBL_EPSILON, sfmax1 = 1.0 / sfmin1;
  const double sfmin2 = sfmin1 * 2.0, sfmax2 = 1.0 / sfmin2;
  double scale[2] = {1.0, 1.0};
  int noconv = 1, sweep, i;
  for (sweep = 0; noconv && sweep < EMS_PID_BALANCE_SWEEPS; ++sweep) {
    noconv = 0;
    for (i = 0; i < 2; ++i) {
      double C, R, CA, RA, g, f = 1.0, s;
      C = i == 0 ? sqrt(a * a + cc * cc) : sqrt(b * b + d * d);
      R = i == 0 ? sqrt(a * a + b * b) : sqrt(cc * cc + d * d);
      CA = i == 0 ? fmax(fabs(a), fabs(cc)) : fmax(fabs(b), fabs(d));
      RA = i == 0 ? fmax(fabs(a), fabs(b)) : fmax(fabs(cc), fabs(d));
      if (C == 0.0 || R == 0.0) continue;
      g = R / 2.0;
      s = C + R;
      while (C < g && fmax(f, fmax(C, CA)) < sfmax2 && fmin(R, fmin(g, RA)) > sfmin2) {
        f *= 2.0;
        C *= 2.0;
        CA *= 2.0;
        R /= 2.0;
        g /= 2.0;
        RA /= 2.0;
      }
      g = C / 2.0;
      while (g >= R && fmax(R, RA) < sfmax2 && fmin(fmin(f, C), fmin(g, CA)) > sfmin2) {
        f /= 2.0;
        C /= 2.0;
        g /= 2.0;
        CA /= 2.0;
        R *= 2.0;
        RA *= 2.0;
      }
      if (C + R >= 0.95 * s) continue;
      if (f < 1.0 && scale[i] < 1.0 && f * scale[i] <= sfmin1) continue;
      if (f > 1.0 && scale[i] > 1.0 && scale[i] >= sfmax1 / f) continue;
      g = 1.0 / f;
      scale[i] *= f;
      noconv = 1;
      if (i == 0) { /* row 0 times g, column 0 times f */
        a *= g;
        b *= g;
        a *= f;
        cc *= f;
      } else {
        cc *= g;
        d *= g;
        b *= f;
        d *= f;
      }
    }
  }
  /* dlanv2: the standardised Schur form of the 2x2 block */
  if (cc == 0.0) {
  } else if (b == 0.0) {
    double t = d;
    d = a;
    a = t;
    b = -cc;
    cc = 0.0;
  } else if (a - d == 0.0 && (b >= 0.0) != (cc >= 0.0)) {
    return 0;
  } else {
    double temp = a - d, p = 0.5 * temp, z;
    double bcmax = fmax(fabs(b), fabs(cc));
    double bcmis = fmin(fabs(b), fabs(cc)) * (b >= 0.0 ? 1.0 : -1.0) * (cc >= 0.0 ? 1.0 : -1.0);
    double sc = fmax(fabs(p), bcmax);
    z = (p / sc) * p + (bcmax / sc) * bcmis;
    if (z >= 4.0 * DBL_EPSILON) { /* real eigenvalues */
      z = p + copysign(sqrt(sc) * sqrt(z), p);
      a = d + z;
      d = d - (bcmax / z) * bcmis;
    } else { /* complex, or real and (almost) equal: equal diagonal first */
      double sigma = b + cc, tau, cs, sn, aa, bb, c2, dd;
      double safmin = DBL_MIN, eps = DBL_EPSILON;
      double safmn2 = pow(2.0, (double)(int)(log(safmin / eps) / log(2.0) / 2.0));
      double safmx2 = 1.0 / safmn2;
      int count = 0;
      while (count < 20) {
        double sc2 = fmax(fabs(temp), fabs(sigma));
        if (sc2 >= safmx2) {
          sigma *= safmn2;
          temp *= safmn2;
          ++count;
        } else if (sc2 <= safmn2) {
          sigma *= safmx2;
          temp *= safmx2;
          ++count;
        } else {
          break;
        }
      }
      p = 0.5 * temp;
      tau = lapy2(sigma, temp);
      cs = sqrt(0.5 * (1.0 + fabs(sigma) / tau));
      sn = -(p / (tau * cs)) * (sigma >= 0.0 ? 1.0 : -1.0);
      aa = a * cs + b * sn;
      bb = -a * sn + b * cs;
      c2 = cc * cs + d * sn;
      dd = -cc * sn + d * cs;
      b = bb * cs + dd * sn;
      cc = -aa * sn + c2 * cs;
      temp = 0.5 * ((aa * cs + c2 * sn) + (-bb * sn + dd * cs));
      a = temp;
      d = temp;
      if (cc != 0.0) {
        if (b != 0.0) {
          if ((b >= 0.0) == (cc >= 0.0)) { /* real eigenvalues */
            double sab = sqrt(fabs(b)), sac = sqrt(fabs(cc));
            p = copysign(sab * sac, cc);
            a = temp + p;
            d = temp - p;
          } else {
            return 0;
          }
        } else {
          b = -cc;
          cc = 0.0;
        }
      }
    }
  }
  wr[0] = a;
  wr[1] = d;
  return 1;
}

/* root of c2 s^2 + c1 s + c0 in [-1, 1] closest to the linear solution (model._real_root_in) */
static double real_root_in(double c2, double c1, double c0) {
  double roots[2], lin = -c0 / c1, best;
  int n, i, k, inside[2], any = 0;
  if (fabs(c2) > 1e-12) {
    if (c0 == 0.0) { /* np.roots drops the trailing zero: the roots 0 and -c1 / c2 */
      roots[0] = -c1 / c2;
      roots[1] = 0.0;
      n = 2;
    } else {
      n = eig2(-c1 / c2, -c0 / c2, 1.0, 0.0, roots) ? 2 : 0;
    }
  } else {
    roots[0] = -c0 / c1;
    n = 1;
  }
  if (n == 0) return -c1 / (2.0 * c2); /* beyond the parabola's extremum: the vertex */
  for (i = 0; i < n; ++i) {
    inside[i] = -1.0 - 1e-9 <= roots[i] && roots[i] <= 1.0 + 1e-9;
    any |= inside[i];
  }
  k = -1;
  best = 0.0;
  for (i = 0; i < n; ++i) {
    double e = fabs(roots[i] - lin);
    if (any && !inside[i]) continue;
    if (k < 0 || e < best) {
      k = i;
      best = e;
    }
  }
  return roots[k];
}

/* the cell OCV and R0 curves: truncated-power B-splines (energympc.battery.ocv) */
static double soc_curve(double s, const double *e, const double *knots, int n, double h) {
  double out = 0.0;
  int m;
  s = fmin(fmax(s, 0.0), 100.0);
  for (m = 0; m < n; ++m) {
    double t = fmax((s - knots[m]) / h, 0.0);
    out = out + e[m] * t * t * t;
  }
  return out;
}

/* (dF, dFdiff) for thrust T_n [N] and yaw torque tz [N m] (model.propulsion_commands) */
static void propulsion_commands(ems_pid *c, double T_n, double tz, double *dF, double *dd_out) {
  static const double ocv_knots[EMS_PID_OCV_N] = EMS_PID_OCV_KNOTS;
  static const double r0_knots[EMS_PID_R0_N] = EMS_PID_R0_KNOTS;
  double c2 = P(THRUST_C2), c1 = P(THRUST_C1), c0 = P(THRUST_C0);
  double disc = c1 * c1 - 4.0 * c2 * (c0 + T_n), de, dd;
  double soc, total, E, R, Pw, V, scale;
  int i;
  if (fabs(c2) < 1e-12)
    de = -(c0 + T_n) / c1;
  else if (disc < 0.0)
    de = 1.0;
  else
    de = (-c1 - sqrt(disc)) / (2.0 * c2);
  de = clip(de, 0.0, 1.0);
  dd = clip(real_root_in(P(TZ_C2), P(TZ_C1), P(TZ_C0) - tz), -1.0, 1.0);
  if (!c->have_xb) {
    *dF = de;
    *dd_out = dd;
    return;
  }
  /* battery.propulsion.pack_state_for_effective at the battery state */
  soc = c->xb[ISOC];
  total = 0.0;
  for (i = EMS_PID_NX_BASE; i < EMS_PID_NX; ++i) total = total + c->xb[i];
  E = P(CELLS_SERIES) *
      (soc_curve(soc, &c->p[EMS_PID_P_OCV_E], ocv_knots, EMS_PID_OCV_N, EMS_PID_OCV_H) - total);
  R = P(CELLS_SERIES) *
      soc_curve(soc, &c->p[EMS_PID_P_R0_E], r0_knots, EMS_PID_R0_N, EMS_PID_R0_H) /
      P(CELLS_PARALLEL);
  Pw = P(V_REF_V) * (P(CUR_A0) + P(CUR_A1) * de + P(CUR_A2) * py_square(de) +
                     P(CUR_A3) * pow(de, 3.0) + P(CUR_A_DIFF) * py_square(dd));
  V = 0.5 * (E + sqrt(fmax(E * E - 4.0 * R * Pw, 0.01 * E * E)));
  scale = pow(V / P(V_REF_V), P(VOLTAGE_EXPONENT));
  *dF = clip(de / scale, 0.0, 1.0);
  *dd_out = clip(dd / scale, -1.0, 1.0);
}

/* ---- the cascade (pid.py's module docstring, steps 2-5) --------------------------------- */
/* eq. 5 for s_x, w given T and T_z; writes (s_x, w) and returns cos(tx) cos(ty) */
static double gimbal(const ems_pid *c, const double *M, double T, double tz, double *sx,
                     double *wy) {
  double a = P(RZ_M) * T, det = a * a + tz * tz, cx;
  *sx = clip((-a * M[0] + tz * M[1]) / det, -0.5, 0.5);
  *wy = clip((-tz * M[0] - a * M[1]) / det, -0.5, 0.5);
  cx = sqrt(1.0 - *sx * *sx);
  return cx * sqrt(py_max(1.0 - py_square(*wy / cx), 0.0));
}

void ems_pid_invert_wrench(ems_pid *c, double T_axis, const double *M, double tz_guess,
                           double *u_raw, double *out) {
  const double deg = 180.0 / PI_;
  double T = T_axis, tz = tz_guess, sx, wy, cxcy, tx, ty;
  int k;
  for (k = 0; k < 4; ++k) { /* fixed point on the couplings through T and T_z */
    cxcy = gimbal(c, M, T, tz, &sx, &wy);
    tz = -M[2] / cxcy;
    T = T_axis / cxcy;
  }
  cxcy = gimbal(c, M, T, tz, &sx, &wy);
  tx = asin(sx);
  ty = asin(clip(wy / cos(tx), -1.0, 1.0));
  u_raw[0] = (tx * deg - P(GIMBAL_X_C0)) / P(GIMBAL_X_C1);
  u_raw[1] = (ty * deg - P(GIMBAL_Y_C0)) / P(GIMBAL_Y_C1);
  propulsion_commands(c, T, tz, &u_raw[IDF], &u_raw[IDFDIFF]);
  out[0] = T;
  out[1] = tz;
  out[2] = cxcy;
}

/* unit quaternion of the rotation with columns b1, b2, b3 (Shepperd's method) */
static void quat_from_columns(const double *b1, const double *b2, const double *b3, double *q) {
  double tr = b1[0] + b2[1] + b3[2], s, n, sign;
  int i;
  if (tr > 0.0) {
    s = 2.0 * sqrt(1.0 + tr);
    q[0] = 0.25 * s;
    q[1] = (b2[2] - b3[1]) / s;
    q[2] = (b3[0] - b1[2]) / s;
    q[3] = (b1[1] - b2[0]) / s;
  } else if (b1[0] > b2[1] && b1[0] > b3[2]) {
    s = 2.0 * sqrt(1.0 + b1[0] - b2[1] - b3[2]);
    q[0] = (b2[2] - b3[1]) / s;
    q[1] = 0.25 * s;
    q[2] = (b2[0] + b1[1]) / s;
    q[3] = (b3[0] + b1[2]) / s;
  } else if (b2[1] > b3[2]) {
    s = 2.0 * sqrt(1.0 + b2[1] - b1[0] - b3[2]);
    q[0] = (b3[0] - b1[2]) / s;
    q[1] = (b2[0] + b1[1]) / s;
    q[2] = 0.25 * s;
    q[3] = (b3[1] + b2[2]) / s;
  } else {
    s = 2.0 * sqrt(1.0 + b3[2] - b1[0] - b2[1]);
    q[0] = (b1[1] - b2[0]) / s;
    q[1] = (b3[0] + b1[2]) / s;
    q[2] = (b3[1] + b2[2]) / s;
    q[3] = 0.25 * s;
  }
  n = norm(q, 4);
  sign = q[0] >= 0.0 ? 1.0 : -1.0;
  for (i = 0; i < 4; ++i) q[i] = q[i] / n * sign;
}

typedef struct {
  double f[3], e_p[3], e_v[3], e_w[3], T, tz, cxcy, tilt_deg;
  int speed[3], tilt, sat[EMS_PID_NU];
} cascade;

/* Position P -> velocity PI -> thrust force f = m (a_des - g) [N, world], speed and tilt
 * limits */
static void position_loop(const ems_pid *c, const double *x, const double *r0,
                          const double *a_ref, cascade *k) {
  double dv[3], n_xy, a_des[3], f_z, f_xy_max, f_xy, kv[3];
  int i;
  for (i = 0; i < 3; ++i) k->e_p[i] = r0[IP + i] - x[IP + i];
  dv[0] = G(KP_XY) * k->e_p[0];
  dv[1] = G(KP_XY) * k->e_p[1];
  dv[2] = G(KP_Z) * k->e_p[2];
  n_xy = py_hypot(dv[0], dv[1]);
  k->speed[0] = k->speed[1] = n_xy > G(V_MAX_XY_MPS);
  k->speed[2] = fabs(dv[2]) > G(V_MAX_Z_MPS);
  if (k->speed[0]) {
    double r = G(V_MAX_XY_MPS) / n_xy;
    dv[0] *= r;
    dv[1] *= r;
  }
  dv[2] = clip(dv[2], -G(V_MAX_Z_MPS), G(V_MAX_Z_MPS));
  kv[0] = kv[1] = G(KV_XY);
  kv[2] = G(KV_Z);
  for (i = 0; i < 3; ++i) {
    k->e_v[i] = r0[IV + i] + dv[i] - x[IV + i];
    a_des[i] = a_ref[i] + kv[i] * k->e_v[i] + c->i_v[i];
  }
  a_des[2] = py_min(a_des[2], G(A_MAX_DOWN_MPS2));
  k->f[0] = P(MASS_KG) * (a_des[0] - 0.0);
  k->f[1] = P(MASS_KG) * (a_des[1] - 0.0);
  k->f[2] = P(MASS_KG) * (a_des[2] - P(GRAVITY_MPS2));
  f_z = py_min(k->f[2], -1e-3);
  f_xy_max = -f_z * tan(G(TILT_MAX_DEG) * (PI_ / 180.0));
  f_xy = py_hypot(k->f[0], k->f[1]);
  k->tilt = f_xy > f_xy_max;
  if (k->tilt) {
    double r = f_xy_max / f_xy;
    k->f[0] *= r;
    k->f[1] *= r;
  }
  k->f[2] = f_z;
}

/* Desired attitude (body z along -f, the reference's yaw) -> tilt-priority quaternion error
 * -> desired body rate [rad/s]; returns b3d[2] (for the tilt) */
static double rate_setpoint(const ems_pid *c, const double *q, const double *f,
                            const double *r0, double *w_des) {
  double b3d[3], b1c[3], b2d[3], b1d[3], q_des[4], qc[4], qe[4], zd[3], q_red[4], qrc[4];
  double q_yaw[4], nf = norm(f, 3), n, yaw, yaw_err, n_xy, wz;
  int i;
  for (i = 0; i < 3; ++i) b3d[i] = -f[i] / nf;
  yaw = atan2(2.0 * (r0[9] * r0[12] + r0[10] * r0[11]),
              1.0 - 2.0 * (py_square(r0[11]) + py_square(r0[12])));
  b1c[0] = cos(yaw);
  b1c[1] = sin(yaw);
  b1c[2] = 0.0;
  cross(b3d, b1c, b2d);
  n = norm(b2d, 3);
  for (i = 0; i < 3; ++i) b2d[i] /= n;
  cross(b2d, b3d, b1d);
  quat_from_columns(b1d, b2d, b3d, q_des);
  quat_conj(q, qc);
  quat_mul(qc, q_des, qe);
  if (qe[0] < 0.0)
    for (i = 0; i < 4; ++i) qe[i] = -qe[i];
  body_z(qe, zd); /* desired body z in the current body frame */
  q_red[0] = 1.0 + zd[2];
  q_red[1] = -zd[1];
  q_red[2] = zd[0];
  q_red[3] = 0.0;
  n = norm(q_red, 4);
  if (n < 1e-6) {
    q_red[0] = q_red[2] = q_red[3] = 0.0;
    q_red[1] = 1.0;
  } else {
    for (i = 0; i < 4; ++i) q_red[i] /= n;
  }
  quat_conj(q_red, qrc);
  quat_mul(qrc, qe, q_yaw);
  yaw_err = 2.0 * atan2(q_yaw[3], q_yaw[0]);
  yaw_err = py_mod(yaw_err + PI_, 2.0 * PI_) - PI_;
  w_des[0] = 2.0 * G(KQ_XY) * q_red[1];
  w_des[1] = 2.0 * G(KQ_XY) * q_red[2];
  w_des[2] = 2.0 * G(KQ_XY) * 0.0;
  n_xy = py_hypot(w_des[0], w_des[1]);
  if (n_xy > G(RATE_MAX_XY_RADPS)) {
    double r = G(RATE_MAX_XY_RADPS) / n_xy;
    w_des[0] *= r;
    w_des[1] *= r;
  }
  wz = clip(G(KQ_Z) * yaw_err, -G(RATE_MAX_Z_RADPS), G(RATE_MAX_Z_RADPS));
  for (i = 0; i < 3; ++i) w_des[i] += wz * zd[i];
  for (i = 0; i < 3; ++i) w_des[i] += r0[IW + i]; /* the reference's body rate */
  return b3d[2] + 0.0;
}

/* Inputs for force f and moment M, clipped, with the saturation flags */
static void actuators(ems_pid *c, const double *q, const double *M, cascade *k, double *u) {
  double b3[3], mf[3], T_min, T_axis, u_raw[EMS_PID_NU], out[3];
  int i;
  body_z(q, b3);
  T_min = G(THRUST_MIN_FRAC) * P(MASS_KG) * P(GRAVITY_MPS2);
  for (i = 0; i < 3; ++i) mf[i] = -k->f[i];
  T_axis = py_max(dot(mf, b3, 3), T_min);
  ems_pid_invert_wrench(c, T_axis, M, c->tz_prev, u_raw, out);
  k->T = out[0];
  k->tz = out[1];
  k->cxcy = out[2];
  for (i = 0; i < EMS_PID_NU; ++i) {
    u[i] = clip(u_raw[i], c->lo[i], c->hi[i]);
    k->sat[i] = fabs(u[i] - u_raw[i]) > 1e-9;
  }
  /* the inverse maps clip to [0, 1] / [-1, 1] themselves: detect unreachable demands */
  k->sat[IDF] |= fabs(thrust_at(c, u[IDF]) - k->T) > 1e-6 * py_max(1.0, k->T);
  k->sat[IDFDIFF] |= fabs(diff_torque_at(c, u[IDFDIFF]) - k->tz) > 1e-6;
}

/* The velocity and rate integrators over dt [s], with anti-windup */
static void integrate(ems_pid *c, double dt, const cascade *k) {
  double gi[3], imax[3], gwi[3];
  int i, freeze_v[3], freeze_w[3], far_xy;
  c->tz_prev = k->tz;
  gi[0] = gi[1] = G(KI_XY);
  gi[2] = G(KI_Z);
  imax[0] = imax[1] = G(I_MAX_XY_MPS2);
  imax[2] = G(I_MAX_Z_MPS2);
  freeze_v[0] = freeze_v[1] = k->tilt || k->sat[0] || k->sat[1];
  freeze_v[2] = k->sat[2];
  far_xy = py_hypot(k->e_p[0], k->e_p[1]) > G(I_ZONE_XY_M);
  for (i = 0; i < 3; ++i) freeze_v[i] |= k->speed[i];
  freeze_v[0] |= far_xy;
  freeze_v[1] |= far_xy;
  freeze_v[2] |= fabs(k->e_p[2]) > G(I_ZONE_Z_M);
  for (i = 0; i < 3; ++i)
    if (!freeze_v[i]) c->i_v[i] = clip(c->i_v[i] + gi[i] * k->e_v[i] * dt, -imax[i], imax[i]);
  gwi[0] = gwi[1] = G(KWI_XY);
  gwi[2] = G(KWI_Z);
  freeze_w[0] = freeze_w[1] = k->sat[0] || k->sat[1];
  freeze_w[2] = k->sat[3];
  for (i = 0; i < 3; ++i)
    if (!freeze_w[i])
      c->i_w[i] = clip(c->i_w[i] + gwi[i] * k->e_w[i] * dt, -G(IW_MAX_RADPS2), G(IW_MAX_RADPS2));
}

/* The state the loops act on: the caller's prediction without the acceleration the
 * integrators compensate (the nominal model misses it: it would bias the prediction) */
static void correct_prediction(const ems_pid *c, const double *xs, double *x) {
  double h = c->delay_s;
  int i;
  for (i = 0; i < EMS_PID_NX; ++i) x[i] = xs[i];
  if (!c->predict_delay) return;
  for (i = 0; i < 3; ++i) {
    x[IV + i] -= c->i_v[i] * h;
    x[IP + i] -= 0.5 * c->i_v[i] * h * h;
    x[IW + i] -= c->i_w[i] * h;
  }
}

/* One evaluation of the cascade at the (corrected) state x; integrates over dt when asked */
static void compute(ems_pid *c, const double *x, const double *r0, const double *a_ref,
                    double dt, int do_integrate, cascade *k, double *u) {
  double w_des[3], alpha[3], Jw[3], wJw[3], M[3], J[3], kw[3], b3d_z;
  int i;
  for (i = 0; i < EMS_PID_NX; ++i) c->xb[i] = x[i]; /* the pack voltage scales propulsion */
  c->have_xb = 1;
  position_loop(c, x, r0, a_ref, k);
  b3d_z = rate_setpoint(c, &x[IQ], k->f, r0, w_des);
  J[0] = P(JXX);
  J[1] = P(JYY);
  J[2] = P(JZZ);
  kw[0] = kw[1] = G(KW_XY);
  kw[2] = G(KW_Z);
  for (i = 0; i < 3; ++i) {
    k->e_w[i] = w_des[i] - x[IW + i];
    alpha[i] = kw[i] * k->e_w[i] + c->i_w[i];
    Jw[i] = J[i] * x[IW + i];
  }
  cross(&x[IW], Jw, wJw);
  for (i = 0; i < 3; ++i) M[i] = J[i] * alpha[i] + wJw[i];
  actuators(c, &x[IQ], M, k, u);
  if (do_integrate && dt > 0.0) integrate(c, dt, k);
  k->tilt_deg = acos(clip(b3d_z, -1.0, 1.0)) * (180.0 / PI_);
}

void ems_pid_init(ems_pid *c, const double *gains, const double *p, const double *lo,
                  const double *hi, const double *u_trim, double delay_s, int predict_delay,
                  double period_s) {
  int i;
  for (i = 0; i < EMS_PID_NGAINS; ++i) c->gains[i] = gains[i];
  for (i = 0; i < EMS_PID_NP; ++i) c->p[i] = p[i];
  for (i = 0; i < EMS_PID_NU; ++i) {
    c->lo[i] = lo[i];
    c->hi[i] = hi[i];
    c->u_trim[i] = u_trim[i];
  }
  c->delay_s = delay_s;
  c->predict_delay = predict_delay && delay_s > 0.0;
  c->period_s = period_s;
  c->have_xb = 0;
  for (i = 0; i < EMS_PID_NX; ++i) c->xb[i] = 0.0;
  ems_pid_reset(c);
}

void ems_pid_reset(ems_pid *c) {
  int i;
  for (i = 0; i < 3; ++i) c->i_v[i] = c->i_w[i] = 0.0;
  for (i = 0; i < EMS_PID_NU; ++i) c->bump[i] = 0.0;
  c->have_t_last = 0;
  c->t_last = c->tz_prev = c->t_bump = 0.0;
}

void ems_pid_step(ems_pid *c, double t, const double *xs, const double *ref,
                  const double *a_ref, double *u, ems_pid_info *info) {
  double x[EMS_PID_NX], dt;
  cascade k;
  int i, any_bump = 0, any_sat = 0;
  dt = c->have_t_last ? py_max(0.0, t - c->t_last) : c->period_s;
  if (c->have_t_last && dt > 0.0) c->period_s = dt; /* follow the actual call rate */
  correct_prediction(c, xs, x);
  compute(c, x, ref, a_ref, dt, 1, &k, u);
  for (i = 0; i < EMS_PID_NU; ++i) any_bump |= c->bump[i] != 0.0;
  if (any_bump) {
    double fade = exp(-(t - c->t_bump) / py_max(G(HANDOVER_TAU_S), 1e-6));
    for (i = 0; i < EMS_PID_NU; ++i) u[i] = u[i] + c->bump[i] * fade;
  }
  for (i = 0; i < EMS_PID_NU; ++i) u[i] = clip(u[i], c->lo[i], c->hi[i]);
  c->t_last = t;
  c->have_t_last = 1;
  for (i = 0; i < EMS_PID_NU; ++i) any_sat |= k.sat[i];
  info->saturated = any_sat || k.tilt;
  info->thrust_n = k.T;
  info->tilt_cmd_deg = k.tilt_deg;
}

void ems_pid_handover_begin(ems_pid *c, const double *u_prev, double *u_prev_clipped) {
  int i;
  for (i = 0; i < EMS_PID_NU; ++i) u_prev_clipped[i] = clip(u_prev[i], c->lo[i], c->hi[i]);
  ems_pid_reset(c);
}

void ems_pid_handover(ems_pid *c, double t, const double *u_prev, const double *x,
                      const double *xs, const double *ref, const double *a_ref, double *u) {
  double xp[EMS_PID_NX], b3[3], mf[3], T_prev, along_pid;
  cascade k;
  int i;
  /* the thrust of the command in flight (begin's u_prev) at the measured battery state */
  for (i = 0; i < EMS_PID_NX; ++i) c->xb[i] = x[i];
  c->have_xb = 1;
  correct_prediction(c, xs, xp);
  T_prev = thrust_at(c, u_prev[IDF]);
  body_z(&xp[IQ], b3);
  compute(c, xp, ref, a_ref, 0.0, 0, &k, u);
  for (i = 0; i < 3; ++i) mf[i] = -k.f[i];
  along_pid = dot(mf, b3, 3);
  if (fabs(b3[2]) > 0.3) { /* not for extreme attitudes, where thrust is not lift */
    double di = (along_pid - T_prev * k.cxcy) / (P(MASS_KG) * b3[2]);
    c->i_v[2] = clip(di, -G(I_MAX_Z_MPS2), G(I_MAX_Z_MPS2));
  }
  correct_prediction(c, xs, xp); /* the prediction depends on i_v */
  compute(c, xp, ref, a_ref, 0.0, 0, &k, u);
  for (i = 0; i < EMS_PID_NU; ++i) c->bump[i] = 0.0;
  c->bump[IDF] = u_prev[IDF] - u[IDF]; /* throttle only: see pid.py's docstring */
  c->t_bump = t;
  c->t_last = t;
  c->have_t_last = 1;
  for (i = 0; i < EMS_PID_NU; ++i) u[i] = clip(u[i] + c->bump[i], c->lo[i], c->hi[i]);
}
