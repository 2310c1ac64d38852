/* riccati.c - the QP that flies (energympc_riccati.h): Riccati recursion with a primal-dual
 * active set on the input bounds and an exact dual active set on the rows and state bounds.
 *
 * For a fixed input active set the stage KKT systems are factorised once (O(N (NX+NU)^3)).
 * A row j with multiplier lam_j adds lam_j a_j to the gradient; the solution is linear in the
 * multipliers, z(lam) = z_b + sum_j lam_j Z_j, with Z_j = -K^{-1} a_j from one vector pass. The
 * multipliers solve the dual, a convex QP with bounds only:
 *   min_lam 1/2 lam' G lam - lam' (v_b - beta) + sum_soft 1/2 (lam_j - l1_j)_+^2 / l2_j,
 *   0 <= lam_j <= l1_j (L1-only soft rows; hard rows and L2 rows: no upper bound),
 * G_ij = a_i' K^{-1} a_j, v_b the row values at z_b; its gradient is beta - v(lam) (+ the L2
 * term). Solved by an active-set method on the bounds with a ratio test (breakpoints at 0, at
 * l1 and at the L2 kink), which decreases the dual at every step. Then the inputs' multipliers
 * update their active set. Full PDAS can cycle (it does on this OCP's cold starts): after 8
 * sweeps the input bounds join the rows in the dual (started from the PDAS multipliers), whose
 * ratio test cannot cycle, and the inputs are all free in the factorisation.
 * Tolerances are relative to the data (the rows' and bounds' own scales). */
#include "energympc_riccati.h"

#include <math.h>
#include <string.h>

#define NX EMS_NX
#define NU EMS_NU
#define NZ EMS_QZ
#define NN EMS_N
#define QR EMS_QR
#define QC EMS_QC
#define NC EMS_NCAND
#define NA EMS_NA_MAX
#define NWV (NN * NZ + NX)
#define OFF_ROWS (2 * NN * NX)
#define OFF_CPL (OFF_ROWS + 2 * (NN + 1) * QR)
#define OFF_INP (OFF_CPL + 2 * QC)
#define PDAS_SWEEPS 8
#define RETRY_INPUTS 100 /* pass(): infeasible for this input active set only */

typedef struct {
  double P[NN + 1][NX * NX], M[NN][NU * NU], Nx[NN][NU * NX], K[NN][NU * NX], L[NN][NU * NU];
  double At[NN][NX * NX], Bt[NN][NU * NX], NKt[NN][2 * NX * NU]; /* A', B', [N' K'] (factorize) */
  double p[NN + 1][NX], kff[NN][NU], m[NN][NU];
  double dx[NN + 1][NX], du[NN][NU], dxb[NN + 1][NX], dub[NN][NU];
  double gq[NN][NZ], gqN[NX], fv[NN][NU];
  double Zx[NA][NN + 1][NX], Zu[NA][NN][NU]; /* sensitivities of the rows with a slot */
  int slot[NC], owner[NA], nslot;
  double beta[NC], l1[NC], l2[NC], v[NC]; /* per candidate side: a' z <= beta */
  int present[NC], st[NC]; /* st: 0 at zero, 1 free, 2 at the L1 cap, 3 free above the kink */
  int entered[NC];          /* entries of each side in this dual solve (anti-cycling) */
  double G[NA * NA], Lg[NA * NA], rhs[NA], dl[NA];
  double lamd[NN][NX];
  int fact_fixed[NN * NU], fact_valid; /* the inputs fixed in the last factorisation, if valid */
  double reg, hscale;
  const emsr_data *d;
} RMem;

size_t emsr_size(void) { return sizeof(RMem); }

void *emsr_init(void *buffer) { return buffer; }

int emsr_row_index(int kind, int k, int i, int side) {
  if (kind == 0) return ((k - 1) * NX + i) * 2 + side;
  if (kind == 1) return OFF_ROWS + (k * QR + i) * 2 + side;
  if (kind == 2) return OFF_CPL + i * 2 + side;
  return OFF_INP + (k * NU + i) * 2 + side;
}

void emsr_shift_duals(double *lam, int s) {
  if (s <= 0) return;
  if (s > NN) s = NN;
  /* state bounds: node k (1..N) <- node k + s */
  for (int k = 1; k <= NN; ++k)
    for (int j = 0; j < 2 * NX; ++j) {
      int src = k + s;
      lam[(k - 1) * 2 * NX + j] = src <= NN ? lam[(src - 1) * 2 * NX + j] : 0.0;
    }
  for (int k = 0; k <= NN; ++k)
    for (int j = 0; j < 2 * QR; ++j) {
      int src = k + s;
      lam[OFF_ROWS + k * 2 * QR + j] = src <= NN ? lam[OFF_ROWS + src * 2 * QR + j] : 0.0;
    }
  for (int j = OFF_INP; j < NC; ++j) lam[j] = 0.0; /* the inputs' warm start is the active set */
}

/* ---- small dense helpers (column-major) ---------------------------------------------------- */
static int chol(double *L, const double *Mat, int n, int ld) { /* Mat = L L' (lower) */
  for (int j = 0; j < n; ++j) {
    double s = Mat[j + j * ld];
    for (int k = 0; k < j; ++k) s -= L[j + k * ld] * L[j + k * ld];
    if (!(s > 0)) return 1;
    double dd = sqrt(s);
    L[j + j * ld] = dd;
    for (int i = j + 1; i < n; ++i) {
      double t = Mat[i + j * ld];
      for (int k = 0; k < j; ++k) t -= L[i + k * ld] * L[j + k * ld];
      L[i + j * ld] = t / dd;
    }
  }
  return 0;
}

static void chol_solve(const double *L, double *x, int n, int ld) { /* x <- (L L')^{-1} x */
  for (int i = 0; i < n; ++i) {
    double s = x[i];
    for (int k = 0; k < i; ++k) s -= L[i + k * ld] * x[k];
    x[i] = s / L[i + i * ld];
  }
  for (int i = n - 1; i >= 0; --i) {
    double s = x[i];
    for (int k = i + 1; k < n; ++k) s -= L[k + i * ld] * x[k];
    x[i] = s / L[i + i * ld];
  }
}

/* Products in axpy form. A dot product s += a[i + l lda] b[l] over l cannot be vectorised
 * without reordering its sum (no reassociation in ISO C, no contraction); the same sums taken
 * for several outputs at once, output i still summed over l in order from its own initial
 * value, vectorise across the outputs (contiguous rows of a column-major block) with the same
 * operations in the same order: the same roundings, bit for bit. Blocks of 4 rows (and 4
 * columns) are held in local arrays indexed by constants, which the compiler keeps in
 * registers. */
static void axpy4(double *restrict y, const double *restrict a, double b) { /* y += a b */
  y[0] += a[0] * b, y[1] += a[1] * b, y[2] += a[2] * b, y[3] += a[3] * b;
}

static void put4(double *restrict y, const double *restrict c) {
  y[0] = c[0], y[1] = c[1], y[2] = c[2], y[3] = c[3];
}

/* y (m) += A x (A m x k, leading dimension la), 16 (or 4) rows at a time. sparse: without the
 * terms of the x_l == 0, for a finite A and a y that is not -0 (one started at +0): the same
 * bits as the full sum, since such a term is A_il 0 = +-0, and adding +-0 changes no sum that
 * is not -0 (nor is any sum of such -0: x + y is -0 only when both are). */
static void gemv_acc(double *restrict y, const double *restrict A, int la,
                     const double *restrict x, int m, int k, int sparse) {
  int i = 0;
  for (; i + 16 <= m; i += 16) {
    double c0[4] = {y[i], y[i + 1], y[i + 2], y[i + 3]};
    double c1[4] = {y[i + 4], y[i + 5], y[i + 6], y[i + 7]};
    double c2[4] = {y[i + 8], y[i + 9], y[i + 10], y[i + 11]};
    double c3[4] = {y[i + 12], y[i + 13], y[i + 14], y[i + 15]};
    const double *a = A + i;
    for (int l = 0; l < k; ++l, a += la)
      if (!sparse || x[l] != 0) {
        axpy4(c0, a, x[l]), axpy4(c1, a + 4, x[l]), axpy4(c2, a + 8, x[l]);
        axpy4(c3, a + 12, x[l]);
      }
    put4(y + i, c0), put4(y + i + 4, c1), put4(y + i + 8, c2), put4(y + i + 12, c3);
  }
  for (; i + 4 <= m; i += 4) {
    double c[4] = {y[i], y[i + 1], y[i + 2], y[i + 3]};
    const double *a = A + i;
    for (int l = 0; l < k; ++l, a += la)
      if (!sparse || x[l] != 0) axpy4(c, a, x[l]);
    put4(y + i, c);
  }
  for (; i < m; ++i) {
    double s = y[i];
    for (int l = 0; l < k; ++l)
      if (!sparse || x[l] != 0) s += A[i + l * la] * x[l];
    y[i] = s;
  }
}

/* one 4 x 4 tile of C (leading dimension lc) += A B, A 4 x k (la), B k x 4 (lb). (The loop
 * walks B's columns by pointer: counted over l, GCC -O2 also vectorises across l, in order
 * but through shuffles, at twice the instructions.) */
static void gemm_tile(double *restrict c, int lc, const double *restrict a, int la,
                      const double *restrict b, int lb, int k) {
  const double *b0 = b, *b1 = b + lb, *b2 = b + 2 * lb, *b3 = b + 3 * lb, *end = b + k;
  double *c1 = c + lc, *c2 = c + 2 * lc, *c3 = c + 3 * lc;
  double x0[4] = {c[0], c[1], c[2], c[3]}, x1[4] = {c1[0], c1[1], c1[2], c1[3]};
  double x2[4] = {c2[0], c2[1], c2[2], c2[3]}, x3[4] = {c3[0], c3[1], c3[2], c3[3]};
  for (; b0 != end; ++b0, ++b1, ++b2, ++b3, a += la)
    axpy4(x0, a, *b0), axpy4(x1, a, *b1), axpy4(x2, a, *b2), axpy4(x3, a, *b3);
  put4(c, x0), put4(c1, x1), put4(c2, x2), put4(c3, x3);
}

/* C (m x n, leading dimension lc) += A B, A m x k (la), B k x n (lb); upper: the 4 x 4 tiles
 * on and above the diagonal only (a diagonal tile's entries below it are computed too) */
static void gemm_acc(double *restrict C, int lc, const double *restrict A, int la,
                     const double *restrict B, int lb, int m, int n, int k, int upper) {
  for (int j0 = 0; j0 < n; j0 += 4)
    for (int i0 = 0; i0 < m && (!upper || i0 <= j0); i0 += 4) {
      double *c = C + i0 + j0 * lc;
      const double *a = A + i0, *b = B + j0 * lb;
      if (i0 + 4 <= m && j0 + 4 <= n) {
        gemm_tile(c, lc, a, la, b, lb, k);
        continue;
      }
      for (int j = 0; j < 4 && j0 + j < n; ++j) /* an edge tile: the plain dot products */
        for (int i = 0; i < 4 && i0 + i < m; ++i) {
          double s = c[i + j * lc];
          for (int l = 0; l < k; ++l) s += a[i + l * la] * b[l + j * lb];
          c[i + j * lc] = s;
        }
    }
}

/* T (n x m, leading dimension n) = M' for M m x n (leading dimension m) */
static void transpose(double *restrict T, const double *restrict M, int m, int n) {
  for (int j = 0; j < n; ++j)
    for (int i = 0; i < m; ++i) T[j + i * n] = M[i + j * m];
}

/* y -= a x (NX entries) */
static void row_axmy(double *restrict y, double a, const double *restrict x) {
  for (int j = 0; j < NX; ++j) y[j] -= a * x[j];
}

/* whether v[0..n) is finite: v * 0 is 0 when v is finite, NaN when v is infinite or NaN, and
 * a sum of zeros is zero; eight partial sums (their order does not matter here), no early
 * exit (the data are finite), so that the compiler vectorises the scan */
static int r_finite(const double *v, size_t n) {
  double z0[4] = {0.0, 0.0, 0.0, 0.0}, z1[4] = {0.0, 0.0, 0.0, 0.0};
  size_t i = 0;
  for (; i + 8 <= n; i += 8) axpy4(z0, v + i, 0.0), axpy4(z1, v + i + 4, 0.0);
  for (; i < n; ++i) z0[0] += v[i] * 0.0;
  return z0[0] + z0[1] + z0[2] + z0[3] + z1[0] + z1[1] + z1[2] + z1[3] == 0.0;
}

/* ---- Riccati factorisation with the inputs fixed where act != 0 ------------------------------ */
/* (A' and B' are kept, At and Bt: A' x read as At x is a matrix-vector product the compiler
 * vectorises across rows; the same products, summed in the same order, the same rounding) */
static int factorize(RMem *m, const int *act) {
  const emsr_data *d = m->d;
  double PA[NX * NX], PB[NX * NU], Mt[NU * NU], Kr[NU * NX], Nt[NX * NU], S[NX * NX];
  /* the stages after the last one whose set of fixed inputs changed since the last
   * factorisation of this solve are that factorisation's (the same data, the same operations:
   * the same bits); only the stages up to it are taken again */
  int top = NN - 1;
  if (m->fact_valid) {
    top = -1;
    for (int i = 0; i < NN * NU; ++i)
      if ((act[i] != 0) != m->fact_fixed[i]) top = i / NU;
  }
  for (int i = 0; i < NN * NU; ++i) m->fact_fixed[i] = act[i] != 0;
  m->fact_valid = 0;
  if (top == NN - 1) {
    for (int i = 0; i < NX * NX; ++i) m->P[NN][i] = d->HN[i];
    for (int i = 0; i < NX; ++i) m->P[NN][i + i * NX] += m->reg;
    /* (P_k, k < N, checked below. A P_N that is not finite, its diagonal through reg, made
     * every entry of P_{N-1} infinite or NaN before: the same verdict) */
    if (!r_finite(m->P[NN], NX * NX)) return 1;
  }
  for (int k = top; k >= 0; --k) {
    const double *A = d->A + k * NX * NX, *B = d->B + k * NX * NU, *H = d->H + k * NZ * NZ;
    const double *Pn = m->P[k + 1];
    double *Pk = m->P[k], *Mk = m->M[k], *Nk = m->Nx[k], *Kk = m->K[k];
    double *At = m->At[k], *Bt = m->Bt[k];
    transpose(At, A, NX, NX);
    transpose(Bt, B, NX, NU);
    /* PA = P_{k+1} A, PB = P_{k+1} B (column by column, without the zeros of A and B: the
     * model's structure; P_{k+1} is finite); M = H_uu + B' PB (+ reg), N = H_ux + B' PA and
     * the upper triangle of P_k = H_xx + A' PA (each entry: its H entry, then the sum over l) */
    for (int i = 0; i < NX * NX; ++i) PA[i] = 0.0;
    for (int i = 0; i < NX * NU; ++i) PB[i] = 0.0;
    for (int j = 0; j < NX; ++j) gemv_acc(PA + j * NX, Pn, NX, A + j * NX, NX, NX, 1);
    for (int j = 0; j < NU; ++j) gemv_acc(PB + j * NX, Pn, NX, B + j * NX, NX, NX, 1);
    for (int j = 0; j < NU; ++j)
      memcpy(Mk + j * NU, H + NX + (NX + j) * NZ, sizeof(double) * NU);
    gemm_acc(Mk, NU, Bt, NU, PB, NX, NU, NU, NX, 0);
    for (int j = 0; j < NU; ++j)
      for (int i = 0; i < NU; ++i) Mk[i + j * NU] += i == j ? m->reg : 0.0;
    for (int j = 0; j < NX; ++j) memcpy(Nk + j * NU, H + NX + j * NZ, sizeof(double) * NU);
    gemm_acc(Nk, NU, Bt, NU, PA, NX, NU, NX, NX, 0);
    for (int j = 0; j < NX; ++j) memcpy(Pk + j * NX, H + j * NZ, sizeof(double) * NX);
    gemm_acc(Pk, NX, At, NX, PA, NX, NX, NX, NX, 1);
    memcpy(Mt, Mk, sizeof(Mt));
    const int *ak = act + k * NU;
    for (int i = 0; i < NU; ++i)
      if (ak[i]) {
        for (int l = 0; l < NU; ++l) Mt[i + l * NU] = Mt[l + i * NU] = 0;
        Mt[i + i * NU] = 1;
      }
    memset(m->L[k], 0, sizeof(m->L[k]));
    if (chol(m->L[k], Mt, NU, NU)) return 1;
    /* K = M^{-1} N (the fixed inputs' rows of N zero): chol_solve's operations on the NX
     * columns at once (row-major Kr, contiguous across the columns; its rows are K', as
     * solve_vec reads it, beside N') */
    const double *Lk = m->L[k];
    double *Ntk = m->NKt[k], *Ktk = m->NKt[k] + NX * NU;
    transpose(Ntk, Nk, NU, NX);
    for (int l = 0; l < NU; ++l) {
      if (ak[l]) /* Nt: N' with the fixed inputs' columns zero, for P below */
        for (int j = 0; j < NX; ++j) Nt[j + l * NX] = 0.0;
      else
        memcpy(Nt + l * NX, Ntk + l * NX, sizeof(double) * NX);
    }
    memcpy(Kr, Nt, sizeof(Kr));
    for (int i = 0; i < NU; ++i) {
      for (int l = 0; l < i; ++l) row_axmy(Kr + i * NX, Lk[i + l * NU], Kr + l * NX);
      for (int j = 0; j < NX; ++j) Kr[i * NX + j] /= Lk[i + i * NU];
    }
    for (int i = NU - 1; i >= 0; --i) {
      for (int l = i + 1; l < NU; ++l) row_axmy(Kr + i * NX, Lk[l + i * NU], Kr + l * NX);
      for (int j = 0; j < NX; ++j) Kr[i * NX + j] /= Lk[i + i * NU];
    }
    memcpy(Ktk, Kr, sizeof(Kr));
    transpose(Kk, Kr, NX, NU);
    /* P -= N' K over the free inputs (K's rows of the fixed inputs are zero), upper triangle
     * (the lower one, whatever it holds, subtracted too: overwritten by the mirror) */
    for (int i = 0; i < NX * NX; ++i) S[i] = 0.0;
    gemm_acc(S, NX, Nt, NX, Kk, NU, NX, NX, NU, 1);
    for (int i = 0; i < NX * NX; ++i) Pk[i] -= S[i];
    for (int j = 0; j < NX; ++j)
      for (int i = 0; i < j; ++i) Pk[j + i * NX] = Pk[i + j * NX];
    for (int i = 0; i < NX; ++i) Pk[i + i * NX] += m->reg;
    if (!r_finite(Pk, NX * NX)) return 1;
  }
  m->fact_valid = 1;
  return 0;
}

/* Vector pass for the gradient (gq, gqN), with or without the offsets b, the initial dx0 and
 * the fixed input values fv: the solution (dx, du) of the equality-constrained QP. */
static void solve_vec(RMem *m, const int *act, int affine, double (*dx)[NX], double (*du)[NU]) {
  const emsr_data *d = m->d;
  memcpy(m->p[NN], m->gqN, sizeof(double) * NX);
  for (int k = NN - 1; k >= 0; --k) {
    const double *At = m->At[k], *Bt = m->Bt[k], *Pn = m->P[k + 1];
    const double *Mk = m->M[k], *Nt = m->NKt[k], *Kt = m->NKt[k] + NX * NU;
    const int *ak = act + k * NU;
    double t[NX], mm[NU], mt[NU], *kf = m->kff[k];
    memcpy(t, m->p[k + 1], sizeof(t)); /* t = p_{k+1} + P_{k+1} b */
    if (affine) gemv_acc(t, Pn, NX, d->b + k * NX, NX, NX, 0);
    memcpy(mm, m->gq[k] + NX, sizeof(mm)); /* mm = g_u + B' t */
    gemv_acc(mm, Bt, NU, t, NU, NX, 0);
    memcpy(m->m[k], mm, sizeof(mm));
    for (int i = 0; i < NU; ++i) {
      if (ak[i]) {
        mt[i] = affine ? -m->fv[k][i] : 0.0;
      } else {
        double s = mm[i];
        if (affine)
          for (int l = 0; l < NU; ++l)
            if (ak[l]) s += Mk[i + l * NU] * m->fv[k][l];
        mt[i] = s;
      }
    }
    memcpy(kf, mt, sizeof(mt));
    chol_solve(m->L[k], kf, NU, NU);
    double Mk_m[NU], pk[NX];
    for (int i = 0; i < NU; ++i) Mk_m[i] = -mm[i];
    gemv_acc(Mk_m, Mk, NU, kf, NU, NU, 0);
    /* p_k = g_x + A' t + sum_l (-N' kf + K' Mk_m)_l, the two terms of each l added first */
    memcpy(pk, m->gq[k], sizeof(pk));
    gemv_acc(pk, At, NX, t, NX, NX, 0);
    for (int l = 0; l < NU; ++l)
      for (int j = 0; j < NX; ++j) pk[j] += -Nt[j + l * NX] * kf[l] + Kt[j + l * NX] * Mk_m[l];
    memcpy(m->p[k], pk, sizeof(pk));
  }
  for (int i = 0; i < NX; ++i) dx[0][i] = affine ? d->x0[i] : 0.0;
  for (int k = 0; k < NN; ++k) {
    const double *A = d->A + k * NX * NX, *B = d->B + k * NX * NU;
    /* du = -kff - K dx, as -kff + K (-dx): the same operations (a - b is a + (-b), and
     * (-a) b is -(a b), exactly) */
    double ndx[NX];
    for (int l = 0; l < NX; ++l) ndx[l] = -dx[k][l];
    for (int i = 0; i < NU; ++i) du[k][i] = -m->kff[k][i];
    gemv_acc(du[k], m->K[k], NU, ndx, NU, NX, 0);
    for (int i = 0; i < NX; ++i) dx[k + 1][i] = affine ? d->b[k * NX + i] : 0.0;
    gemv_acc(dx[k + 1], A, NX, dx[k], NX, NX, 0);
    gemv_acc(dx[k + 1], B, NX, du[k], NX, NU, 0);
  }
}

/* ---- rows -------------------------------------------------------------------------------- */
static const double *row_vec(const RMem *m, int j, int *k) { /* stage row j's C_kr */
  int r = (j - OFF_ROWS) / 2;
  *k = r / QR;
  return m->d->C + (size_t)r * NZ;
}

/* a_j' z (side included: upper a, lower -a) */
static double row_dot(const RMem *m, int j, const double (*dx)[NX], const double (*du)[NU]) {
  double sg = (j & 1) ? -1.0 : 1.0, s = 0;
  if (j < OFF_ROWS) {
    int q = j / 2;
    return sg * dx[q / NX + 1][q % NX];
  }
  if (j < OFF_CPL) {
    int k;
    const double *c = row_vec(m, j, &k);
    for (int i = 0; i < NX; ++i) s += c[i] * dx[k][i];
    if (k < NN)
      for (int i = 0; i < NU; ++i) s += c[NX + i] * du[k][i];
    return sg * s;
  }
  if (j >= OFF_INP) {
    int q = (j - OFF_INP) / 2;
    return sg * du[q / NU][q % NU];
  }
  const double *c = m->d->Cc + (size_t)((j - OFF_CPL) / 2) * NWV;
  for (int k = 0; k < NN; ++k) {
    for (int i = 0; i < NX; ++i) s += c[k * NZ + i] * dx[k][i];
    for (int i = 0; i < NU; ++i) s += c[k * NZ + NX + i] * du[k][i];
  }
  for (int i = 0; i < NX; ++i) s += c[NN * NZ + i] * dx[NN][i];
  return sg * s;
}

/* gq += lam a_j */
static void row_add(RMem *m, int j, double lam) {
  double a = (j & 1) ? -lam : lam;
  if (j < OFF_ROWS) {
    int q = j / 2, k = q / NX + 1, i = q % NX;
    if (k < NN) m->gq[k][i] += a;
    else m->gqN[i] += a;
    return;
  }
  if (j < OFF_CPL) {
    int k;
    const double *c = row_vec(m, j, &k);
    if (k < NN)
      for (int i = 0; i < NZ; ++i) m->gq[k][i] += a * c[i];
    else
      for (int i = 0; i < NX; ++i) m->gqN[i] += a * c[i];
    return;
  }
  if (j >= OFF_INP) {
    int q = (j - OFF_INP) / 2;
    m->gq[q / NU][NX + q % NU] += a;
    return;
  }
  const double *c = m->d->Cc + (size_t)((j - OFF_CPL) / 2) * NWV;
  for (int k = 0; k < NN; ++k)
    for (int i = 0; i < NZ; ++i) m->gq[k][i] += a * c[k * NZ + i];
  for (int i = 0; i < NX; ++i) m->gqN[i] += a * c[NN * NZ + i];
}

static double row_norm2(const RMem *m, int j) {
  double s = 0;
  if (j < OFF_ROWS || j >= OFF_INP) return 1.0;
  if (j < OFF_CPL) {
    int k;
    const double *c = row_vec(m, j, &k);
    for (int i = 0; i < (k < NN ? NZ : NX); ++i) s += c[i] * c[i];
    return s;
  }
  const double *c = m->d->Cc + (size_t)((j - OFF_CPL) / 2) * NWV;
  for (int i = 0; i < NWV; ++i) s += c[i] * c[i];
  return s;
}

static int absent(double v) { return !(fabs(v) < EMS_NO_LIMIT); }

/* the two sides (upper at j, lower at j + 1) of a stage or coupling row: presence, beta and,
 * soft, the L1/L2 weights (hard: l1 = +INFINITY, or no L2 and l1 >= EMS_NO_LIMIT); 1 if a hard
 * row's bounds cross */
static int set_row(RMem *m, int j, double lo, double hi, double l1, double l2) {
  int hard = !(l1 < INFINITY) || (!(l2 > 0) && !(l1 < EMS_NO_LIMIT));
  if (!absent(hi)) m->present[j] = 1, m->beta[j] = hi;
  if (!absent(lo)) m->present[j + 1] = 1, m->beta[j + 1] = -lo;
  if (!hard)
    for (int s = 0; s < 2; ++s) m->l1[j + s] = l1, m->l2[j + s] = l2 > 0 ? l2 : 0;
  return hard && !absent(lo) && !absent(hi) && lo > hi;
}

/* beta, weights and presence of every candidate; EMSR_INFEASIBLE if a hard pair crosses */
static int setup_rows(RMem *m) {
  const emsr_data *d = m->d;
  for (int j = 0; j < NC; ++j) m->present[j] = 0, m->l1[j] = INFINITY, m->l2[j] = 0;
  for (int k = 1; k <= NN; ++k)
    for (int i = 0; i < NX; ++i) {
      double lo = d->xlo[k * NX + i], hi = d->xhi[k * NX + i];
      int j = emsr_row_index(0, k, i, 0);
      if (!absent(hi)) m->present[j] = 1, m->beta[j] = hi;
      if (!absent(lo)) m->present[j + 1] = 1, m->beta[j + 1] = -lo;
      if (!absent(lo) && !absent(hi) && lo > hi) return EMSR_INFEASIBLE;
    }
  for (int k = 0; k <= NN; ++k)
    for (int r = 0; r < QR; ++r) {
      int q = k * QR + r;
      if (set_row(m, emsr_row_index(1, k, r, 0), d->rlo[q], d->rhi[q], d->rl1[q], d->rl2[q]))
        return EMSR_INFEASIBLE;
    }
  for (int c = 0; c < QC; ++c)
    if (set_row(m, emsr_row_index(2, 0, c, 0), d->clo[c], d->chi[c], d->cl1[c], d->cl2[c]))
      return EMSR_INFEASIBLE;
  return EMSR_OK;
}

static int ensure_slot(RMem *m, const int *act, int j) {
  if (m->slot[j] >= 0) return 1;
  if (m->nslot >= NA) return 0;
  int s = m->nslot++;
  m->slot[j] = s, m->owner[s] = j;
  memset(m->gq, 0, sizeof(m->gq));
  memset(m->gqN, 0, sizeof(m->gqN));
  row_add(m, j, 1.0);
  solve_vec(m, act, 0, m->Zx[s], m->Zu[s]);
  return 1;
}

/* z(lam) = z_b + sum lam_j Z_j and every candidate's value v_j = a_j' z(lam) */
static void primal(RMem *m, const double *lam) {
  memcpy(m->dx, m->dxb, sizeof(m->dx));
  memcpy(m->du, m->dub, sizeof(m->du));
  for (int s = 0; s < m->nslot; ++s) {
    double l = lam[m->owner[s]];
    if (l == 0) continue;
    for (int k = 0; k <= NN; ++k)
      for (int i = 0; i < NX; ++i) m->dx[k][i] += l * m->Zx[s][k][i];
    for (int k = 0; k < NN; ++k)
      for (int i = 0; i < NU; ++i) m->du[k][i] += l * m->Zu[s][k][i];
  }
  for (int j = 0; j < NC; ++j)
    m->v[j] = m->present[j] ? row_dot(m, j, (const double(*)[NX])m->dx,
                                      (const double(*)[NU])m->du)
                            : 0.0;
}

/* a side's tolerance on its value: relative to |beta|, and for a soft side divided by its L1
 * weight, so that what it may be violated by costs no more than tol in the objective */
static double row_tol(const RMem *m, int j, const emsr_opts *o) {
  /* a side that entered 3 times in this solve is cycling at the rounding level of its value:
   * it keeps the plain tolerance */
  double w = m->l1[j] < INFINITY && m->l1[j] > 1 && m->entered[j] < 3 ? m->l1[j] : 1.0;
  return o->tol * (1 + fabs(m->beta[j])) / w;
}

/* whether the free inputs move row j (its slot's sensitivity): G_jj above 1e-11 of the row's
 * own scale |a|^2 / |H| */
static int movable(const RMem *m, int j) {
  const int s = m->slot[j];
  double gjj = -row_dot(m, j, (const double(*)[NX])m->Zx[s], (const double(*)[NU])m->Zu[s]);
  return gjj > 1e-11 * row_norm2(m, j) / m->hscale;
}

static double dual_grad(const RMem *m, int j, const double *lam) {
  double gr = m->beta[j] - m->v[j];
  if (m->l2[j] > 0 && lam[j] > m->l1[j]) gr += (lam[j] - m->l1[j]) / m->l2[j];
  return gr;
}

/* The dual of the rows for the present input active set (see the file's comment). Returns
 * EMSR_OK, EMSR_MAX_ITER (iteration cap or more rows than slots), EMSR_INFEASIBLE (a hard
 * row that the free inputs cannot move, or multipliers without bound). */
static int solve_dual(RMem *m, const int *act, double *lam, const emsr_opts *o, int *iters) {
  for (int j = 0; j < NC; ++j) {
    if (!m->present[j]) { /* (most candidates: a short path) */
      lam[j] = 0, m->st[j] = 0;
      continue;
    }
    if (lam[j] < 0 || !isfinite(lam[j])) lam[j] = 0;
    if (m->l2[j] == 0 && lam[j] > m->l1[j]) lam[j] = m->l1[j];
    if (lam[j] > 0 && !ensure_slot(m, act, j)) lam[j] = 0;
    if (lam[j] > 0 && !movable(m, j)) lam[j] = 0; /* a warm start the fixed inputs cannot use */
    m->st[j] = lam[j] == 0 ? 0 : (m->l2[j] == 0 && lam[j] >= m->l1[j] ? 2
                                  : (m->l2[j] > 0 && lam[j] > m->l1[j] ? 3 : 1));
  }
  memset(m->entered, 0, sizeof(m->entered));
  double g_full = -1; /* the free gradient before a full (unblocked) Newton step, else -1 */
  int refine = 0;     /* Newton steps below the tolerance: the ridge's residual, polished */
  for (int it = 0; it < o->max_dual_iter; ++it) {
    ++*iters;
    primal(m, lam);
    int F[NA], nf = 0;
    for (int s = 0; s < m->nslot; ++s) {
      int j = m->owner[s];
      if (m->st[j] == 1 || m->st[j] == 3) F[nf++] = j;
    }
    double gmax = 0, gabs = 0;
    for (int a = 0; a < nf; ++a) {
      double gr = fabs(dual_grad(m, F[a], lam)), sc = 1 + fabs(m->beta[F[a]]);
      double t = o->tol * sc; /* (stationarity: plain; the polish below goes further) */
      gmax = gr / t > gmax ? gr / t : gmax;
      gabs = gr / sc > gabs ? gr / sc : gabs;
    }
    /* a full Newton step on a quadratic leaves no gradient on a consistent free set; one that
     * keeps its gradient moved along a null direction of G: hard rows that contradict
     * (the dual is unbounded below), the primal is infeasible */
    /* (above the rounding level of the rows: 1e-7 of their scale; a smaller contradiction is
     * not told from noise and runs into the iteration cap instead) */
    if (g_full > 0 && gmax > 1 && gmax > 0.999 * g_full && gabs > 1e-7) return EMSR_INFEASIBLE;
    g_full = -1;
    /* at the tolerance the free rows hold to tol (1 + |beta|); two more steps take the ridge's
     * residual down to the rounding level (a soft row held at 1e-9 costs l1 1e-9 otherwise) */
    int polish = gmax <= 1 && gmax > 1e-7 && refine < 4;
    if (nf && (gmax > 1 || polish)) { /* Newton step on the free multipliers, then ratio test */
      refine += polish;
      double dmax = 0;
      for (int a = 0; a < nf; ++a)
        for (int b = 0; b <= a; ++b) {
          const int sb = m->slot[F[b]];
          double gab = -row_dot(m, F[a], (const double(*)[NX])m->Zx[sb],
                                (const double(*)[NU])m->Zu[sb]);
          m->G[a + b * NA] = m->G[b + a * NA] = gab;
        }
      for (int a = 0; a < nf; ++a) {
        if (m->st[F[a]] == 3) m->G[a + a * NA] += 1.0 / m->l2[F[a]];
        dmax = m->G[a + a * NA] > dmax ? m->G[a + a * NA] : dmax;
      }
      /* dependent rows make G singular; a relative ridge keeps the step defined (the primal
       * solution is unique, only the split of the multipliers is not) */
      /* (each row's own scale, as flat directions make G's diagonal span many decades; a floor
       * of G's largest, raised while rounding leaves dependent rows' G indefinite) */
      for (int a = 0; a < nf; ++a) m->G[a + a * NA] += 1e-13 * m->G[a + a * NA];
      int bad = 1;
      for (double fl = 1e-16; bad && fl < 1e-9; fl *= 1e3) {
        for (int a = 0; a < nf; ++a) m->G[a + a * NA] += fl * dmax;
        bad = chol(m->Lg, m->G, nf, NA);
      }
      if (bad) return EMSR_FACTORIZATION;
      for (int a = 0; a < nf; ++a) m->dl[a] = -dual_grad(m, F[a], lam);
      chol_solve(m->Lg, m->dl, nf, NA);
      double alpha = 1.0;
      int block = -1, to = 0;
      for (int a = 0; a < nf; ++a) {
        int j = F[a];
        double l = lam[j], dl = m->dl[a], lim = INFINITY;
        int nt = 0;
        if (dl < 0 && m->st[j] == 1) lim = l / -dl, nt = 0;
        else if (dl < 0 && m->st[j] == 3) lim = (l - m->l1[j]) / -dl, nt = 1;
        else if (dl > 0 && m->st[j] == 1 && m->l1[j] < INFINITY)
          lim = (m->l1[j] - l) / dl, nt = m->l2[j] > 0 ? 3 : 2;
        if (lim < alpha) alpha = lim < 0 ? 0 : lim, block = j, to = nt;
      }
      for (int a = 0; a < nf; ++a) lam[F[a]] += alpha * m->dl[a];
      if (block < 0 && !polish) g_full = gmax;
      if (block >= 0) { /* it stops at 0 (to 0) or at l1 (the cap, or either side of the kink) */
        m->st[block] = to;
        lam[block] = to == 0 ? 0.0 : m->l1[block];
      }
      for (int a = 0; a < nf; ++a)
        if (!(fabs(lam[F[a]]) < 1e30)) return EMSR_INFEASIBLE;
      continue;
    }
    /* stationary on the free set: the most violated bound of the dual enters */
    int enter = -1;
    double worst = 1;
    for (int j = 0; j < NC; ++j) {
      if (!m->present[j] || m->st[j] == 1 || m->st[j] == 3) continue;
      double gr = dual_grad(m, j, lam);
      double tol = m->st[j] == 0 ? row_tol(m, j, o) : o->tol * (1 + fabs(m->beta[j]));
      double score = (m->st[j] == 0 ? -gr : gr) / tol;
      if (score > worst) worst = score, enter = j;
    }
    if (enter < 0) return EMSR_OK;
    if (!ensure_slot(m, act, enter)) return EMSR_MAX_ITER;
    ++m->entered[enter];
    {
      /* a row the free inputs cannot move: a soft one goes to its cap, a hard one is
       * infeasible (threshold relative to |a|^2 / |H|, the row's own scale) */
      if (!movable(m, enter)) {
        if (m->st[enter] == 0 && !(m->l1[enter] < INFINITY)) return EMSR_INFEASIBLE;
        if (m->st[enter] == 0 && m->l2[enter] == 0) {
          m->st[enter] = 2, lam[enter] = m->l1[enter];
          continue;
        }
      }
    }
    if (m->st[enter] == 0) m->st[enter] = m->l2[enter] > 0 && m->l1[enter] == 0 ? 3 : 1;
    else m->st[enter] = 1; /* leaves the L1 cap */
  }
  return EMSR_MAX_ITER;
}

static void write_failure(RMem *m, emsr_sol *s, double *info, int outer, int dual) {
  memset(s->dw, 0, sizeof(double) * NWV);
  for (int j = 0; j < NC; ++j) s->slack[j] = 0;
  (void)m;
  info[0] = outer, info[1] = dual, info[2] = 0, info[3] = 0, info[4] = NAN, info[5] = 0;
}

static double objective(const RMem *m, const emsr_sol *s) {
  const emsr_data *d = m->d;
  double J = 0, z[NZ];
  for (int k = 0; k < NN; ++k) {
    const double *H = d->H + k * NZ * NZ;
    for (int i = 0; i < NX; ++i) z[i] = m->dx[k][i];
    for (int i = 0; i < NU; ++i) z[NX + i] = m->du[k][i];
    for (int j = 0; j < NZ; ++j) {
      double t = 0;
      for (int i = 0; i < NZ; ++i) t += H[i + j * NZ] * z[i];
      J += 0.5 * z[j] * t + d->g[k * NZ + j] * z[j];
    }
  }
  for (int j = 0; j < NX; ++j) {
    double t = 0;
    for (int i = 0; i < NX; ++i) t += d->HN[i + j * NX] * m->dx[NN][i];
    J += 0.5 * m->dx[NN][j] * t + d->gN[j] * m->dx[NN][j];
  }
  for (int j = 0; j < NC; ++j)
    if (s->slack[j] > 0) J += m->l1[j] * s->slack[j] + 0.5 * m->l2[j] * s->slack[j] * s->slack[j];
  return J;
}

static int data_finite(const emsr_data *d) {
  if (!r_finite(d->A, NN * NX * NX) || !r_finite(d->B, NN * NX * NU) ||
      !r_finite(d->b, NN * NX) || !r_finite(d->H, NN * NZ * NZ) ||
      !r_finite(d->g, NN * NZ) || !r_finite(d->HN, NX * NX) || !r_finite(d->gN, NX) ||
      !r_finite(d->x0, NX) || !r_finite(d->C, (NN + 1) * QR * NZ) ||
      !r_finite(d->Cc, QC * NWV))
    return 0;
  const double *bs[] = {d->xlo, d->xhi, d->ulo, d->uhi, d->rlo, d->rhi, d->clo, d->chi};
  const size_t ns[] = {(NN + 1) * NX, (NN + 1) * NX, NN * NU, NN * NU, (NN + 1) * QR,
                       (NN + 1) * QR, QC, QC};
  int bad = 0;
  for (int a = 0; a < 8; ++a)
    for (size_t i = 0; i < ns[a]; ++i) bad |= bs[a][i] != bs[a][i]; /* nan */
  return !bad;
}

/* factorisation, base pass, dual, final pass for the present input active set */
static int pass(RMem *m, emsr_sol *s, const emsr_opts *o, int *dual) {
  const emsr_data *d = m->d;
  for (int k = 0; k < NN; ++k)
    for (int i = 0; i < NU; ++i) {
      int a = s->act[k * NU + i];
      m->fv[k][i] = a > 0 ? d->uhi[k * NU + i] : (a < 0 ? d->ulo[k * NU + i] : 0.0);
    }
  if (factorize(m, s->act)) return EMSR_FACTORIZATION;
  memcpy(m->gq, d->g, sizeof(m->gq));
  memcpy(m->gqN, d->gN, sizeof(m->gqN));
  solve_vec(m, s->act, 1, m->dxb, m->dub);
  m->nslot = 0;
  for (int j = 0; j < NC; ++j) m->slot[j] = -1;
  int ds = solve_dual(m, s->act, s->lam, o, dual);
  if (ds == EMSR_INFEASIBLE) /* rows out of reach with inputs held at bounds: not a verdict */
    for (int i = 0; i < NN * NU; ++i)
      if (s->act[i]) return RETRY_INPUTS;
  if (ds) return ds;
  /* the final pass with the multipliers in the gradient: the input multipliers */
  memcpy(m->gq, d->g, sizeof(m->gq));
  memcpy(m->gqN, d->gN, sizeof(m->gqN));
  for (int j = 0; j < NC; ++j)
    if (s->lam[j] != 0) row_add(m, j, s->lam[j]);
  solve_vec(m, s->act, 1, m->dx, m->du);
  return EMSR_OK;
}

/* multipliers of stage k's input bounds -(grad of the reduced cost) at the last pass,
 * mu = -m - M du - N dx, as -m + M (-du) + N (-dx): the same operations (see solve_vec) */
static void input_mu(const RMem *m, int k, double *mu) {
  double ndu[NU], ndx[NX];
  for (int l = 0; l < NU; ++l) mu[l] = -m->m[k][l], ndu[l] = -m->du[k][l];
  for (int l = 0; l < NX; ++l) ndx[l] = -m->dx[k][l];
  gemv_acc(mu, m->M[k], NU, ndu, NU, NU, 0);
  gemv_acc(mu, m->Nx[k], NU, ndx, NU, NX, 0);
}

/* PDAS update of the input active set; the number of changes (0: settled) */
static int pdas_update(RMem *m, emsr_sol *s, const emsr_opts *o) {
  const emsr_data *d = m->d;
  int changed = 0;
  for (int k = 0; k < NN; ++k) {
    double mus[NU];
    input_mu(m, k, mus);
    for (int i = 0; i < NU; ++i) {
      double mu = mus[i];
      int *a = s->act + k * NU + i;
      double lo = d->ulo[k * NU + i], hi = d->uhi[k * NU + i], u = m->du[k][i];
      double tl = o->tol * (1 + fabs(lo)), th = o->tol * (1 + fabs(hi));
      double tm = o->tol * (1 + fabs(m->m[k][i]));
      int nw = *a;
      if (*a == 0) {
        if (!absent(hi) && u > hi + th) nw = 1;
        else if (!absent(lo) && u < lo - tl) nw = -1;
      } else if ((*a > 0 && mu < -tm) || (*a < 0 && mu > tm)) {
        nw = 0;
      }
      changed += nw != *a;
      *a = nw;
    }
  }
  return changed;
}

/* the input bounds as rows of the dual, started from the PDAS multipliers; all inputs free */
static void input_rows(RMem *m, emsr_sol *s) {
  const emsr_data *d = m->d;
  for (int k = 0; k < NN; ++k) {
    double mus[NU];
    input_mu(m, k, mus);
    for (int i = 0; i < NU; ++i) {
      int j = emsr_row_index(3, k, i, 0), *a = s->act + k * NU + i;
      double lo = d->ulo[k * NU + i], hi = d->uhi[k * NU + i], mu = mus[i];
      m->present[j] = !absent(hi), m->beta[j] = hi;
      m->present[j + 1] = !absent(lo), m->beta[j + 1] = -lo;
      s->lam[j] = *a > 0 && mu < 0 ? -mu : 0.0;
      s->lam[j + 1] = *a < 0 && mu > 0 ? mu : 0.0;
      *a = 0;
    }
  }
}

int emsr_solve(void *mem, const emsr_data *d, const emsr_opts *o, emsr_sol *s, double *info) {
  RMem *m = (RMem *)mem;
  int outer = 0, dual = 0, nfact = 0, status = EMSR_MAX_ITER;
  m->d = d;
  m->reg = o->reg;
  m->fact_valid = 0;
  info[6] = 0;
  if (!data_finite(d) || !r_finite(s->lam, NC)) {
    write_failure(m, s, info, 0, 0);
    return EMSR_NONFINITE;
  }
  int rs = setup_rows(m);
  for (int k = 0; k < NN; ++k)
    for (int i = 0; i < NU; ++i) {
      double lo = d->ulo[k * NU + i], hi = d->uhi[k * NU + i];
      if (!absent(lo) && !absent(hi) && lo > hi) rs = EMSR_INFEASIBLE;
      int *a = s->act + k * NU + i; /* an absent side cannot be active */
      if ((*a > 0 && absent(hi)) || (*a < 0 && absent(lo))) *a = 0;
    }
  if (rs) {
    write_failure(m, s, info, 0, 0);
    return rs;
  }
  m->hscale = 0;
  for (int k = 0; k < NN; ++k)
    for (int i = 0; i < NZ; ++i) {
      double h = fabs(d->H[k * NZ * NZ + i + i * NZ]);
      m->hscale = h > m->hscale ? h : m->hscale;
    }
  m->hscale = m->hscale + o->reg > 1e-300 ? m->hscale + o->reg : 1.0;
  int sweeps = o->max_iter < PDAS_SWEEPS ? o->max_iter : PDAS_SWEEPS;
  int force = 0; /* the rows were out of reach of the PDAS's input active set */
  for (outer = 1; outer <= sweeps + (o->max_iter > sweeps); ++outer) {
    /* the PDAS did not settle (or fixed inputs made the rows unreachable): the inputs go to
     * the dual, where infeasibility is a verdict on the QP itself */
    int dual_inputs = outer > sweeps || force;
    if (dual_inputs) input_rows(m, s);
    ++nfact;
    int ps = pass(m, s, o, &dual);
    if (ps == RETRY_INPUTS) {
      if (outer < o->max_iter) {
        force = 1;
        continue;
      }
      ps = EMSR_MAX_ITER;
    }
    if (ps) {
      status = ps;
      break;
    }
    if (dual_inputs) { /* exact: the active set of the inputs is read off their multipliers */
      for (int k = 0; k < NN; ++k)
        for (int i = 0; i < NU; ++i) {
          int j = emsr_row_index(3, k, i, 0);
          s->act[k * NU + i] = s->lam[j] > 0 ? 1 : (s->lam[j + 1] > 0 ? -1 : 0);
        }
      status = EMSR_OK;
      break;
    }
    if (!pdas_update(m, s, o)) {
      status = EMSR_OK;
      break;
    }
  }
  if (outer > o->max_iter) outer = o->max_iter;
  info[6] = nfact;
  if (status != EMSR_OK) {
    write_failure(m, s, info, outer, dual);
    info[6] = nfact;
    return status;
  }
  for (int k = 0; k <= NN; ++k) {
    for (int i = 0; i < NX; ++i) s->dw[k * NZ + i] = m->dx[k][i];
    if (k < NN)
      for (int i = 0; i < NU; ++i) s->dw[k * NZ + NX + i] = m->du[k][i];
  }
  if (!r_finite(s->dw, NWV)) {
    write_failure(m, s, info, outer, dual);
    info[6] = nfact;
    return EMSR_NONFINITE;
  }
  double smax = 0;
  int nact = 0;
  for (int j = 0; j < NC; ++j) {
    double sl = 0;
    /* a soft side's slack: what it is charged. Held as an equality (st 1: 0 < lam < l1 below
     * the kink) it has none, its value is beta to rounding; at its cap or above the kink the
     * excess; at zero the (sub-tolerance) violation left */
    if (m->present[j] && m->l1[j] < INFINITY && m->st[j] != 1) {
      /* row values of the final pass (the same z to rounding as the dual's) */
      double v = row_dot(m, j, (const double(*)[NX])m->dx, (const double(*)[NU])m->du);
      sl = v - m->beta[j] > 0 ? v - m->beta[j] : 0.0;
    }
    s->slack[j] = sl;
    smax = sl > smax ? sl : smax;
    nact += s->lam[j] > 0;
  }
  double lmax = 0;
  for (int k = 1; k <= NN; ++k) { /* costates p_k + P_k dx_k */
    double *t = m->lamd[k - 1];
    memcpy(t, m->p[k], sizeof(m->lamd[k - 1]));
    gemv_acc(t, m->P[k], NX, m->dx[k], NX, NX, 0);
    for (int i = 0; i < NX; ++i) lmax = fabs(t[i]) > lmax ? fabs(t[i]) : lmax;
  }
  info[0] = outer, info[1] = dual, info[2] = nact, info[3] = lmax;
  info[4] = objective(m, s), info[5] = smax;
  return EMSR_OK;
}

void emsr_costates(const void *mem, double *out) {
  const RMem *m = (const RMem *)mem;
  memcpy(out, m->lamd, sizeof(m->lamd));
}
