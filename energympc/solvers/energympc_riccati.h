/* energympc_riccati.h - the QP that flies: a structure-exploiting OCP-QP solver (riccati.c).
 *
 * In delta form around the SQP iterate, z_k = (dx_k, du_k), k = 0..N-1, and dx_N:
 *   min  sum_k 1/2 z_k' H_k z_k + g_k' z_k + 1/2 dx_N' H_N dx_N + g_N' dx_N + slack costs
 *   s.t. dx_{k+1} = A_k dx_k + B_k du_k + b_k,   dx_0 = x0 (given),
 *        xlo_k <= dx_k <= xhi_k (k = 1..N, any state),  ulo_k <= du_k <= uhi_k (any input),
 *        rlo_kr <= C_kr' z_k <= rhi_kr  (EMS_QR stage rows per node; node N: x part only),
 *        clo_c <= sum_k Cc_ck' z_k + CcN_c' dx_N <= chi_c  (EMS_QC horizon-coupling rows).
 * Rows and coupling rows may be soft: a side violated by s >= 0 costs l1 s + 1/2 l2 s^2
 * (l1 = +INFINITY and l2 = 0: hard). State and input bounds are hard. A bound or side with
 * |value| >= EMS_NO_LIMIT is absent.
 *
 * Method: primal-dual active set on the input bounds (a Riccati factorisation per change of the
 * input active set) and, with the active inputs fixed, an exact active-set solution of the dual
 * of the rows and state bounds (a bound-constrained QP in their multipliers with a ratio test:
 * it cannot cycle on a strictly convex dual), through the sensitivities of the active rows
 * (one Riccati vector pass each) and their small dense Schur complement.
 * Sizes are compile-time constants: EMS_N, EMS_NX, EMS_NU (energympc_dims.h), EMS_QR, EMS_QC.
 * No allocation, libm only; the work is bounded by the iteration caps of the options. */
#ifndef ENERGYMPC_RICCATI_H
#define ENERGYMPC_RICCATI_H

#include <stddef.h>

#include "energympc_dims.h"

#ifndef EMS_QR
#define EMS_QR 3 /* stage rows per node (the OCP: cell voltage, pack current, SOC reserve) */
#endif
#ifndef EMS_QC
#define EMS_QC 1 /* coupling rows (the OCP: energy used over the horizon) */
#endif
#ifndef EMS_NO_LIMIT /* a bound with |value| >= this is absent: energympc_dims.h gives it */
#error "energympc_dims.h must define EMS_NO_LIMIT (energympc.ocp.NO_LIMIT)"
#endif

#define EMS_QZ (EMS_NX + EMS_NU)
/* candidate rows of the dual: state bounds (nodes 1..N, two sides), stage rows (nodes 0..N, two
 * sides), coupling rows (two sides), input bounds (nodes 0..N-1, two sides: only when the
 * input active set cycles, see riccati.c); index layout in riccati.c (emsr_row_index) */
#define EMS_NCAND \
  (2 * EMS_N * EMS_NX + 2 * (EMS_N + 1) * EMS_QR + 2 * EMS_QC + 2 * EMS_N * EMS_NU)
#ifndef EMS_NA_MAX
#define EMS_NA_MAX (EMS_N * EMS_NU + 2 * EMS_N + 16) /* rows with a nonzero multiplier at once */
#endif

/* QP status codes (also the EMS_* values of energympc_nmpc.h) */
#define EMSR_OK 0
#define EMSR_INFEASIBLE 2
#define EMSR_NONFINITE 3
#define EMSR_FACTORIZATION 4
#define EMSR_MAX_ITER 6 /* an active set did not settle within the caps (QP non-convergence) */

typedef struct {
  /* dynamics and cost (read only, caller-owned, column-major blocks) */
  const double *A;  /* N blocks NX x NX */
  const double *B;  /* N blocks NX x NU */
  const double *b;  /* N x NX */
  const double *H;  /* N blocks QZ x QZ over (dx_k, du_k), symmetric */
  const double *g;  /* N x QZ */
  const double *HN; /* NX x NX */
  const double *gN; /* NX */
  const double *x0; /* NX: dx_0 */
  /* bounds: (N + 1) x NX (node 0 is ignored: dx_0 is fixed), N x NU */
  const double *xlo, *xhi, *ulo, *uhi;
  /* stage rows: (N + 1) x QR rows of QZ entries (node N: the first NX are read) */
  const double *C, *rlo, *rhi, *rl1, *rl2; /* C: (N+1) QR QZ; the others (N+1) QR */
  /* coupling rows: QC rows over w = (z_0, ..., z_{N-1}, dx_N), N QZ + NX entries each */
  const double *Cc, *clo, *chi, *cl1, *cl2;
} emsr_data;

typedef struct {
  int max_iter;       /* outer iterations (input active-set changes), e.g. 100 */
  int max_dual_iter;  /* dual active-set iterations per outer iteration, e.g. 4 EMS_NA_MAX */
  double tol;         /* feasibility / multiplier tolerance, relative to the data's scale */
  double reg;         /* Levenberg term added to the stage Hessians (> 0) */
} emsr_opts;

/* The solution: dw (N QZ + NX, the layout of w), the row multipliers lam (EMS_NCAND, >= 0,
 * in/out: the warm start), the slack of every candidate side (EMS_NCAND, 0 for hard or
 * satisfied ones), the input active set act (N NU, in/out: -1 lower, 0 free, +1 upper). */
typedef struct {
  double *dw, *lam, *slack;
  int *act;
} emsr_sol;

/* info (EMSR_NINFO doubles): iterations, dual iterations, rows active, max |dynamics
 * multiplier|, objective (with the slack costs), max slack, factorisations */
#define EMSR_NINFO 7

size_t emsr_size(void); /* bytes of the solver memory (8-byte aligned block, zeroed) */
void *emsr_init(void *buffer);
/* Every return path writes every output: on failure dw = 0, the multipliers and slacks are
 * left consistent (the warm start of the next call), info as far as it got. */
int emsr_solve(void *mem, const emsr_data *d, const emsr_opts *o, emsr_sol *s, double *info);
/* dynamics multipliers lambda_1..lambda_N of the last solve (NX x N) */
void emsr_costates(const void *mem, double *out);
/* index of a candidate row: kind 0 state bound (node k = 1..N, index i = state), 1 stage row
 * (k = 0..N, i = row), 2 coupling row (i = row; k ignored), 3 input bound (k = 0..N-1, i =
 * input); side 0 upper, 1 lower */
int emsr_row_index(int kind, int k, int i, int side);
/* the multipliers moved s nodes earlier (the RTI warm start): node-wise rows of node k take
 * those of node k + s, the last s nodes start at zero; coupling rows are kept */
void emsr_shift_duals(double *lam, int s);

#endif
