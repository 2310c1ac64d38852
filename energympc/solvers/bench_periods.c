/* bench_periods.c - the exported controller's work, one control period at a time, for a
 * deterministic count of it (energympc.bench.instructions; issue 20, Build 2). Not part of the
 * export: it is built beside the exported project's files, with the export's flags.
 *
 * Flies the benchmark case of energympc_defaults.h from the pre-flight solve (the whole
 * cold-start SQP before the first period, not counted): the plant ems_plant at 1 / EMS_CASE_PLANT_DT,
 * a command every EMS_CASE_RATIO plant steps, applied EMS_CASE_DELAY_S after it was computed
 * (a plant step is split at that instant), the quaternion renormalised; the power module samples
 * the pack's voltage and current at rate_hz (Gaussian noise, then quantised), each sample arrives
 * latency_s after it was taken. Per control period the on-board controller does what
 * ems_bench_period does, and nothing else is in it:
 *   the battery EKF on the samples that arrived since the last period (ems_ekf_update each, in
 *   arrival order), then predicted to now (ems_ekf_predict); its SOC and RC voltages in the
 *   measured state's battery entries; the NMPC step (ems_step_measured: preparation, feedback);
 *   its command (ems_get_u0).
 * The plant, the power module, the fault injection and the command's sanitising (the simulator's)
 * run outside it, so that callgrind --toggle-collect=ems_bench_period
 * --dump-after=ems_bench_period counts the controller alone, one dump per period. As more of the
 * controller moves to C, its per-period entry point goes in ems_bench_period.
 *
 * Faulted flight (flight 1; k counts the periods from 0), so that the worst-case paths run:
 *   k % 10 == 3   the state estimate is NaN (estimator dropout): EMS_NONFINITE, the fallback
 *   k % 10 == 5   the QP capped at one active-set iteration: the QP fails (EMS_QP_MAX_ITER)
 *   k % 10 == 7   ems_discard_plan before the step (a plan lost in flight): a real-time cold
 *                 start, one Gauss-Newton step a period until its plan settles (EMS_WARMING)
 *   the power module's samples held back while k % 25 is in 10..23 and delivered at once at
 *   k % 25 == 24 (a bus stall: a burst of EKF updates in one period), and every 7th sample's
 *   voltage NaN (the EKF rejects it).
 *
 * stdin: flight duration_s plant_repeat cold_iterations rate_hz v_noise_v i_noise_a v_res_v
 *        i_res_a latency_s seed   (plant_repeat: the plant step evaluated that many times, the
 *        same result each time: more plant work, the same flight; cold_iterations: the
 *        cold-start SQP's cap, 0 for the export's EMS_DEFAULT_COLD_ITERATIONS)
 * stdout: a header, then one CSV row per period; the last line "# final_position_error_m E".
 * Exit status 0 if the flight ran, 2 on bad input, 1 otherwise. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "energympc_defaults.h"
#include "energympc_ekf.h"
#include "energympc_nmpc.h"
#include "ems_ekf_defaults.h"

int ems_plant(const double **arg, double **res, long long *iw, double *w, int mem);

#define NX EMS_NX_PLANT
#define NU EMS_NU
#define QMAX 64 /* pending commands */
#define PREROLL_S 1.0 /* the power module's samples on the pad before take-off */

typedef struct { /* the on-board controller: what one period's work reads and changes */
  ems_nmpc *m;
  ems_ekf ekf;
} bench_controller;

typedef struct { /* a power-module sample: time taken [s], pack voltage [V], current [A] */
  double t_s, voltage_v, current_a, arrival_s;
} sample;

typedef struct { /* the sensor model (energympc.simulation.sensors.PowerModule) */
  double rate_hz, v_noise_v, i_noise_a, v_res_v, i_res_a, latency_s;
  unsigned long long rng;
} power_module;

/* one control period of the on-board controller (the counted work: see the top) */
void ems_bench_period(bench_controller *c, double t, const double *x_plant, const sample *s,
                      int n, double *u);

static void controller_step(bench_controller *c, double t, const double *x_plant,
                            const sample *s, int n, double *u) {
  double x[EMS_NX];
  ems_ekf_estimate est;
  int j;
  for (j = 0; j < n; ++j) ems_ekf_update(&c->ekf, s[j].t_s, s[j].voltage_v, s[j].current_a, &est);
  ems_ekf_predict(&c->ekf, t, &est);
  memcpy(x, x_plant, sizeof(x));
  x[EMS_ISOC] = est.soc_pct;
  for (j = 0; EMS_IRC + j < EMS_NX && j < EMS_EKF_NRC; ++j) x[EMS_IRC + j] = est.x[1 + j];
  ems_step_measured(c->m, t, x, NULL);
  ems_get_u0(c->m, u);
}

void ems_bench_period(bench_controller *c, double t, const double *x_plant, const sample *s,
                      int n, double *u) {
  controller_step(c, t, x_plant, s, n, u);
}

/* called through a volatile pointer: never inlined nor cloned, so callgrind sees every call */
static void (*volatile period_fn)(bench_controller *, double, const double *, const sample *,
                                  int, double *) = ems_bench_period;

static double uniform(unsigned long long *state) { /* splitmix64, in (0, 1) */
  unsigned long long z = (*state += 0x9E3779B97F4A7C15ULL);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  z ^= z >> 31;
  return ((double)(z >> 11) + 0.5) / 9007199254740992.0;
}

static double gauss(unsigned long long *state) { /* Box-Muller, one of the pair */
  double a = uniform(state), b = uniform(state);
  return sqrt(-2.0 * log(a)) * cos(6.283185307179586 * b);
}

static double quantise(double v, double q) { return q > 0 ? q * floor(v / q + 0.5) : v; }

static sample measure(power_module *pm, double t, double voltage_v, double current_a) {
  sample s;
  s.t_s = t;
  s.voltage_v = quantise(voltage_v + pm->v_noise_v * gauss(&pm->rng), pm->v_res_v);
  s.current_a = quantise(current_a + pm->i_noise_a * gauss(&pm->rng), pm->i_res_a);
  s.arrival_s = t + pm->latency_s;
  return s;
}

static void plant_step(int repeat, const double *x, const double *u, double h, double *xn,
                       double *cur, double *volt) {
  static double w[EMS_PLANT_SZ_W + 1], loss;
  static const double wind[3] = {0.0, 0.0, 0.0};
  const double *arg[EMS_PLANT_SZ_ARG + 1];
  double *res[EMS_PLANT_SZ_RES + 1];
  int r;
  arg[0] = x, arg[1] = u, arg[2] = ems_default_model, arg[3] = wind, arg[4] = &h;
  res[0] = xn, res[1] = cur, res[2] = volt, res[3] = &loss;
  for (r = 0; r < repeat; ++r) ems_plant(arg, res, NULL, w, 0);
}

static double clipd(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* the pack at rest at the case's SOC: n_s OCV from the export's table (linear between points) */
static double rest_voltage_v(double soc_pct) {
  double k = clipd(soc_pct, 0.0, 100.0) / 100.0 * (EMS_EKF_GRID - 1);
  int i = (int)k < EMS_EKF_GRID - 1 ? (int)k : EMS_EKF_GRID - 2;
  return ems_ekf_default_ocv_v[i] + (k - i) * (ems_ekf_default_ocv_v[i + 1] -
                                               ems_ekf_default_ocv_v[i]);
}

static int cold_iterations = EMS_DEFAULT_COLD_ITERATIONS;

static int setup(bench_controller *c) {
  int bad;
  c->m = ems_create();
  if (!c->m) return 1;
  bad = ems_set_params(c->m, ems_default_params);
  bad |= ems_set_input_bounds(c->m, ems_default_u_lo, ems_default_u_hi);
  bad |= ems_set_limits(c->m, EMS_DEFAULT_Z_MAX, EMS_DEFAULT_ENERGY_EPS, EMS_DEFAULT_SOC_RESERVE);
  bad |= ems_set_initial_input(c->m, ems_default_u_hover);
  bad |= ems_set_options(c->m, cold_iterations, EMS_DEFAULT_SQP_TOL);
  bad |= ems_set_max_plan_age(c->m, EMS_DEFAULT_MAX_PLAN_AGE_S);
  bad |= ems_set_realtime_cold(c->m, EMS_DEFAULT_REALTIME_COLD, EMS_DEFAULT_COLD_SETTLE_M);
  bad |= ems_set_qp_options(c->m, EMS_DEFAULT_QP_MAX_ITER, EMS_DEFAULT_QP_TOL,
                            ems_default_params[EMS_P_REG] > 1e-12 ? ems_default_params[EMS_P_REG]
                                                                  : 1e-12);
  ems_ekf_init(&c->ekf, ems_ekf_default_pack, ems_ekf_default_noise,
               ems_ekf_default_r0_pack_ohm, NAN, ems_ekf_default_ocv_v);
  return bad;
}

/* the fault of period k of the faulted flight, set before its step (0: none) */
static int inject(ems_nmpc *m, int k, double *x_meas) {
  double reg = ems_default_params[EMS_P_REG] > 1e-12 ? ems_default_params[EMS_P_REG] : 1e-12;
  int i;
  switch (k % 10) {
  case 3:
    for (i = 0; i < NX; ++i) x_meas[i] = NAN;
    return 1;
  case 5:
    ems_set_qp_options(m, 1, EMS_DEFAULT_QP_TOL, reg);
    return 2;
  case 7:
    ems_discard_plan(m);
    return 3;
  default:
    return 0;
  }
}

static void restore(ems_nmpc *m, int fault) {
  double reg = ems_default_params[EMS_P_REG] > 1e-12 ? ems_default_params[EMS_P_REG] : 1e-12;
  if (fault == 2) ems_set_qp_options(m, EMS_DEFAULT_QP_MAX_ITER, EMS_DEFAULT_QP_TOL, reg);
}

int main(void) {
  static bench_controller c;
  power_module pm;
  int flight, repeat, cold, n_steps, n_samples = 0, next = 0, n_ctrl = 0, k, i, j;
  double duration_s, u_applied[NU], u_last[NU], x[NX], xn[NX], x_meas[NX], cur, volt;
  double q_t[QMAX], q_u[QMAX][NU];
  int q_head = 0, q_len = 0;
  unsigned long long seed;
  sample *s;
  if (scanf("%d %lf %d %d %lf %lf %lf %lf %lf %lf %llu", &flight, &duration_s, &repeat, &cold,
            &pm.rate_hz, &pm.v_noise_v, &pm.i_noise_a, &pm.v_res_v, &pm.i_res_a, &pm.latency_s,
            &seed) != 11 || (flight != 0 && flight != 1) || !(duration_s > 0) ||
      duration_s > 600 || repeat < 1 || cold < 0 || !(pm.rate_hz > 0) || pm.rate_hz > 1e3 ||
      !(pm.latency_s >= 0)) {
    fprintf(stderr, "bench_periods: expected on stdin: flight (0|1) duration_s (0, 600] "
                    "plant_repeat (>= 1) cold_iterations (>= 0) rate_hz (0, 1000] v_noise_v "
                    "i_noise_a v_res_v i_res_a latency_s (>= 0) seed\n");
    return 2;
  }
  pm.rng = seed;
  if (cold > 0) cold_iterations = cold;
  n_steps = (int)floor(duration_s / EMS_CASE_PLANT_DT + 0.5);
  s = malloc(sizeof(sample) * (size_t)(n_steps * EMS_CASE_PLANT_DT * pm.rate_hz + 8));
  if (!s || setup(&c)) return 1;
  memcpy(x, ems_case_x0, sizeof(x));
  for (i = 0; i < NU; ++i)
    u_applied[i] = u_last[i] = clipd(ems_case_u_start[i], ems_default_u_lo[i],
                                     ems_default_u_hi[i]);
  { /* the pre-roll on the pad (before the flight, not counted): the filter starts from it */
    double v_rest = rest_voltage_v(x[EMS_ISOC]), t;
    sample r;
    ems_ekf_estimate est;
    for (j = 0; (t = -PREROLL_S + j / pm.rate_hz) < -1e-9; ++j) {
      r = measure(&pm, t, v_rest, 0.0);
      ems_ekf_update(&c.ekf, r.t_s, r.voltage_v, r.current_a, &est);
    }
  }
  { /* the pre-flight solve (not counted): the first step after ems_create is the whole
     * cold-start SQP; the periods start warm from its plan */
    double u_pre[NU];
    controller_step(&c, 0.0, x, NULL, 0, u_pre);
  }
  plant_step(repeat, x, u_applied, 0.0, xn, &cur, &volt);
  s[n_samples++] = measure(&pm, 0.0, volt, cur);
  printf("period,t_s,fault,status,cold_start,iterations,qp_iterations,factorizations,"
         "ekf_samples,fly\n");
  for (k = 0; k < n_steps; ++k) {
    const double t = k * EMS_CASE_PLANT_DT;
    if (k % EMS_CASE_RATIO == 0) {
      int fault = 0, first = next, held = 0;
      double u_cmd[NU];
      memcpy(x_meas, x, sizeof(x));
      if (flight == 1) {
        int p = n_ctrl % 25;
        held = p >= 10 && p <= 23;
        fault = inject(c.m, n_ctrl, x_meas);
      }
      while (!held && next < n_samples && s[next].arrival_s <= t + 1e-12) ++next;
      period_fn(&c, t, x_meas, s + first, next - first, u_cmd);
      if (flight == 1) restore(c.m, fault);
      {
        const ems_info *info = ems_last_info(c.m);
        printf("%d,%.6f,%d,%d,%d,%d,%d,%d,%d,%d\n", n_ctrl, t, fault, info->status,
               info->cold_start, info->iterations, info->qp_iterations, info->factorizations,
               next - first, info->fly);
      }
      for (i = 0; i < NU; ++i) /* the simulator's sanitising: keep the last finite command */
        u_cmd[i] = clipd(isfinite(u_cmd[i]) ? u_cmd[i] : u_last[i], ems_default_u_lo[i],
                         ems_default_u_hi[i]);
      memcpy(u_last, u_cmd, sizeof(u_last));
      q_t[(q_head + q_len) % QMAX] = t + EMS_CASE_DELAY_S;
      memcpy(q_u[(q_head + q_len) % QMAX], u_cmd, sizeof(u_cmd));
      ++q_len;
      ++n_ctrl;
    }
    { /* integrate over [t, t + dt], split where a delayed command takes effect */
      double tau = t, t_end = t + EMS_CASE_PLANT_DT, nq = 0;
      while (tau < t_end - 1e-12) {
        double t_next = t_end;
        if (q_len && q_t[q_head] <= tau + 1e-12) {
          memcpy(u_applied, q_u[q_head], sizeof(u_applied));
          q_head = (q_head + 1) % QMAX, --q_len;
          continue;
        }
        if (q_len && q_t[q_head] < t_end) t_next = q_t[q_head];
        plant_step(repeat, x, u_applied, t_next - tau, xn, &cur, &volt);
        memcpy(x, xn, sizeof(x));
        tau = t_next;
      }
      for (i = EMS_IQ; i < EMS_IQ + 4; ++i) nq += x[i] * x[i];
      for (i = EMS_IQ; i < EMS_IQ + 4; ++i) x[i] /= sqrt(nq);
      if (floor((t_end + 1e-9) * pm.rate_hz) > floor((t + 1e-9) * pm.rate_hz)) {
        plant_step(repeat, x, u_applied, 0.0, xn, &cur, &volt); /* the pack now */
        s[n_samples] = measure(&pm, t_end, volt, cur);
        if (flight == 1 && n_samples % 7 == 6) s[n_samples].voltage_v = NAN;
        ++n_samples;
      }
    }
  }
  {
    double en = x[EMS_IP] - EMS_CASE_TARGET_N, ee = x[EMS_IP + 1] - EMS_CASE_TARGET_E,
           ed = x[EMS_IZ] - EMS_CASE_TARGET_D;
    printf("# final_position_error_m %.9g\n", sqrt(en * en + ee * ee + ed * ed));
  }
  ems_free(c.m);
  free(s);
  return 0;
}
