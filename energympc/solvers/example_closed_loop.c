/* example_closed_loop.c - flies energympc's benchmark case (report 3.1 / Fig. 13: recovery from
 * -30 deg pitch at (0, 0, -1) m, N = 25, H = 2 s, RK4 x the configured substeps) with the
 * exported NMPC against the exported plant model (the CasADi-generated RK4 step of
 * energympc.vehicle.model at 200 Hz, commands at 50 Hz applied after the identified input delay,
 * no wind), and writes one CSV row per plant
 * step: t_s, the state, the applied input, current_a, voltage_v.
 *   usage: example_closed_loop [out.csv]       (default closed_loop.csv)
 * Exit status 0 if the loop ran and ended within 1 cm of the target, 1 otherwise. */
#include <math.h>
#include <stdio.h>

#include "energympc_closed_loop.h"
#include "energympc_defaults.h"

#define ROWS (EMS_CASE_STEPS + 1)
#define CONTROLS (EMS_CASE_STEPS / EMS_CASE_RATIO + 1)

/* static storage: the example allocates nothing but the NMPC's one workspace */
static double rec_x[ROWS * EMS_NX_PLANT], rec_u[ROWS * EMS_NU], rec_i[ROWS], rec_v[ROWS];
static double controls[CONTROLS * EMS_CL_NCOL], wind[ROWS * 3];
static int ground[ROWS];

static const char *STATES[EMS_NX_PLANT] = {EMS_STATE_NAMES};
static const char *INPUTS[4] = {"dR", "dP", "dF", "dFdiff"};

int main(int argc, char **argv) {
  const char *path = argc > 1 ? argv[1] : "closed_loop.csv";
  ems_nmpc *m = ems_create();
  if (!m) {
    fprintf(stderr, "example_closed_loop: could not create the NMPC\n");
    return 1;
  }
  ems_set_clock(m, ems_clock_monotonic_ms); /* the timings' hook: this target has POSIX */
  int bad = ems_set_params(m, ems_default_params);
  bad |= ems_set_input_bounds(m, ems_default_u_lo, ems_default_u_hi);
  bad |= ems_set_limits(m, EMS_DEFAULT_Z_MAX, EMS_DEFAULT_ENERGY_EPS, EMS_DEFAULT_SOC_RESERVE);
  bad |= ems_set_initial_input(m, ems_default_u_hover);
  bad |= ems_set_options(m, EMS_DEFAULT_COLD_ITERATIONS, EMS_DEFAULT_SQP_TOL);
  bad |= ems_set_max_plan_age(m, EMS_DEFAULT_MAX_PLAN_AGE_S);
  bad |= ems_set_realtime_cold(m, EMS_DEFAULT_REALTIME_COLD, EMS_DEFAULT_COLD_SETTLE_M);
  bad |= ems_set_qp_options(m, EMS_DEFAULT_QP_MAX_ITER, EMS_DEFAULT_QP_TOL,
                            ems_default_params[EMS_P_REG] > 1e-12 ? ems_default_params[EMS_P_REG]
                                                                  : 1e-12);
  if (bad) {
    fprintf(stderr, "example_closed_loop: bad default settings\n");
    return 1;
  }
  ems_closed_loop_case c = {ems_default_model, ems_case_x0, ems_case_u_start,
                            ems_default_u_lo, ems_default_u_hi, wind, NULL,
                            EMS_CASE_PLANT_DT, EMS_CASE_DELAY_S, EMS_CASE_STEPS,
                            EMS_CASE_RATIO};
  ems_closed_loop_record r = {rec_x, rec_u, rec_i, rec_v, ground, controls, NULL, 0.0, 0.0, 0.0, 0};
  int rows = ems_closed_loop(m, &c, &r);
  if (rows < 0) {
    fprintf(stderr, "example_closed_loop: bad closed-loop case\n");
    return 1;
  }
  FILE *f = fopen(path, "w");
  if (!f) {
    fprintf(stderr, "example_closed_loop: cannot write %s\n", path);
    return 1;
  }
  fprintf(f, "t_s");
  for (int i = 0; i < EMS_NX_PLANT; ++i) fprintf(f, ",%s", STATES[i]);
  for (int i = 0; i < EMS_NU; ++i) fprintf(f, ",%s", i < 4 ? INPUTS[i] : "u");
  fprintf(f, ",current_a,voltage_v\n");
  for (int k = 0; k < rows; ++k) {
    fprintf(f, "%.17g", k * EMS_CASE_PLANT_DT);
    for (int i = 0; i < EMS_NX_PLANT; ++i) fprintf(f, ",%.17g", rec_x[k * EMS_NX_PLANT + i]);
    for (int i = 0; i < EMS_NU; ++i) fprintf(f, ",%.17g", rec_u[k * EMS_NU + i]);
    fprintf(f, ",%.17g,%.17g\n", rec_i[k], rec_v[k]);
  }
  if (fclose(f)) return 1;
  const double *x = rec_x + (rows - 1) * EMS_NX_PLANT;
  double en = x[EMS_IP] - EMS_CASE_TARGET_N, ee = x[EMS_IP + 1] - EMS_CASE_TARGET_E,
         ed = x[EMS_IZ] - EMS_CASE_TARGET_D;
  double err = sqrt(en * en + ee * ee + ed * ed);
  int failures = 0;
  for (int k = 0; k < r.n_controls; ++k) failures += controls[k * EMS_CL_NCOL + EMS_NU + 1] != 0;
  printf("example_closed_loop: %d plant steps, %d control steps (%d not ok, the first is the "
         "cold start), final position error %.6f m -> %s\n",
         rows - 1, r.n_controls, failures, err, path);
  ems_free(m);
  return rows == EMS_CASE_STEPS + 1 && err <= 0.01 ? 0 : 1;
}
