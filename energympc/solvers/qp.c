/* qp.c - the Gauss-Newton QP of the multiple-shooting OCP (energympc_qp.h): the CasADi-generated
 * linearisation ems_lin at the iterate w, and the rows the OCP poses on it for riccati.c:
 *   ground      p_d,k <= z_max, nodes 1..N                               (state bound, hard)
 *   voltage     V_cell(x_k, u_k) >= v_min, nodes 0..N-1, linearised       (stage row 0, soft)
 *   current     I(x_k, u_k) <= i_max, nodes 0..N-1, linearised            (stage row 1, soft)
 *   reserve     SOC_N >= reserve                                           (stage row 2, soft)
 *   energy      energy used over the horizon <= eps, linearised            (coupling row, soft)
 * The voltage and current rows use the pack output of the one model (ems_lin's V, dV, I, dI):
 * the battery limits are imposed on the predicted states, not as a throttle cap. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "energympc_nmpc.h"
#include "energympc_qp.h"

#define NX EMS_NX
#define NU EMS_NU
#define NZ (NX + NU)
#define NN EMS_N
#define NWV (NN * NZ + NX)

typedef struct {
  /* linearisation (ems_lin's outputs, in its order) */
  double b[NN][NX], A[NN][NX * NX], B[NN][NX * NU], g[NN][NZ], H[NN][NZ * NZ], dE[NN][NZ];
  double gN[NX], HN[NX * NX], E_tot, J, V[NN], dV[NN][NZ], I[NN], dI[NN][NZ];
  /* the QP's rows and bounds at the iterate (delta form) */
  double x0[NX], xlo[NN + 1][NX], xhi[NN + 1][NX], ulo[NN][NU], uhi[NN][NU];
  double C[NN + 1][EMS_QR][NZ], rlo[NN + 1][EMS_QR], rhi[NN + 1][EMS_QR];
  double rl1[NN + 1][EMS_QR], rl2[NN + 1][EMS_QR];
  double Cc[EMS_QC][NWV], clo[EMS_QC], chi[EMS_QC], cl1[EMS_QC], cl2[EMS_QC];
  double slack[EMS_NG];
  emsr_data data;
  void *solver; /* riccati.c's memory, after the CasADi work */
  const double *arg[64];
  double *res[64];
  long long iw[4096];
  double *w;
} QMem;

int ems_lin(const double **arg, double **res, long long *iw, double *w, int mem);
int ems_lin_work(long long *sz_arg, long long *sz_res, long long *sz_iw, long long *sz_w);

static size_t casadi_work(void) {
  long long a, r, i, w;
  ems_lin_work(&a, &r, &i, &w);
  if (a > 64 || r > 64 || i > 4096) return 0;
  return (size_t)w + 1;
}

static size_t align8(size_t n) { return (n + 7) / 8 * 8; }

size_t emsqp_size(void) {
  size_t nw = casadi_work();
  return nw ? align8(sizeof(QMem)) + nw * sizeof(double) + align8(emsr_size()) : 0;
}

void *emsqp_init(void *buffer) {
  QMem *m = (QMem *)buffer;
  size_t nw = casadi_work();
  if (!m || !nw) return 0;
  m->w = (double *)((char *)buffer + align8(sizeof(QMem)));
  m->solver = emsr_init((char *)m->w + nw * sizeof(double));
  emsr_data *d = &m->data;
  d->A = &m->A[0][0], d->B = &m->B[0][0], d->b = &m->b[0][0], d->H = &m->H[0][0];
  d->g = &m->g[0][0], d->HN = m->HN, d->gN = m->gN, d->x0 = m->x0;
  d->xlo = &m->xlo[0][0], d->xhi = &m->xhi[0][0], d->ulo = &m->ulo[0][0], d->uhi = &m->uhi[0][0];
  d->C = &m->C[0][0][0], d->rlo = &m->rlo[0][0], d->rhi = &m->rhi[0][0];
  d->rl1 = &m->rl1[0][0], d->rl2 = &m->rl2[0][0];
  d->Cc = &m->Cc[0][0], d->clo = m->clo, d->chi = m->chi, d->cl1 = m->cl1, d->cl2 = m->cl2;
  /* fixed parts: no state bounds but the ground, the reserve row picks SOC_N */
  for (int k = 0; k <= NN; ++k)
    for (int i = 0; i < NX; ++i) m->xlo[k][i] = -INFINITY, m->xhi[k][i] = INFINITY;
  for (int k = 0; k <= NN; ++k)
    for (int r = 0; r < EMS_QR; ++r) m->rlo[k][r] = -INFINITY, m->rhi[k][r] = INFINITY;
  m->C[NN][2][EMS_ISOC] = 1.0;
  return m;
}

void *emsqp_create(void) {
  size_t n = emsqp_size();
  void *b = n ? calloc(1, n) : 0;
  return b ? emsqp_init(b) : 0;
}

void emsqp_free(void *mm) { free(mm); }

int emsqp_linearize(void *mm, const double *w, const double *P, double *out) {
  QMem *m = (QMem *)mm;
  double *res[14] = {&m->b[0][0], &m->A[0][0], &m->B[0][0], &m->g[0][0], &m->H[0][0],
                     &m->dE[0][0], m->gN, m->HN, &m->E_tot, &m->J, m->V, &m->dV[0][0],
                     m->I, &m->dI[0][0]};
  m->arg[0] = w;
  m->arg[1] = P;
  for (int i = 0; i < 14; ++i) m->res[i] = res[i];
  int flag = ems_lin(m->arg, m->res, m->iw, m->w, 0);
  double l1 = 0;
  for (int k = 0; k < NN; ++k)
    for (int i = 0; i < NX; ++i) l1 += fabs(m->b[k][i]);
  out[0] = m->J;
  out[1] = m->E_tot;
  out[2] = l1; /* ||defects||_1, for the SQP merit function */
  if (flag) return EMS_NONFINITE;
  return isfinite(m->J) && isfinite(m->E_tot) && isfinite(l1) ? EMS_OK : EMS_NONFINITE;
}

static double pos(double v) { return v > 0 ? v : 0.0; }

static int limit(double v) { return fabs(v) < EMS_NO_LIMIT; }

double emsqp_penalty(const void *mm, const double *w, const double *opt) {
  const QMem *m = (const QMem *)mm;
  double rho = opt[EMS_QO_RHO], pen = 0;
  if (limit(opt[EMS_QO_EPS])) pen += rho * pos(m->E_tot - opt[EMS_QO_EPS]);
  if (limit(opt[EMS_QO_RESERVE])) pen += rho * pos(opt[EMS_QO_RESERVE] - w[NN * NZ + EMS_ISOC]);
  double a = opt[EMS_QO_BATT_L1], b = opt[EMS_QO_BATT_L2];
  for (int k = 0; k < NN; ++k) {
    double sv = limit(opt[EMS_QO_VMIN]) ? pos(opt[EMS_QO_VMIN] - m->V[k]) : 0.0;
    double si = limit(opt[EMS_QO_IMAX]) ? pos(m->I[k] - opt[EMS_QO_IMAX]) : 0.0;
    pen += a * (sv + si) + 0.5 * b * (sv * sv + si * si);
  }
  return pen;
}

/* the rows and bounds of the QP at w (delta form) */
static void pose(QMem *m, const double *w, const double *x0, const double *ulo,
                 const double *uhi, const double *opt) {
  const double zmax = opt[EMS_QO_ZMAX], vmin = opt[EMS_QO_VMIN], imax = opt[EMS_QO_IMAX];
  const double rho = opt[EMS_QO_RHO], bl1 = opt[EMS_QO_BATT_L1], bl2 = opt[EMS_QO_BATT_L2];
  for (int i = 0; i < NX; ++i) m->x0[i] = x0[i] - w[i];
  for (int k = 1; k <= NN; ++k)
    m->xhi[k][EMS_IZ] = limit(zmax) ? zmax - w[k * NZ + EMS_IZ] : INFINITY;
  for (int k = 0; k < NN; ++k) {
    for (int i = 0; i < NU; ++i) {
      double u = w[k * NZ + NX + i];
      m->ulo[k][i] = limit(ulo[i]) ? ulo[i] - u : -INFINITY;
      m->uhi[k][i] = limit(uhi[i]) ? uhi[i] - u : INFINITY;
    }
    memcpy(m->C[k][0], m->dV[k], sizeof(m->dV[k]));
    memcpy(m->C[k][1], m->dI[k], sizeof(m->dI[k]));
    m->rlo[k][0] = limit(vmin) ? vmin - m->V[k] : -INFINITY;
    m->rhi[k][1] = limit(imax) ? imax - m->I[k] : INFINITY;
    m->rl1[k][0] = m->rl1[k][1] = bl1;
    m->rl2[k][0] = m->rl2[k][1] = bl2;
  }
  m->rlo[NN][2] = limit(opt[EMS_QO_RESERVE]) ? opt[EMS_QO_RESERVE] - w[NN * NZ + EMS_ISOC]
                                             : -INFINITY;
  m->rl1[NN][2] = rho, m->rl2[NN][2] = 0;
  memcpy(m->Cc[0], &m->dE[0][0], sizeof(m->dE));
  m->clo[0] = -INFINITY;
  m->chi[0] = limit(opt[EMS_QO_EPS]) ? opt[EMS_QO_EPS] - m->E_tot : INFINITY;
  m->cl1[0] = rho, m->cl2[0] = 0;
}

int emsqp_solve(void *mm, const double *w, const double *x0, const double *ulo,
                const double *uhi, const double *opt, int *act, double *lam, double *dw,
                double *info) {
  QMem *m = (QMem *)mm;
  double ri[EMSR_NINFO];
  pose(m, w, x0, ulo, uhi, opt);
  emsr_opts o = {(int)opt[EMS_QO_MAX_ITER], 4 * EMS_NA_MAX, opt[EMS_QO_TOL], opt[EMS_QO_REG]};
  emsr_sol s = {dw, lam, m->slack, act};
  int st = emsr_solve(m->solver, &m->data, &o, &s, ri);
  double sv = 0, si = 0, vlow = INFINITY;
  int ng = 0;
  for (int k = 0; k < NN; ++k) {
    double a = m->slack[emsr_row_index(1, k, 0, 1)], c = m->slack[emsr_row_index(1, k, 1, 0)];
    sv = a > sv ? a : sv, si = c > si ? c : si;
    double v = m->V[k];
    for (int i = 0; i < NZ; ++i) v += m->dV[k][i] * dw[k * NZ + i];
    vlow = v < vlow ? v : vlow;
    ng += lam[emsr_row_index(0, k + 1, EMS_IZ, 0)] > 0;
  }
  info[EMS_QI_ITER] = ri[0], info[EMS_QI_DUAL] = ri[1], info[EMS_QI_LAM_DYN] = ri[3];
  info[EMS_QI_OBJ] = ri[4], info[EMS_QI_FACT] = ri[6], info[EMS_QI_GROUND] = ng;
  info[EMS_QI_LAM_E] = lam[emsr_row_index(2, 0, 0, 0)];
  info[EMS_QI_LAM_R] = lam[emsr_row_index(1, NN, 2, 1)];
  info[EMS_QI_SLACK_V] = sv, info[EMS_QI_SLACK_I] = si;
  info[EMS_QI_SLACK_E] = m->slack[emsr_row_index(2, 0, 0, 0)];
  info[EMS_QI_SLACK_R] = m->slack[emsr_row_index(1, NN, 2, 1)];
  info[EMS_QI_VMIN_PLAN] = st == EMS_OK ? vlow : NAN;
  return st;
}

void emsqp_shift_duals(double *lam, int s) { emsr_shift_duals(lam, s); }

int emsqp_n_duals(void) { return EMS_NG; }

void emsqp_costates(void *mm, double *out) { emsr_costates(((QMem *)mm)->solver, out); }

void emsqp_slacks(const void *mm, double *out) {
  memcpy(out, ((const QMem *)mm)->slack, sizeof(((const QMem *)mm)->slack));
}

void emsqp_add_hessian(void *mm, const double *Hadd) {
  QMem *m = (QMem *)mm;
  for (int k = 0; k < NN; ++k)
    for (int i = 0; i < NZ * NZ; ++i) m->H[k][i] += Hadd[k * NZ * NZ + i];
}
