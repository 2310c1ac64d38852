/* energympc_qp.h - the Gauss-Newton QP of the OCP between the RTI loop (rti.c) and the QP solver
 * (riccati.c, energympc_riccati.h): qp.c linearises with the CasADi-generated ems_lin and poses
 * the rows of the OCP. Status codes: EMS_* of energympc_nmpc.h. */
#ifndef ENERGYMPC_QP_H
#define ENERGYMPC_QP_H

#include <stddef.h>

#include "energympc_dims.h"
#include "energympc_riccati.h"

#define EMS_NG EMS_NCAND /* row multipliers carried between steps */

/* options of emsqp_solve (opt[EMS_QP_NOPT]) */
#define EMS_QO_ZMAX 0     /* ground: p_d <= z_max on nodes 1..N [m, NED] (hard) */
#define EMS_QO_EPS 1      /* energy used over the horizon <= eps (soft, L1 rho) */
#define EMS_QO_RESERVE 2  /* SOC_N >= reserve [%] (soft, L1 rho) */
#define EMS_QO_RHO 3      /* L1 weight of the energy and reserve rows */
#define EMS_QO_MAX_ITER 4 /* outer (input active-set) iterations */
#define EMS_QO_TOL 5
#define EMS_QO_REG 6
#define EMS_QO_VMIN 7     /* loaded cell voltage >= v_min [V] at nodes 0..N-1 (soft) */
#define EMS_QO_IMAX 8     /* pack current <= i_max [A] at nodes 0..N-1 (soft) */
#define EMS_QO_BATT_L1 9  /* L1 and L2 weights of the voltage and current rows */
#define EMS_QO_BATT_L2 10
#define EMS_QP_NOPT 11

/* info of emsqp_solve (info[EMS_QP_NINFO]) */
#define EMS_QI_ITER 0      /* outer iterations */
#define EMS_QI_GROUND 1    /* ground rows active */
#define EMS_QI_LAM_E 2     /* energy multiplier */
#define EMS_QI_LAM_R 3     /* reserve multiplier */
#define EMS_QI_LAM_DYN 4   /* max |dynamics multiplier| (the SQP merit's weight) */
#define EMS_QI_DUAL 5      /* dual active-set iterations */
#define EMS_QI_OBJ 6       /* QP objective with the slack costs */
#define EMS_QI_SLACK_V 7   /* max slack of the voltage rows [V] */
#define EMS_QI_SLACK_I 8   /* max slack of the current rows [A] */
#define EMS_QI_SLACK_E 9   /* slack of the energy row */
#define EMS_QI_SLACK_R 10  /* slack of the reserve row [%] */
#define EMS_QI_FACT 11     /* Riccati factorisations */
#define EMS_QI_VMIN_PLAN 12 /* lowest linearised cell voltage of the step's plan [V] */
#define EMS_QP_NINFO 13

size_t emsqp_size(void);        /* bytes of the QP memory (linearisation, solver, CasADi work) */
void *emsqp_init(void *buffer); /* buffer: emsqp_size() bytes, 8-byte aligned, zeroed */
/* linearise at w (EMS_NW) with parameters P (EMS_NP); out = [J, energy used, ||defects||_1] */
int emsqp_linearize(void *qp, const double *w, const double *P, double *out);
/* soft-row penalty of the linearisation point under opt (the SQP merit's constraint part) */
double emsqp_penalty(const void *qp, const double *w, const double *opt);
/* QP at the linearisation with x_0 = x0 and input bounds ulo/uhi (EMS_NU, the same at every
 * node); act (N NU, in/out), lam (EMS_NG, in/out) warm start; dw out (EMS_NW); info out */
int emsqp_solve(void *qp, const double *w, const double *x0, const double *ulo,
                const double *uhi, const double *opt, int *act, double *lam, double *dw,
                double *info);
int emsqp_n_duals(void); /* EMS_NG: the length of lam */
/* the row multipliers moved s nodes earlier (warm start of a shifted plan) */
void emsqp_shift_duals(double *lam, int s);

/* for the converged SQP of the Python binding: one block, dynamics multipliers, exact Hessian */
void *emsqp_create(void);
void emsqp_free(void *qp);
void emsqp_costates(void *qp, double *out);
void emsqp_add_hessian(void *qp, const double *Hadd);
/* slacks of the last solve, every candidate side (EMS_NG) */
void emsqp_slacks(const void *qp, double *out);

#endif
