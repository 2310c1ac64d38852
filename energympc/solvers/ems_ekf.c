/* ems_ekf.c - the battery EKF of energympc/estimation/ekf.py in C99 (energympc_ekf.h).
 *
 * A port of the filter's algebra, line for line in the order ekf.py computes it (so that the
 * two agree to rounding); the pack's equations are the CasADi-generated ems_ekf_f, ems_ekf_h and
 * ems_ekf_ocv. Matrices are row-major here; CasADi's dense outputs are column-major. */
#include <math.h>
#include <string.h>

#include "energympc_ekf.h"

#define NX EMS_EKF_NX
#define NRC EMS_EKF_NRC
#define IR (NRC + 1) /* s_R */
#define IQ (NRC + 2) /* s_Q */
#define IB (NRC + 3) /* b */
#define II (NRC + 4) /* I */
#define NZ(k) (e->noise[EMS_EKF_N_##k])

/* f, F (row-major) = ems_ekf_f(x, dt, p) */
static void model_step(ems_ekf *e, const double *x, double dt_s, double *f, double *F) {
  double Fc[NX * NX];
  int r, c;
  e->arg[0] = x;
  e->arg[1] = &dt_s;
  e->arg[2] = e->p;
  e->res[0] = f;
  e->res[1] = Fc;
  ems_ekf_f(e->arg, e->res, e->iw, e->w, 0);
  for (r = 0; r < NX; ++r)
    for (c = 0; c < NX; ++c) F[r * NX + c] = Fc[c * NX + r];
}

/* h; H; H_xx (row-major) = ems_ekf_h(x, p) */
static double model_measure(ems_ekf *e, const double *x, double *H, double *Hxx) {
  double h, Hc[NX * NX];
  int r, c;
  e->arg[0] = x;
  e->arg[1] = e->p;
  e->res[0] = &h;
  e->res[1] = H;
  e->res[2] = Hc;
  ems_ekf_h(e->arg, e->res, e->iw, e->w, 0);
  for (r = 0; r < NX; ++r)
    for (c = 0; c < NX; ++c) Hxx[r * NX + c] = Hc[c * NX + r];
  return h;
}

static double model_ocv_cell(ems_ekf *e, double soc_pct) {
  double v;
  e->arg[0] = &soc_pct;
  e->arg[1] = e->p;
  e->res[0] = &v;
  ems_ekf_ocv(e->arg, e->res, e->iw, e->w, 0);
  return v;
}

static double clamp(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* C = A B, or A B' with bt (NX x NX): B's entry (k, c) is at B[k NX + c], or B[c NX + k] */
static void matmul(const double *A, const double *B, double *C, int bt) {
  int r, c, k;
  const int sk = bt ? 1 : NX, sc = bt ? NX : 1;
  for (r = 0; r < NX; ++r)
    for (c = 0; c < NX; ++c) {
      double s = 0.0;
      for (k = 0; k < NX; ++k) s += A[r * NX + k] * B[k * sk + c * sc];
      C[r * NX + c] = s;
    }
}

/* H P H' for a row H */
static double quad(const double *P, const double *H) {
  double v[NX], s = 0.0;
  int r, c;
  for (c = 0; c < NX; ++c) {
    v[c] = 0.0;
    for (r = 0; r < NX; ++r) v[c] += H[r] * P[r * NX + c];
  }
  for (c = 0; c < NX; ++c) s += v[c] * H[c];
  return s;
}

/* P = (1 - K H) P (1 - K H)' + K R K', kept symmetric (ekf.py _joseph) */
static void joseph(double *P, const double *K, const double *H, double R) {
  double A[NX * NX], AP[NX * NX], Q[NX * NX];
  int r, c;
  for (r = 0; r < NX; ++r)
    for (c = 0; c < NX; ++c) A[r * NX + c] = (r == c ? 1.0 : 0.0) - K[r] * H[c];
  matmul(A, P, AP, 0);
  matmul(AP, A, Q, 1);
  for (r = 0; r < NX; ++r)
    for (c = 0; c < NX; ++c) Q[r * NX + c] += K[r] * K[c] * R;
  for (r = 0; r < NX; ++r)
    for (c = 0; c < NX; ++c) P[r * NX + c] = 0.5 * (Q[r * NX + c] + Q[c * NX + r]);
}

/* (f, F P F' + Q_slow dt, U): U the covariance a unit walk of the current adds (ekf.py
 * _predict_parts: U = g g'/3 + (g e' + e g')/2 + e e') */
static void predict_parts(ems_ekf *e, double dt_s, double *f, double *Pp, double *U) {
  double F[NX * NX], FP[NX * NX], g[NX], q[NX];
  int r, c;
  model_step(e, e->x, dt_s, f, F);
  for (r = 0; r < NX; ++r) g[r] = F[r * NX + II];
  g[II] = 0.0;
  q[0] = NZ(SOC_WALK_PCT2_PER_S) * dt_s;
  for (r = 1; r <= NRC; ++r) q[r] = NZ(RC_WALK_V2_PER_S) * dt_s;
  q[IR] = NZ(R0_SCALE_WALK_PER_S) * dt_s;
  q[IQ] = NZ(CAPACITY_WALK_PER_S) * dt_s;
  q[IB] = NZ(BIAS_WALK_A2_PER_S) * dt_s;
  q[II] = 0.0;
  matmul(F, e->P, FP, 0);
  matmul(FP, F, Pp, 1);
  for (r = 0; r < NX; ++r) {
    Pp[r * NX + r] += q[r];
    for (c = 0; c < NX; ++c) {
      double er = r == II ? 1.0 : 0.0, ec = c == II ? 1.0 : 0.0;
      U[r * NX + c] = g[r] * g[c] / 3.0 + 0.5 * (g[r] * ec + er * g[c]) + er * ec;
    }
  }
}

/* the current's walk variance over this interval by covariance matching (ekf.py
 * _current_walk_a2) */
static double current_walk_a2(ems_ekf *e, double nu_a, double base_a2, double dt_s) {
  double excess = nu_a * nu_a - base_a2, walk;
  if (dt_s > 0) {
    double a = exp(-dt_s / NZ(CURRENT_WALK_TIME_S));
    double rate = a * e->walk_a2_per_s + (1 - a) * excess / dt_s;
    e->walk_a2_per_s = NZ(CURRENT_WALK_MIN_A2_PER_S) > rate ? NZ(CURRENT_WALK_MIN_A2_PER_S) : rate;
  }
  walk = e->walk_a2_per_s * dt_s;
  if (nu_a * nu_a > EMS_EKF_CURRENT_STEP_GATE * EMS_EKF_CURRENT_STEP_GATE * (base_a2 + walk))
    return excess > walk ? excess : walk; /* a step of the current, not of the bias */
  return walk;
}

/* whether the measured current varied by more than EXCITATION_A rms (ekf.py _excited) */
static int excited(ems_ekf *e, double current_a, double var_noise_a2, double dt_s) {
  double a, d;
  if (!e->have_i_mean) {
    e->i_mean_a = current_a;
    e->i_var_a2 = 0.0;
    e->have_i_mean = 1;
  }
  a = exp(-(dt_s > 0.0 ? dt_s : 0.0) / EMS_EKF_EXCITATION_TIME_S);
  d = current_a - e->i_mean_a;
  e->i_mean_a += (1 - a) * d;
  e->i_var_a2 = a * (e->i_var_a2 + (1 - a) * d * d);
  return e->i_var_a2 - var_noise_a2 > EMS_EKF_EXCITATION_A * EMS_EKF_EXCITATION_A;
}

/* SOC [%] whose open-circuit pack voltage is v (np.interp on the OCV table) */
static double soc_at_rest_pct(const ems_ekf *e, double v) {
  const double *xp = e->ocv_v;
  int lo = 0, hi = EMS_EKF_GRID - 1;
  double slope, res;
  if (v != v) return v;
  if (v < xp[0]) return 0.0;
  if (v > xp[EMS_EKF_GRID - 1]) return 100.0;
  if (v == xp[EMS_EKF_GRID - 1]) return 100.0;
  while (hi - lo > 1) { /* the last lo with xp[lo] <= v */
    int mid = (lo + hi) / 2;
    if (xp[mid] <= v)
      lo = mid;
    else
      hi = mid;
  }
  if (xp[lo] == v) return EMS_EKF_GRID_SOC(lo);
  slope = (EMS_EKF_GRID_SOC(lo + 1) - EMS_EKF_GRID_SOC(lo)) / (xp[lo + 1] - xp[lo]);
  res = slope * (v - xp[lo]) + EMS_EKF_GRID_SOC(lo);
  return res;
}

void ems_ekf_init(ems_ekf *e, const double *p, const double *noise, double r0_pack_ohm,
                  double initial_soc_pct, const double *ocv_v) {
  int k;
  double n_s;
  memset(e, 0, sizeof(*e));
  memcpy(e->p, p, sizeof(e->p));
  memcpy(e->noise, noise, sizeof(e->noise));
  e->r0_pack_ohm = r0_pack_ohm;
  e->initial_soc_pct = initial_soc_pct;
  e->walk_a2_per_s = NZ(CURRENT_WALK_MIN_A2_PER_S);
  n_s = e->p[EMS_EKF_P_CELLS_SERIES];
  for (k = 0; k < EMS_EKF_GRID; ++k) {
    double v = ocv_v ? ocv_v[k] : n_s * model_ocv_cell(e, EMS_EKF_GRID_SOC(k));
    e->ocv_v[k] = (k > 0 && e->ocv_v[k - 1] > v) ? e->ocv_v[k - 1] : v; /* running max */
  }
}

static void start(ems_ekf *e, double voltage_v, double current_a) {
  double soc0 = e->initial_soc_pct, n_p = e->p[EMS_EKF_P_CELLS_PARALLEL];
  int k;
  if (soc0 != soc0) soc0 = soc_at_rest_pct(e, voltage_v + e->r0_pack_ohm * current_a);
  memset(e->x, 0, sizeof(e->x));
  memset(e->P, 0, sizeof(e->P));
  e->x[0] = clamp(soc0, 0.0, 100.0);
  e->x[IR] = 1.0;
  e->x[IQ] = 1.0;
  e->x[II] = current_a;
  e->P[0] = NZ(INITIAL_SOC_STD_PCT) * NZ(INITIAL_SOC_STD_PCT);
  for (k = 1; k <= NRC; ++k) {
    /* at rest, uncertain by half the steady state I R_i (a log that starts under load) */
    double r = e->p[EMS_EKF_P_RC1_R_OHM + (k - 1) * EMS_EKF_P_RC_STRIDE];
    double half = 0.5 * current_a / n_p * r;
    e->P[k * NX + k] = NZ(INITIAL_RC_STD_V) * NZ(INITIAL_RC_STD_V) + half * half;
  }
  e->P[IR * NX + IR] = NZ(INITIAL_R0_SCALE_STD) * NZ(INITIAL_R0_SCALE_STD);
  e->P[IQ * NX + IQ] = NZ(CAPACITY_UNCERTAINTY) * NZ(CAPACITY_UNCERTAINTY);
  e->P[IB * NX + IB] = NZ(INITIAL_BIAS_STD_A) * NZ(INITIAL_BIAS_STD_A);
  e->P[II * NX + II] = EMS_EKF_INITIAL_CURRENT_STD_A * EMS_EKF_INITIAL_CURRENT_STD_A;
  e->started = 1;
}

static void estimate(ems_ekf *e, const double *x, const double *P, double t_s, double y,
                     double S, ems_ekf_estimate *out) {
  double n_s = e->p[EMS_EKF_P_CELLS_SERIES], sum_rc = 0.0;
  int k;
  for (k = 1; k <= NRC; ++k) sum_rc += x[k];
  out->t_s = t_s;
  out->soc_pct = x[0];
  out->soc_std_pct = sqrt(P[0] > 0.0 ? P[0] : 0.0);
  out->r0_scale = x[IR];
  out->capacity_scale = x[IQ];
  out->current_bias_a = x[IB];
  out->innovation_v = y;
  out->innovation_std_v = S == S ? sqrt(S) : NAN;
  out->nis = S == S ? y * y / S : NAN;
  out->resting_voltage_v = n_s * model_ocv_cell(e, x[0]) - n_s * sum_rc;
  memcpy(out->x, x, sizeof(out->x));
  memcpy(out->covariance, P, sizeof(out->covariance));
  out->accepted = 1;
  out->reason = EMS_EKF_TAKEN;
}

static void empty_estimate(double t_s, int reason, ems_ekf_estimate *out) {
  int k;
  out->t_s = t_s;
  out->soc_pct = out->soc_std_pct = out->r0_scale = out->capacity_scale = NAN;
  out->current_bias_a = 0.0;
  out->innovation_v = out->innovation_std_v = out->nis = out->resting_voltage_v = NAN;
  for (k = 0; k < NX; ++k) out->x[k] = NAN;
  for (k = 0; k < NX * NX; ++k) out->covariance[k] = NAN;
  out->accepted = 0;
  out->reason = reason;
}

/* the sample-order rule of energympc.estimation.common.SampleClock */
static int refuse(ems_ekf *e, double t_s, double voltage_v, double current_a) {
  int reason = EMS_EKF_TAKEN;
  if (!(isfinite(t_s) && isfinite(voltage_v) && isfinite(current_a)))
    reason = EMS_EKF_NON_FINITE;
  else if (e->started && t_s < e->t_s)
    reason = EMS_EKF_OUT_OF_ORDER;
  else if (e->started && t_s == e->t_s)
    reason = EMS_EKF_DUPLICATE;
  if (reason != EMS_EKF_TAKEN) e->rejected[reason]++;
  return reason;
}

/* the iterated correction with V: Gauss-Newton relinearised at each iterate (ekf.py _correct);
 * x_out, and K and H of the last linearisation */
static void correct(ems_ekf *e, const double *x, const double *P, double voltage_v, double R,
                    const double *keep, int iterations, double *x_out, double *K, double *H) {
  double xj[NX], x_new[NX], PH[NX], Hxx[NX * NX];
  int it, r, c;
  memcpy(xj, x, sizeof(xj));
  for (it = 0; it < iterations; ++it) {
    double h = model_measure(e, xj, H, Hxx), s = quad(P, H) + R, dot = 0.0;
    int done;
    for (r = 0; r < NX; ++r) {
      PH[r] = 0.0;
      for (c = 0; c < NX; ++c) PH[r] += P[r * NX + c] * H[c];
      K[r] = keep[r] * PH[r] / s;
    }
    for (c = 0; c < NX; ++c) dot += H[c] * (x[c] - xj[c]);
    for (r = 0; r < NX; ++r) x_new[r] = x[r] + K[r] * (voltage_v - h - dot);
    x_new[0] = clamp(x_new[0], 0.0, 100.0);
    done = fabs(x_new[0] - xj[0]) < EMS_EKF_SOC_SETTLED_PCT;
    memcpy(xj, x_new, sizeof(xj));
    if (done) break;
  }
  memcpy(x_out, xj, sizeof(xj));
}

int ems_ekf_update(ems_ekf *e, double t_s, double voltage_v, double current_a,
                   ems_ekf_estimate *out) {
  double x[NX], P[NX * NX], U[NX * NX], Hi[NX], keep[NX], K[NX], H[NX], Hxx[NX * NX];
  double HP[NX * NX], dt, Ri, Rv, R2, walk, s, nu, h, tr = 0.0, sq = 0.0, v_eff, y, S;
  int reason = refuse(e, t_s, voltage_v, current_a), r, c, far;
  if (reason != EMS_EKF_TAKEN) {
    if (!e->have_last) {
      empty_estimate(t_s, reason, out);
      return reason;
    }
    *out = e->last;
    out->t_s = t_s;
    out->accepted = 0;
    out->reason = reason;
    out->innovation_v = out->innovation_std_v = out->nis = NAN;
    return reason;
  }
  if (!e->started) {
    start(e, voltage_v, current_a);
    e->t_s = t_s;
  }
  dt = t_s - e->t_s;
  predict_parts(e, dt, x, P, U);
  /* I_m = I + b: linear, one exact step */
  for (r = 0; r < NX; ++r) {
    Hi[r] = (r == IB || r == II) ? 1.0 : 0.0;
    keep[r] = 1.0;
  }
  Ri = NZ(CURRENT_NOISE_A) * NZ(CURRENT_NOISE_A) +
       NZ(CURRENT_RESOLUTION_A) * NZ(CURRENT_RESOLUTION_A) / 12.0;
  nu = current_a - x[II] - x[IB];
  walk = current_walk_a2(e, nu, quad(P, Hi) + Ri, dt);
  for (r = 0; r < NX * NX; ++r) P[r] += walk * U[r];
  if (!excited(e, current_a, Ri, dt)) keep[IR] = 0.0; /* s_R a consider state */
  s = quad(P, Hi) + Ri;
  for (r = 0; r < NX; ++r) K[r] = keep[r] * (P[r * NX + IB] + P[r * NX + II]) / s;
  nu = current_a - x[II] - x[IB];
  for (r = 0; r < NX; ++r) x[r] += K[r] * nu;
  joseph(P, K, Hi, Ri);
  /* V = h(x), second order: the mean of h and the spread its curvature adds */
  Rv = NZ(VOLTAGE_NOISE_V) * NZ(VOLTAGE_NOISE_V) +
       NZ(VOLTAGE_RESOLUTION_V) * NZ(VOLTAGE_RESOLUTION_V) / 12.0;
  h = model_measure(e, x, H, Hxx);
  matmul(Hxx, P, HP, 0);
  for (r = 0; r < NX; ++r) tr += HP[r * NX + r];
  for (r = 0; r < NX; ++r)
    for (c = 0; c < NX; ++c) sq += HP[r * NX + c] * HP[c * NX + r];
  v_eff = voltage_v - 0.5 * tr;
  R2 = Rv + 0.5 * sq;
  y = v_eff - h;
  S = quad(P, H) + R2;
  far = P[0] > EMS_EKF_ITERATE_ABOVE_SOC_STD_PCT * EMS_EKF_ITERATE_ABOVE_SOC_STD_PCT ||
        y * y > EMS_EKF_ITERATE_ABOVE_NIS * S;
  correct(e, x, P, v_eff, R2, keep, far ? EMS_EKF_ITERATIONS : 1, e->x, K, H);
  joseph(P, K, H, R2);
  memcpy(e->P, P, sizeof(P));
  e->x[0] = clamp(e->x[0], 0.0, 100.0);
  e->x[IR] = clamp(e->x[IR], EMS_EKF_R0_SCALE_MIN, EMS_EKF_R0_SCALE_MAX);
  e->x[IQ] = clamp(e->x[IQ], EMS_EKF_CAPACITY_SCALE_MIN, EMS_EKF_CAPACITY_SCALE_MAX);
  e->t_s = t_s;
  estimate(e, e->x, e->P, t_s, y, S, &e->last);
  e->have_last = 1;
  *out = e->last;
  return EMS_EKF_TAKEN;
}

int ems_ekf_predict(ems_ekf *e, double t_s, ems_ekf_estimate *out) {
  double f[NX], P[NX * NX], U[NX * NX], dt;
  int r;
  if (!e->started) {
    empty_estimate(t_s, EMS_EKF_NO_SAMPLE, out);
    return EMS_EKF_NO_SAMPLE;
  }
  dt = t_s - e->t_s > 0.0 ? t_s - e->t_s : 0.0;
  predict_parts(e, dt, f, P, U);
  for (r = 0; r < NX * NX; ++r) P[r] += e->walk_a2_per_s * dt * U[r];
  estimate(e, f, P, t_s, NAN, NAN, out);
  return 0;
}
