/* ems_pymath.h - Python's float arithmetic where it differs from libm's, for the C parts of the
 * supervisor that must compute what the Python they replaced computed, bit for bit (ems_pid.c,
 * ems_shaping.c). Static functions: each including file gets its own copy. */
#ifndef ENERGYMPC_PYMATH_H
#define ENERGYMPC_PYMATH_H

#include <float.h>
#include <math.h>

/* CPython's math.hypot(*v) of n entries (Modules/mathmodule.c, vector_norm): the squares,
 * scaled to [0.5, 1) by a power of two, summed with their rounding errors kept (exact products
 * by fma, exact sums of a larger and a smaller term), a square root, then one Newton
 * correction with the residual. */
static void ems_py_two_sum(double *sum, double add, double *err) {
  double t = *sum + add; /* |*sum| >= |add| */
  *err += (*sum - t) + add;
  *sum = t;
}
/* n <= 3 entries */
static double ems_py_hypot(const double *v, int n) {
  double a[3], m = 0.0, s, csum = 1.0, e_prod = 0.0, e_sum = 0.0, h, sq, r;
  int i, e, nan = 0;
  for (i = 0; i < n; ++i) {
    a[i] = fabs(v[i]);
    nan |= isnan(a[i]);
    if (a[i] > m) m = a[i];
  }
  if (isinf(m)) return m;
  if (nan) return NAN;
  if (m == 0.0 || n <= 1) return m;
  frexp(m, &e);
  if (e < -1023) { /* subnormal: scaled up first */
    double b[3];
    for (i = 0; i < n; ++i) b[i] = a[i] / DBL_MIN;
    return DBL_MIN * ems_py_hypot(b, n);
  }
  s = ldexp(1.0, -e);
  for (i = 0; i < n; ++i) {
    double x = a[i] * s;
    sq = x * x;
    e_prod += fma(x, x, -sq);
    ems_py_two_sum(&csum, sq, &e_sum);
  }
  h = sqrt(csum - 1.0 + (e_prod + e_sum));
  sq = -h * h;
  e_prod += fma(-h, h, -sq);
  ems_py_two_sum(&csum, sq, &e_sum);
  r = csum - 1.0 + (e_prod + e_sum);
  h += r / (2.0 * h);
  return h / s;
}

#endif
