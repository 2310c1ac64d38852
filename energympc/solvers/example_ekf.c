/* example_ekf.c - runs the exported battery EKF (energympc_ekf.h; the pack and noise of
 * ems_ekf_defaults.c) over measured samples and writes one CSV row per sample.
 *   usage: example_ekf samples.csv out.csv [initial_soc_pct]
 * samples.csv: a header line, then rows "t_s,voltage_v,current_a" in arrival order ("nan" is a
 * non-finite sample); without initial_soc_pct the start is from the first voltage.
 * out.csv: t_s, accepted, reason, soc_pct, soc_std_pct, the state, innovation_v,
 * innovation_std_v, nis, resting_voltage_v, the covariance (row-major, P_r_c).
 * Exit status 0 if every row was read and written, 1 otherwise. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "energympc_ekf.h"
#include "ems_ekf_defaults.h"

static ems_ekf filter; /* static storage: the example allocates nothing */
static const char *STATES[EMS_EKF_NX] = {EMS_EKF_STATE_NAMES};

static int parse(const char *line, double *v) {
  char *end;
  int k;
  for (k = 0; k < 3; ++k) {
    v[k] = strtod(line, &end);
    if (end == line) return 0;
    line = end;
    if (k < 2) {
      if (*line != ',') return 0;
      ++line;
    }
  }
  return 1;
}

static void write_row(FILE *out, const ems_ekf_estimate *s) {
  int k;
  fprintf(out, "%.17g,%d,%d,%.17g,%.17g", s->t_s, s->accepted, s->reason, s->soc_pct,
          s->soc_std_pct);
  for (k = 0; k < EMS_EKF_NX; ++k) fprintf(out, ",%.17g", s->x[k]);
  fprintf(out, ",%.17g,%.17g,%.17g,%.17g", s->innovation_v, s->innovation_std_v, s->nis,
          s->resting_voltage_v);
  for (k = 0; k < EMS_EKF_NX * EMS_EKF_NX; ++k) fprintf(out, ",%.17g", s->covariance[k]);
  fputc('\n', out);
}

int main(int argc, char **argv) {
  char line[512];
  double soc0 = argc > 3 ? strtod(argv[3], NULL) : NAN, v[3];
  FILE *in, *out;
  ems_ekf_estimate est;
  int r, c, ok = 1;
  if (argc < 3) {
    fprintf(stderr, "usage: example_ekf samples.csv out.csv [initial_soc_pct]\n");
    return 1;
  }
  in = fopen(argv[1], "r");
  out = fopen(argv[2], "w");
  if (!in || !out || !fgets(line, sizeof line, in)) {
    fprintf(stderr, "example_ekf: cannot read %s or write %s\n", argv[1], argv[2]);
    return 1;
  }
  ems_ekf_init(&filter, ems_ekf_default_pack, ems_ekf_default_noise,
               ems_ekf_default_r0_pack_ohm, soc0, ems_ekf_default_ocv_v);
  fprintf(out, "t_s,accepted,reason,soc_pct,soc_std_pct");
  for (r = 0; r < EMS_EKF_NX; ++r) fprintf(out, ",%s", STATES[r]);
  fprintf(out, ",innovation_v,innovation_std_v,nis,resting_voltage_v");
  for (r = 0; r < EMS_EKF_NX; ++r)
    for (c = 0; c < EMS_EKF_NX; ++c) fprintf(out, ",P_%d_%d", r, c);
  fputc('\n', out);
  while (fgets(line, sizeof line, in)) {
    if (!parse(line, v)) {
      fprintf(stderr, "example_ekf: bad row: %s", line);
      ok = 0;
      break;
    }
    ems_ekf_update(&filter, v[0], v[1], v[2], &est);
    write_row(out, &est);
  }
  fclose(in);
  if (fclose(out) != 0) ok = 0;
  return ok ? 0 : 1;
}
