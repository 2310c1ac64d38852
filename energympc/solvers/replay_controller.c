/* replay_controller.c - the exported supervised controller (energympc_controller.h) replayed on
 * a recorded flight: every control period's time, state estimate, injected latency and failure,
 * cell-voltage limit, and every reference request's times and rows, as a flight of the Python
 * binding (energympc.supervisor.compiled) recorded them; the commands, release times and modes
 * compared with the recorded ones. So that the exported C, built for another target (aarch64
 * under qemu-user), is shown to command what the flight commanded (tests/test_export_c.py).
 * Not part of the export: it is built beside the exported project's files.
 *
 * argv: config.bin (the ems_controller_config's bytes; its two pointers are set here), or
 *       "defaults" (the export's ems_controller_defaults)
 *       trace.bin  (doubles: t0, has_x0, x0 (EMS_CTRL_NX), periods, then each period: t,
 *                  x_meas (EMS_CTRL_NX), inject_ms, failed, has_v_min, v_min, calls, each: n,
 *                  times (n), rows (n EMS_SHAPE_NREF); then u (EMS_CTRL_NU), latency_s, mode)
 * stdout: "periods P max_u_diff D max_latency_diff L mode_mismatches M reference_mismatches R"
 * Exit status 0 when it ran (the numbers say how well it matched), 2 on bad input. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "energympc_controller.h"
#include "energympc_controller_defaults.h"

#define MAX_CALLS 8

typedef struct { /* the recorded reference requests of the period being replayed */
  int calls, next, mismatches;
  int n[MAX_CALLS];
  const double *times[MAX_CALLS], *rows[MAX_CALLS];
} replay;

static void reference(void *user, int n, const double *times_s, double *rows) {
  replay *r = (replay *)user;
  int k, ok = r->next < r->calls && r->n[r->next] == n;
  for (k = 0; ok && k < n; ++k) ok = times_s[k] == r->times[r->next][k];
  if (!ok) {
    ++r->mismatches;
    for (k = 0; k < n * EMS_SHAPE_NREF; ++k) rows[k] = NAN;
    return;
  }
  memcpy(rows, r->rows[r->next], sizeof(double) * (size_t)n * EMS_SHAPE_NREF);
  ++r->next;
}

static double *read_all(const char *path, long *count) {
  FILE *f = fopen(path, "rb");
  double *buf;
  long size;
  if (!f) return 0;
  fseek(f, 0, SEEK_END);
  size = ftell(f);
  fseek(f, 0, SEEK_SET);
  buf = (double *)malloc((size_t)size + 8);
  if (!buf || fread(buf, 1, (size_t)size, f) != (size_t)size) {
    fclose(f);
    free(buf);
    return 0;
  }
  fclose(f);
  *count = size;
  return buf;
}

int main(int argc, char **argv) {
  long cfg_bytes = 0, trace_bytes = 0, pos = 0, periods, p;
  double *cfg_buf, *tr, max_u = 0.0, max_lat = 0.0, u[EMS_CTRL_NU];
  ems_controller_config cfg;
  ems_controller_info info;
  ems_controller *c;
  void *work;
  replay r;
  int modes = 0, k, i;
  if (argc != 3) return 2;
  tr = read_all(argv[2], &trace_bytes);
  if (strcmp(argv[1], "defaults") == 0) { /* the export's own config */
    cfg = ems_controller_defaults;
    cfg_buf = 0;
  } else {
    cfg_buf = read_all(argv[1], &cfg_bytes);
    if (!cfg_buf || cfg_bytes != (long)sizeof(cfg)) {
      fprintf(stderr, "replay: config of %ld bytes, expected %ld\n", cfg_bytes, (long)sizeof(cfg));
      return 2;
    }
    memcpy(&cfg, cfg_buf, sizeof(cfg));
  }
  if (!tr) return 2;
  memset(&r, 0, sizeof(r));
  cfg.reference = reference;
  cfg.user = &r;
  work = malloc(ems_controller_workspace_size());
  c = ems_controller_init(work, ems_controller_workspace_size(), &cfg);
  if (!c) return 2;
  ems_controller_reset(c, tr[0], tr[1] != 0.0 ? tr + 2 : 0);
  pos = 2 + EMS_CTRL_NX;
  periods = (long)tr[pos++];
  for (p = 0; p < periods; ++p) {
    double t, *x;
    if (pos + 1 + EMS_CTRL_NX + 5 > trace_bytes / 8) return 2; /* (the trace ends early) */
    t = tr[pos], x = tr + pos + 1;
    pos += 1 + EMS_CTRL_NX;
    if (tr[pos] != 0.0) ems_controller_inject_latency(c, tr[pos]);
    if (tr[pos + 1] != 0.0) ems_controller_inject_failure(c);
    if (tr[pos + 2] != 0.0) ems_controller_set_v_min_cell_v(c, tr[pos + 3]);
    pos += 4;
    r.calls = (int)tr[pos++];
    r.next = 0;
    for (k = 0; k < r.calls && k < MAX_CALLS; ++k) {
      if (pos + 1 > trace_bytes / 8) return 2;
      r.n[k] = (int)tr[pos++];
      if (r.n[k] < 1 || pos + (long)r.n[k] * (1 + EMS_SHAPE_NREF) > trace_bytes / 8) return 2;
      r.times[k] = tr + pos;
      r.rows[k] = tr + pos + r.n[k];
      pos += r.n[k] * (1 + EMS_SHAPE_NREF);
    }
    if (r.calls > MAX_CALLS || pos + EMS_CTRL_NU + 2 > trace_bytes / 8) return 2;
    ems_controller_step(c, t, x, u, &info);
    for (i = 0; i < EMS_CTRL_NU; ++i) {
      double d = fabs(u[i] - tr[pos + i]);
      if (!(d <= max_u)) max_u = d;
    }
    if (!(fabs(info.latency_s - tr[pos + EMS_CTRL_NU]) <= max_lat))
      max_lat = fabs(info.latency_s - tr[pos + EMS_CTRL_NU]);
    modes += info.mode != (int)tr[pos + EMS_CTRL_NU + 1];
    pos += EMS_CTRL_NU + 2;
    if (r.next != r.calls) ++r.mismatches;
  }
  printf("periods %ld max_u_diff %.3e max_latency_diff %.3e mode_mismatches %d "
         "reference_mismatches %d\n",
         periods, max_u, max_lat, modes, r.mismatches);
  free(work);
  free(cfg_buf);
  free(tr);
  return 0;
}
