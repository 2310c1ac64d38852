/* rti.c - the real-time iteration loop of energympc's embedded NMPC (see energympc_nmpc.h):
 * warm start by shifting the previous plan, the preparation/feedback split, the cold-start SQP
 * with its line search, the fallback input, status codes and timings. The QP is reached only
 * through energympc_qp.h. The same code runs on the vehicle (energympc export-c) and under
 * energympc's Python controller (ctypes binding, energympc/solvers/embedded.py). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "energympc_nmpc.h"
#include "energympc_qp.h"

#define NX EMS_NX
#define NU EMS_NU
#define NZ (EMS_NX + EMS_NU)
#define NN EMS_N
#define NWV EMS_NW

struct ems_nmpc {
  double P[EMS_NP];
  double x[NX];               /* measured state */
  double w[NWV], dw[NWV];     /* current iterate and QP step */
  double w0[NWV];             /* line search base point */
  double plan[NWV];           /* the stored plan (last successful step) */
  double ulo[NU], uhi[NU], u_init[NU], u0[NU];
  double opt[EMS_QP_NOPT];    /* QP options (EMS_QO_* of energympc_qp.h) */
  double out[3];              /* [J, energy used, ||defects||_1] at the last linearisation */
  double qpinfo[EMS_QP_NINFO];
  int act[NN * NU], act_plan[NN * NU];
  double lam[EMS_NG], lam_plan[EMS_NG];
  double t_now, t_plan, sqp_tol, max_plan_age, settle_m;
  double (*clock_ms)(void); /* the time hook (ems_set_clock); NULL: no timings */
  int have_plan, cold, prepared, prep_status, cold_iterations;
  int realtime_cold; /* a cold start is one Gauss-Newton step a period (ems_set_realtime_cold) */
  int warming;       /* the stored plan comes from a real-time cold start and has not settled */
  int flown;         /* a plan was stored since ems_reset: a cold start now is one in flight */
  int rt_cold;       /* this step is a real-time cold start */
  ems_info info;
  /* work of the generated ems_cost_terms */
  const double *ct_arg[EMS_CT_SZ_ARG + 1];
  double *ct_res[EMS_CT_SZ_RES + 1];
  long long ct_iw[EMS_CT_SZ_IW + 1];
  double ct_w[EMS_CT_SZ_W + 1];
  void *qp; /* QP memory, in the same block after this struct */
  void *own; /* the block, if ems_create allocated it */
};

static size_t head_size(void) { /* the struct, rounded up to 64 bytes */
  return (sizeof(struct ems_nmpc) + 63) / 64 * 64;
}

size_t ems_workspace_size(void) {
  size_t q = emsqp_size();
  return q ? head_size() + q : 0;
}

static double now_ms(const ems_nmpc *m) { return m->clock_ms ? m->clock_ms() : 0.0; }

ems_nmpc *ems_init(void *buffer, size_t size) {
  size_t need = ems_workspace_size();
  if (!buffer || !need || size < need || ((size_t)buffer % 8) != 0) return 0;
  memset(buffer, 0, need);
  ems_nmpc *m = (ems_nmpc *)buffer;
  m->qp = emsqp_init((char *)buffer + head_size());
  if (!m->qp) return 0;
  for (int i = 0; i < NU; ++i) m->ulo[i] = -1.0, m->uhi[i] = 1.0;
  m->opt[EMS_QO_ZMAX] = 0.0, m->opt[EMS_QO_EPS] = INFINITY, m->opt[EMS_QO_RESERVE] = -INFINITY;
  m->opt[EMS_QO_RHO] = 1e4, m->opt[EMS_QO_MAX_ITER] = 100, m->opt[EMS_QO_TOL] = 1e-9;
  m->opt[EMS_QO_REG] = 1e-8, m->opt[EMS_QO_VMIN] = -INFINITY, m->opt[EMS_QO_IMAX] = INFINITY;
  m->opt[EMS_QO_BATT_L1] = 1e4, m->opt[EMS_QO_BATT_L2] = 1e4;
  m->cold_iterations = 50, m->sqp_tol = 1e-6, m->max_plan_age = INFINITY;
  m->P[EMS_P_H] = 2.0 / NN;
  m->P[EMS_P_RHO] = 1e4;
  m->P[EMS_P_REG] = 1e-8;
  return m;
}

ems_nmpc *ems_create(void) {
  size_t n = ems_workspace_size();
  void *b = n ? calloc(1, n) : 0;
  ems_nmpc *m = b ? ems_init(b, n) : 0;
  if (!m) {
    free(b);
    return 0;
  }
  m->own = b;
  return m;
}

void ems_free(ems_nmpc *m) {
  if (m) free(m->own);
}

void ems_reset(ems_nmpc *m) {
  m->have_plan = 0;
  m->warming = m->flown = 0;
  m->prepared = 0;
  memset(m->act_plan, 0, sizeof(m->act_plan));
  memset(m->lam_plan, 0, sizeof(m->lam_plan));
  m->info.plan_valid = 0;
}

void ems_discard_plan(ems_nmpc *m) {
  int flown = m->flown;
  ems_reset(m);
  m->flown = flown; /* in flight: the next cold start is a real-time one when enabled */
}

/* ---- setters ------------------------------------------------------------------------------ */
static int all_finite(const double *v, int n) {
  for (int i = 0; i < n; ++i)
    if (!isfinite(v[i])) return 0;
  return 1;
}

/* P[offset, offset + n) changed: the QP's copies of RHO and REG follow it when they are in it
 * (REG floored at 1e-12 as energympc's Python side does) */
static void params_changed(ems_nmpc *m, int offset, int n) {
  if (offset <= EMS_P_RHO && EMS_P_RHO < offset + n) m->opt[EMS_QO_RHO] = m->P[EMS_P_RHO];
  if (offset <= EMS_P_REG && EMS_P_REG < offset + n)
    m->opt[EMS_QO_REG] = m->P[EMS_P_REG] > 1e-12 ? m->P[EMS_P_REG] : 1e-12;
  m->prepared = 0;
}

int ems_set_params(ems_nmpc *m, const double *P) {
  if (!all_finite(P, EMS_NP) || !(P[EMS_P_H] > 0)) return EMS_BAD_INPUT;
  memcpy(m->P, P, sizeof(m->P));
  params_changed(m, 0, EMS_NP);
  return EMS_OK;
}

int ems_set_param_block(ems_nmpc *m, int offset, int n, const double *values) {
  if (offset < 0 || n < 0 || offset + n > EMS_NP || !all_finite(values, n)) return EMS_BAD_INPUT;
  if (offset <= EMS_P_H && EMS_P_H < offset + n && !(values[EMS_P_H - offset] > 0))
    return EMS_BAD_INPUT;
  memcpy(m->P + offset, values, sizeof(double) * (size_t)n);
  params_changed(m, offset, n);
  return EMS_OK;
}

int ems_set_state(ems_nmpc *m, const double *x) {
  memcpy(m->x, x, sizeof(m->x)); /* non-finite values are reported by the step */
  return EMS_OK;
}

int ems_set_reference(ems_nmpc *m, const double *xref) {
  return ems_set_param_block(m, EMS_P_XREF, EMS_P_XREF_LEN, xref);
}

int ems_set_weights(ems_nmpc *m, const double *Q, const double *R, double mayer) {
  for (int i = 0; i < EMS_P_Q_LEN; ++i)
    if (!(Q[i] >= 0) || !isfinite(Q[i])) return EMS_BAD_INPUT;
  for (int i = 0; i < EMS_P_R_LEN; ++i)
    if (!(R[i] >= 0) || !isfinite(R[i])) return EMS_BAD_INPUT;
  if (!(mayer >= 0) || !isfinite(mayer)) return EMS_BAD_INPUT;
  memcpy(m->P + EMS_P_Q, Q, sizeof(double) * EMS_P_Q_LEN);
  memcpy(m->P + EMS_P_R, R, sizeof(double) * EMS_P_R_LEN);
  m->P[EMS_P_MAYER] = mayer;
  params_changed(m, EMS_P_Q, 0);
  return EMS_OK;
}

int ems_set_model_params(ems_nmpc *m, const double *p) {
  return ems_set_param_block(m, EMS_P_P, EMS_P_P_LEN, p);
}

int ems_set_input_bounds(ems_nmpc *m, const double *lo, const double *hi) {
  for (int i = 0; i < NU; ++i)
    if (!isfinite(lo[i]) || !isfinite(hi[i]) || lo[i] > hi[i]) return EMS_BAD_INPUT;
  memcpy(m->ulo, lo, sizeof(m->ulo));
  memcpy(m->uhi, hi, sizeof(m->uhi));
  return EMS_OK;
}

int ems_set_limits(ems_nmpc *m, double z_max, double energy_eps, double soc_reserve) {
  if (!isfinite(z_max) || isnan(energy_eps) || isnan(soc_reserve)) return EMS_BAD_INPUT;
  m->opt[EMS_QO_ZMAX] = z_max, m->opt[EMS_QO_EPS] = energy_eps;
  m->opt[EMS_QO_RESERVE] = soc_reserve;
  return EMS_OK;
}

int ems_set_battery_limits(ems_nmpc *m, double v_min_cell, double i_max, double l1, double l2) {
  if (isnan(v_min_cell) || isnan(i_max) || !(l1 >= 0) || !isfinite(l1) || !(l2 >= 0) ||
      !isfinite(l2))
    return EMS_BAD_INPUT;
  m->opt[EMS_QO_VMIN] = v_min_cell, m->opt[EMS_QO_IMAX] = i_max;
  m->opt[EMS_QO_BATT_L1] = l1, m->opt[EMS_QO_BATT_L2] = l2;
  return EMS_OK;
}

int ems_set_max_plan_age(ems_nmpc *m, double age_s) {
  if (!(age_s > 0)) return EMS_BAD_INPUT;
  m->max_plan_age = age_s;
  return EMS_OK;
}

void ems_set_clock(ems_nmpc *m, double (*clock_ms)(void)) { m->clock_ms = clock_ms; }

int ems_set_initial_input(ems_nmpc *m, const double *u) {
  if (!all_finite(u, NU)) return EMS_BAD_INPUT;
  memcpy(m->u_init, u, sizeof(m->u_init));
  return EMS_OK;
}

int ems_set_options(ems_nmpc *m, int cold_iterations, double tol) {
  if (cold_iterations < 1 || !(tol > 0)) return EMS_BAD_INPUT;
  m->cold_iterations = cold_iterations, m->sqp_tol = tol;
  return EMS_OK;
}

int ems_set_realtime_cold(ems_nmpc *m, int on, double settle_m) {
  if ((on != 0 && on != 1) || !(settle_m > 0)) return EMS_BAD_INPUT;
  m->realtime_cold = on, m->settle_m = settle_m;
  if (!on) m->warming = 0;
  return EMS_OK;
}

int ems_set_qp_options(ems_nmpc *m, int max_iter, double tol, double reg) {
  if (max_iter < 1 || !(tol > 0) || isnan(reg)) return EMS_BAD_INPUT;
  m->opt[EMS_QO_MAX_ITER] = max_iter, m->opt[EMS_QO_TOL] = tol, m->opt[EMS_QO_REG] = reg;
  return EMS_OK;
}

/* ---- warm start ----------------------------------------------------------------------------- */
static double clip(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* The stored plan moved to start at time t: node k of the new plan is at
 * t + k h = t_plan + (s + k) h, s = (t - t_plan) / h; states linearly interpolated between the
 * plan's nodes (clamped to its end), quaternion renormalised; inputs held (zero-order). */
static void shift_plan(ems_nmpc *m, double t) {
  const double h = m->P[EMS_P_H], s = (t - m->t_plan) / h;
  for (int k = 0; k <= NN; ++k) {
    double pos = clip(s + (double)k, 0.0, (double)NN);
    int i0 = (int)pos;
    if (i0 > NN - 1) i0 = NN - 1;
    double f = pos - (double)i0;
    const double *xa = m->plan + i0 * NZ, *xb = m->plan + (i0 + 1) * NZ;
    double *xs = m->w + k * NZ;
    for (int i = 0; i < NX; ++i) xs[i] = xa[i] * (1.0 - f) + xb[i] * f;
    double nq = 0;
    for (int i = EMS_IQ; i < EMS_IQ + 4; ++i) nq += xs[i] * xs[i];
    nq = sqrt(nq);
    for (int i = EMS_IQ; i < EMS_IQ + 4; ++i) xs[i] /= nq;
    if (k < NN) {
      int j = (int)(pos + 1e-9);
      if (j > NN - 1) j = NN - 1;
      memcpy(xs + NX, m->plan + j * NZ + NX, sizeof(double) * NU);
    }
  }
}

/* Input active set and row multipliers moved by round(elapsed / h) nodes (the input tail
 * repeats the last stage; the horizon-coupling multipliers are kept). */
static void shift_active(ems_nmpc *m, double t) {
  memcpy(m->act, m->act_plan, sizeof(m->act));
  memcpy(m->lam, m->lam_plan, sizeof(m->lam));
  double r = nearbyint((t - m->t_plan) / m->P[EMS_P_H]); /* half to even, as Python's round */
  if (!(r > 0)) return;
  int s = r < NN ? (int)r : NN;
  for (int k = 0; k < NN - s; ++k) memcpy(m->act + k * NU, m->act + (k + s) * NU, sizeof(int) * NU);
  for (int k = NN - s; k < NN; ++k)
    for (int i = 0; i < NU; ++i) m->act[k * NU + i] = s < NN ? m->act_plan[(NN - 1) * NU + i] : 0;
  emsqp_shift_duals(m->lam, s);
}

static void cold_guess(ems_nmpc *m) {
  for (int k = 0; k <= NN; ++k) {
    memcpy(m->w + k * NZ, m->x, sizeof(m->x));
    if (k < NN) memcpy(m->w + k * NZ + NX, m->u_init, sizeof(m->u_init));
  }
  memset(m->act, 0, sizeof(m->act));
  memset(m->lam, 0, sizeof(m->lam));
}

/* the input to apply when the step failed: the stored plan's input for time t (the initial
 * input if there is no plan or it is not finite), clipped */
static void fallback_u0(ems_nmpc *m) {
  const double *u = m->u_init;
  if (m->have_plan && !m->warming && m->t_now - m->t_plan <= m->max_plan_age) {
    double r = (m->t_now - m->t_plan) / m->P[EMS_P_H];
    r = r > 0 ? r : 0;
    r = r < NN - 1 ? r : NN - 1;
    const double *up = m->plan + (int)r * NZ + NX;
    if (all_finite(up, NU)) u = up;
  }
  for (int i = 0; i < NU; ++i) m->u0[i] = clip(u[i], m->ulo[i], m->uhi[i]);
}

/* ---- the real-time iteration ------------------------------------------------------------- */
int ems_prepare(ems_nmpc *m, double t) {
  double t0 = now_ms(m);
  m->t_now = t;
  if (m->have_plan && !(t - m->t_plan <= m->max_plan_age)) m->have_plan = 0; /* too old */
  m->cold = !m->have_plan;
  m->rt_cold = m->cold && m->realtime_cold && m->flown;
  if (m->cold) {
    cold_guess(m);
  } else {
    shift_plan(m, t);
    shift_active(m, t);
  }
  m->prep_status = EMS_OK;
  if (!all_finite(m->w, NWV)) m->prep_status = EMS_NONFINITE;
  if (m->prep_status == EMS_OK) m->prep_status = emsqp_linearize(m->qp, m->w, m->P, m->out);
  m->prepared = 1;
  m->info.prep_ms = now_ms(m) - t0;
  m->info.feedback_ms = 0;
  m->info.cold_start = m->cold;
  return m->prep_status;
}

static double merit(const ems_nmpc *m, double sigma) {
  /* J + sigma ||defects||_1 + the soft rows' penalty (energy, reserve, voltage, current) */
  return m->out[0] + sigma * m->out[2] + emsqp_penalty(m->qp, m->w, m->opt);
}

static double max_abs(const double *v, int n) {
  double s = 0;
  for (int i = 0; i < n; ++i) s = fabs(v[i]) > s ? fabs(v[i]) : s;
  return s;
}

static void qp_info(ems_nmpc *m) {
  m->info.qp_iterations += (int)m->qpinfo[EMS_QI_ITER];
  m->info.qp_dual_iterations += (int)m->qpinfo[EMS_QI_DUAL];
  m->info.factorizations += (int)m->qpinfo[EMS_QI_FACT];
  m->info.slack_v = m->qpinfo[EMS_QI_SLACK_V];
  m->info.slack_i = m->qpinfo[EMS_QI_SLACK_I];
  m->info.slack_e = m->qpinfo[EMS_QI_SLACK_E];
  m->info.slack_r = m->qpinfo[EMS_QI_SLACK_R];
  m->info.v_cell_plan = m->qpinfo[EMS_QI_VMIN_PLAN];
}

/* Near the optimum the merit stalls before the step meets tol (Gauss-Newton contracts linearly
 * here; the steps bounce at 1e-6, and what is left to gain, 1e-10 of the merit, is below the
 * second-order growth of the defects along the step and the rounding of 25 stages' sums): a
 * full step below STALL_STEPS tol that changes the merit by at most STALL_MERIT relative (the
 * QP's own tolerance) is convergence, not a failed line search */
#define STALL_STEPS 100.0
#define STALL_MERIT 1e-9
static int stalled(double step, double tol, double phi0, double phi1) {
  double scale = fabs(phi0) > 1.0 ? fabs(phi0) : 1.0;
  return step <= STALL_STEPS * tol && fabs(phi1 - phi0) <= STALL_MERIT * scale;
}

/* Gauss-Newton SQP from the cold guess: backtracking on the L1 merit function (non-increase;
 * a relative Armijo margin stalls at the rounding level near the optimum), sigma grown to
 * 1.5 max |lambda|; stops when the full step is below tol (then takes it). A QP failure stops
 * it with the QP's status; 16 halvings without a non-increase stop it with EMS_LINE_SEARCH, or
 * EMS_OK when it stalled at the rounding level (stalled). */
static int cold_sqp(ems_nmpc *m, double *prep_ms) {
  int status = EMS_MAX_ITER, bad = m->prep_status != EMS_OK, it;
  double sigma = 1.0;
  for (it = 1; it <= m->cold_iterations; ++it) {
    if (bad) {
      status = EMS_NONFINITE;
      break;
    }
    int flag = emsqp_solve(m->qp, m->w, m->x, m->ulo, m->uhi, m->opt, m->act, m->lam, m->dw,
                           m->qpinfo);
    qp_info(m);
    m->info.qp_status = flag;
    if (flag) {
      status = flag;
      break;
    }
    double step = max_abs(m->dw, NWV);
    m->info.step = step;
    if (step < m->sqp_tol) {
      for (int i = 0; i < NWV; ++i) m->w[i] += m->dw[i];
      double t0 = now_ms(m);
      bad = emsqp_linearize(m->qp, m->w, m->P, m->out) != EMS_OK;
      *prep_ms += now_ms(m) - t0;
      status = bad ? EMS_NONFINITE : EMS_OK;
      break;
    }
    if (1.5 * m->qpinfo[EMS_QI_LAM_DYN] > sigma) sigma = 1.5 * m->qpinfo[EMS_QI_LAM_DYN];
    double t0 = now_ms(m);
    memcpy(m->w0, m->w, sizeof(m->w0));
    double phi0 = merit(m, sigma), phi1 = NAN, alpha = 1.0;
    int accepted = 0;
    for (int ls = 0; ls < 16; ++ls) {
      for (int i = 0; i < NWV; ++i) m->w[i] = m->w0[i] + alpha * m->dw[i];
      bad = emsqp_linearize(m->qp, m->w, m->P, m->out) != EMS_OK;
      double phi = bad ? NAN : merit(m, sigma);
      if (ls == 0) phi1 = phi;
      if (!bad && phi <= phi0 + 1e-13 * fabs(phi0)) {
        accepted = 1;
        break;
      }
      alpha *= 0.5;
    }
    *prep_ms += now_ms(m) - t0;
    if (!accepted) { /* back to the last accepted iterate */
      memcpy(m->w, m->w0, sizeof(m->w0));
      bad = emsqp_linearize(m->qp, m->w, m->P, m->out) != EMS_OK;
      /* converged at the rounding level (EMS_OK), or a failed line search, said so */
      status = stalled(step, m->sqp_tol, phi0, phi1) ? EMS_OK : EMS_LINE_SEARCH;
      break;
    }
  }
  m->info.iterations = it > m->cold_iterations ? m->cold_iterations : it;
  return status;
}

/* Largest position change [m] the step made to the plan's nodes 1..N: the new plan against the
 * previous one shifted to the same times (node 0 moves to the measured state: that is the
 * prediction's error, not the plan's) */
static double position_step(const ems_nmpc *m) {
  double s = 0;
  for (int k = 1; k <= NN; ++k)
    for (int i = EMS_IP; i < EMS_IP + 3; ++i) {
      double d = fabs(m->dw[k * NZ + i]);
      s = d > s ? d : s;
    }
  return s;
}

/* The fly/do-not-fly policy (the one place it is written): a converged step, or a cold start
 * that stopped at its SQP iteration cap or at a failed line search with every QP converged:
 * its iterate is the last one the line search accepted (the best the SQP has; near the optimum
 * the merit stalls at the rounding level). Never a failed QP or a non-finite plan. */
static int flyable(const ems_nmpc *m, int status) {
  return status == EMS_OK || (m->cold && (status == EMS_MAX_ITER || status == EMS_LINE_SEARCH));
}

int ems_feedback(ems_nmpc *m) {
  double t0 = now_ms(m), extra_prep = 0;
  int status;
  if (!m->prepared) return EMS_BAD_INPUT; /* ems_prepare first */
  m->prepared = 0;
  m->info.qp_status = EMS_OK;
  m->info.iterations = 0;
  m->info.qp_iterations = m->info.qp_dual_iterations = m->info.factorizations = 0;
  m->info.slack_v = m->info.slack_i = m->info.slack_e = m->info.slack_r = 0;
  m->info.v_cell_plan = NAN;
  if (!all_finite(m->x, NX)) {
    status = EMS_NONFINITE;
  } else if (m->cold && !m->rt_cold) {
    status = cold_sqp(m, &extra_prep);
  } else if (m->prep_status != EMS_OK) {
    status = m->prep_status;
  } else { /* one real-time iteration: the full Gauss-Newton step */
    status = emsqp_solve(m->qp, m->w, m->x, m->ulo, m->uhi, m->opt, m->act, m->lam, m->dw,
                         m->qpinfo);
    qp_info(m);
    m->info.qp_status = status;
    m->info.iterations = 1;
    if (status == EMS_OK) {
      for (int i = 0; i < NWV; ++i) m->w[i] += m->dw[i];
      m->info.step = max_abs(m->dw, NWV);
    }
  }
  if (status == EMS_OK && (m->rt_cold || m->warming)) {
    /* a real-time cold start: its iterates are kept (shifted like plans) but flown only once
     * a step from the previous one moves the plan's positions by at most settle_m */
    m->warming = m->cold || position_step(m) > m->settle_m;
    if (m->warming) status = EMS_WARMING;
  }
  int fly = flyable(m, status), keep = fly || status == EMS_WARMING;
  if (keep && !all_finite(m->w, NWV)) status = EMS_NONFINITE, fly = keep = m->warming = 0;
  if (keep) {
    memcpy(m->plan, m->w, sizeof(m->plan));
    memcpy(m->act_plan, m->act, sizeof(m->act));
    memcpy(m->lam_plan, m->lam, sizeof(m->lam));
    m->t_plan = m->t_now;
    m->have_plan = m->flown = 1;
  }
  if (fly) {
    for (int i = 0; i < NU; ++i) m->u0[i] = clip(m->plan[NX + i], m->ulo[i], m->uhi[i]);
  } else {
    fallback_u0(m);
  }
  m->info.status = status;
  m->info.fly = fly;
  m->info.cost = m->out[0];
  m->info.energy = m->out[1];
  m->info.plan_valid = m->have_plan && m->t_now - m->t_plan <= m->max_plan_age;
  m->info.t_plan = m->t_plan;
  m->info.plan_age_s = m->have_plan ? m->t_now - m->t_plan : INFINITY;
  m->info.prep_ms += extra_prep;
  m->info.feedback_ms = now_ms(m) - t0 - extra_prep;
  return status;
}

int ems_step(ems_nmpc *m, double t) {
  ems_prepare(m, t);
  return ems_feedback(m);
}

int ems_step_measured(ems_nmpc *m, double t, const double *x, const double *xref) {
  ems_set_state(m, x);
  if (xref && ems_set_reference(m, xref) != EMS_OK) {
    m->t_now = t; /* a bad reference: report it, fly the fallback */
    m->prepared = 0;
    fallback_u0(m);
    m->info.status = EMS_BAD_INPUT;
    m->info.fly = 0;
    m->info.plan_valid = m->have_plan && t - m->t_plan <= m->max_plan_age;
    m->info.plan_age_s = m->have_plan ? t - m->t_plan : INFINITY;
    return EMS_BAD_INPUT;
  }
  return ems_step(m, t);
}

int ems_cost_terms(const double **arg, double **res, long long *iw, double *w, int mem);

int ems_plan_cost_terms(ems_nmpc *m, double *out) {
  if (!m->have_plan) return EMS_BAD_INPUT;
  m->ct_arg[0] = m->plan, m->ct_arg[1] = m->P;
  m->ct_res[0] = out, m->ct_res[1] = out + 1;
  if (ems_cost_terms(m->ct_arg, m->ct_res, m->ct_iw, m->ct_w, 0)) return EMS_NONFINITE;
  return isfinite(out[0]) && isfinite(out[1]) ? EMS_OK : EMS_NONFINITE;
}

/* ---- getters ---------------------------------------------------------------------------- */
void ems_get_u0(const ems_nmpc *m, double *u) { memcpy(u, m->u0, sizeof(m->u0)); }
void ems_get_plan(const ems_nmpc *m, double *w) { memcpy(w, m->plan, sizeof(m->plan)); }
const double *ems_plan(const ems_nmpc *m) { return m->plan; }
const double *ems_iterate(const ems_nmpc *m) { return m->w; }
void ems_get_info(const ems_nmpc *m, ems_info *info) { *info = m->info; }
const double *ems_params(const ems_nmpc *m) { return m->P; }
const double *ems_u0(const ems_nmpc *m) { return m->u0; }
const ems_info *ems_last_info(const ems_nmpc *m) { return &m->info; }
