/* ems_delay.c - input-delay compensation and the estimate check (energympc_delay.h).
 *
 * The code energympc/control/delay.py and energympc/supervisor/checks.py (EstimateCheck) call.
 * The numbers are computed in the order of the Python they replaced, so that a build without
 * FMA contraction gives its numbers bit for bit: numpy's norm of a short vector is one fused
 * multiply-add per entry, in order (OpenBLAS's ddot; as ems_pid.c), numpy's sum of four
 * products ((a0 + a1) + a2) + a3, Python's max(a, b) the first unless the second is larger,
 * bisect_right CPython's. The angle of the jump check is libm's acos, as the supervisor's
 * compiled period (CasADi's generated code) computes it: numpy's arccos (SVML on AVX-512
 * hosts) differs from it in the last bit for a few per cent of arguments. */
#include <math.h>

#include "energympc_delay.h"

#define CAP EMS_DELAY_CAPACITY
#define NU EMS_DELAY_NU
#define NX EMS_DELAY_NX
#define EPS EMS_DELAY_EPS_S

static double py_max(double a, double b) { return b > a ? b : a; }
static void copy(double *dst, const double *src, int n) {
  int i;
  for (i = 0; i < n; ++i) dst[i] = src[i];
}
/* entry k (0: the oldest) */
static double t_at(const ems_history *h, int k) { return h->t[(h->first + k) % CAP]; }
static const double *u_at(const ems_history *h, int k) { return h->u[(h->first + k) % CAP]; }
static void pop_oldest(ems_history *h) {
  copy(h->u_initial, u_at(h, 0), NU);
  ++h->dropped;
  h->first = (h->first + 1) % CAP;
  --h->count;
}

/* ---- the history --------------------------------------------------------------------- */
void ems_history_init(ems_history *h, const double *u_initial, double keep_s) {
  h->keep_s = keep_s;
  h->n_rings = 0;
  ems_history_reset(h, u_initial);
}

void ems_history_reset(ems_history *h, const double *u_initial) {
  int r;
  if (u_initial) copy(h->u_initial, u_initial, NU);
  h->first = h->count = 0;
  h->dropped = 0;
  for (r = 0; r < h->n_rings; ++r)
    ems_ring_fill(h, h->rings[r].times, h->rings[r].inputs, h->rings[r].n);
}

int ems_history_add(ems_history *h, double t_effect_s, const double *u) {
  long dropped = h->dropped;
  int r, k;
  if (h->count) t_effect_s = py_max(t_effect_s, t_at(h, h->count - 1));
  if (h->count == CAP) pop_oldest(h); /* more than CAP commands within keep_s */
  k = (h->first + h->count) % CAP;
  h->t[k] = t_effect_s;
  copy(h->u[k], u, NU);
  ++h->count;
  while (h->count > 2 && t_at(h, 1) < t_effect_s - h->keep_s) pop_oldest(h);
  for (r = 0; r < h->n_rings; ++r) { /* the newest command replaces the oldest slot */
    ems_ring *g = &h->rings[r];
    int head = (int)g->times[g->n];
    g->times[head] = t_effect_s;
    copy(g->inputs + NU * head, u, NU);
    head = (head + 1) % g->n;
    g->times[g->n] = head;
  }
  return (int)(h->dropped - dropped);
}

int ems_history_track(ems_history *h, double *times, double *inputs, int n) {
  ems_ring *g;
  if (h->n_rings >= EMS_DELAY_MAX_RINGS || n < 1) return -1;
  g = &h->rings[h->n_rings++];
  g->times = times;
  g->inputs = inputs;
  g->n = n;
  ems_ring_fill(h, times, inputs, n);
  return 0;
}

void ems_ring_fill(const ems_history *h, double *times, double *inputs, int n) {
  int m = h->count < n ? h->count : n, pad = n - m, k;
  for (k = 0; k < pad; ++k) {
    times[k] = EMS_DELAY_PAD_S;
    copy(inputs + NU * k, h->u_initial, NU);
  }
  for (k = 0; k < m; ++k) {
    times[pad + k] = t_at(h, h->count - m + k);
    copy(inputs + NU * (pad + k), u_at(h, h->count - m + k), NU);
  }
  times[n] = 0.0; /* the oldest slot: 0 */
}

int ems_ring_covers(const double *times, int n, double t) {
  return times[(int)times[n]] <= t + EPS;
}

int ems_history_entry_at(const ems_history *h, double t) {
  double x = t + EPS;
  int lo = 0, hi = h->count;
  while (lo < hi) { /* bisect_right */
    int mid = (lo + hi) / 2;
    if (x < t_at(h, mid))
      hi = mid;
    else
      lo = mid + 1;
  }
  return lo - 1;
}

const double *ems_history_input_at(const ems_history *h, double t) {
  int k = ems_history_entry_at(h, t);
  return k < 0 ? h->u_initial : u_at(h, k);
}

const double *ems_history_last(const ems_history *h) {
  return h->count ? u_at(h, h->count - 1) : h->u_initial;
}

int ems_history_switch_times(const ems_history *h, double t0, double t1, double *out, int max) {
  int k, n = 0;
  for (k = 0; k < h->count && n < max; ++k) {
    double tk = t_at(h, k);
    if (t0 + EPS < tk && tk < t1 - EPS) out[n++] = tk;
  }
  return n;
}

/* The pieces of [t0, t1] in order, each handed to emit (a nonzero return stops: -1). Scans
 * from the newest command backwards: the intervals asked for end near the present. */
typedef int (*piece_fn)(void *ctx, double a, double b, const double *u, int entry);

static int each_piece(const ems_history *h, double t0, double t1, int has_cut, double cut,
                      piece_fn emit, void *ctx) {
  double lo = t0 + EPS, hi = t1 - EPS, a = t0;
  int i = h->count, first, j, k;
  while (i > 0 && t_at(h, i - 1) >= hi) --i;
  first = i; /* entries [i, first) are the switch times, lo < t < hi */
  while (i > 0 && t_at(h, i - 1) > lo) --i;
  if (has_cut && !(lo < cut && cut < hi)) has_cut = 0;
  j = i - 1; /* the entry in force at a (-1: the initial input) */
  for (k = i; k <= first; ++k) {
    double b = k < first ? t_at(h, k) : t1;
    const double *u;
    while (j + 1 < h->count && t_at(h, j + 1) <= a + EPS) ++j;
    u = j < 0 ? h->u_initial : u_at(h, j);
    if (has_cut && a + EPS < cut && cut < b - EPS) {
      if (emit(ctx, a, cut, u, j)) return -1;
      a = cut;
    }
    if (emit(ctx, a, b, u, j)) return -1;
    a = b;
  }
  return 0;
}

typedef struct {
  double *a, *b;
  int *entry;
  int n, max;
} piece_buffers;

static int to_piece_buffers(void *ctx, double a, double b, const double *u, int entry) {
  piece_buffers *s = (piece_buffers *)ctx;
  (void)u;
  if (s->n >= s->max) return 1;
  s->a[s->n] = a;
  s->b[s->n] = b;
  s->entry[s->n++] = entry;
  return 0;
}

int ems_history_pieces(const ems_history *h, double t0, double t1, int has_cut, double cut,
                       double *a, double *b, int *entry, int max) {
  piece_buffers s;
  s.a = a;
  s.b = b;
  s.entry = entry;
  s.n = 0;
  s.max = max;
  return each_piece(h, t0, t1, has_cut, cut, to_piece_buffers, &s) ? -1 : s.n;
}

/* ---- the compensator ----------------------------------------------------------------- */
void ems_delay_init(ems_delay *d, const double *p, double delay_s, double max_step_s,
                    const double *u_initial, double keep_s) {
  copy(d->p, p, EMS_DELAY_NP);
  d->delay_s = delay_s;
  d->max_step_s = max_step_s;
  ems_history_init(&d->history, u_initial, keep_s);
}

int ems_delay_record(ems_delay *d, double t_sent_s, const double *u, double latency_s) {
  return ems_history_add(&d->history, t_sent_s + latency_s + d->delay_s, u);
}

/* Python's max(1, math.ceil(v)) of a finite v, as a double; -1 when v is not finite or the
 * count is beyond any interval asked for */
static double count_of(double v) {
  double n;
  if (!isfinite(v)) return -1.0;
  n = ceil(v);
  return n > 1.0 ? (n > EMS_DELAY_MAX_SUBSTEPS ? -1.0 : n) : 1.0;
}

/* The sub-steps of the pieces of [t0, t1] one at a time: emit is called for each, in order
 * (a nonzero return stops: -1); a piece of [a, b] is m = max(1, ceil((b - a) / h - 1e-9))
 * sub-steps of (b - a) / m (DelayCompensator._split). */
typedef int (*emit_fn)(void *ctx, const double *u, double dt);

typedef struct {
  const ems_delay *d;
  emit_fn emit;
  void *ctx;
  int total;
} splitter;

int ems_delay_split(const ems_delay *d, double a, double b, double *dt) {
  double m = count_of((b - a) / d->max_step_s - 1e-9);
  if (m < 0.0) return -1;
  *dt = (b - a) / m;
  return (int)m;
}

static int split_piece(void *ctx, double a, double b, const double *u, int entry) {
  splitter *s = (splitter *)ctx;
  double dt;
  int m = ems_delay_split(s->d, a, b, &dt), k;
  (void)entry;
  if (m < 0 || s->total + m > EMS_DELAY_MAX_SUBSTEPS) return 1;
  for (k = 0; k < m; ++k)
    if (s->emit(s->ctx, u, dt)) return 1;
  s->total += m;
  return 0;
}

static int each_substep(const ems_delay *d, double t0, double t1, int has_cut, double cut,
                        emit_fn emit, void *ctx) {
  splitter s;
  s.d = d;
  s.emit = emit;
  s.ctx = ctx;
  s.total = 0;
  return each_piece(&d->history, t0, t1, has_cut, cut, split_piece, &s) ? -1 : s.total;
}

typedef struct {
  double *u, *dt;
  int n, max;
} substep_buffers;

static int to_buffers(void *ctx, const double *u, double dt) {
  substep_buffers *s = (substep_buffers *)ctx;
  if (s->n < s->max) { /* the rest counted only */
    copy(s->u + NU * s->n, u, NU);
    s->dt[s->n] = dt;
  }
  ++s->n;
  return 0;
}

int ems_delay_substeps(const ems_delay *d, double t0, double t1, int has_cut, double cut,
                       double *u, double *dt, int max) {
  substep_buffers s;
  s.u = u;
  s.dt = dt;
  s.n = 0;
  s.max = max;
  return each_substep(d, t0, t1, has_cut, cut, to_buffers, &s) < 0 ? -1 : s.n;
}

int ems_delay_fill(const ems_delay *d, double t0, double t1, double *u, double *dt, int max) {
  int n = ems_delay_substeps(d, t0, t1, 0, 0.0, u, dt, max), k;
  if (n < 0 || n > max) return 0;
  for (k = n; k < max; ++k) dt[k] = 0.0;
  return 1;
}

typedef struct {
  ems_delay *d;
  double x[2][NX]; /* the state, in one of the two (the step reads one, writes the other) */
  int cur;
} rk4_state;

static int rk4_substep(void *ctx, const double *u, double dt) {
  rk4_state *s = (rk4_state *)ctx;
  ems_delay *d = s->d;
  if (dt == 0.0) return 0; /* a piece of no length: the state as it is */
  d->arg[0] = s->x[s->cur];
  d->arg[1] = u;
  d->arg[2] = d->p;
  d->arg[3] = &dt;
  d->res[0] = s->x[1 - s->cur];
  ems_delay_step(d->arg, d->res, d->iw, d->w, 0);
  s->cur = 1 - s->cur;
  return 0;
}

int ems_delay_propagate(ems_delay *d, double t0, const double *x0, double t1, int has_cut,
                        double cut, double *x) {
  rk4_state s;
  double q2 = 0.0, nq;
  int i;
  if (t1 <= t0) {
    copy(x, x0, NX);
    return 0;
  }
  s.d = d;
  s.cur = 0;
  copy(s.x[0], x0, NX);
  if (each_substep(d, t0, t1, has_cut, cut, rk4_substep, &s) < 0) return -1;
  copy(x, s.x[s.cur], NX);
  for (i = 0; i < 4; ++i) q2 = fma(x[EMS_DELAY_IQ + i], x[EMS_DELAY_IQ + i], q2);
  nq = sqrt(q2); /* np.linalg.norm of the quaternion */
  for (i = 0; i < 4; ++i) x[EMS_DELAY_IQ + i] /= nq;
  return 0;
}

/* ---- the estimate check -------------------------------------------------------------- */
void ems_estimate_init(ems_estimate *e, double jump_position_m, double jump_velocity_mps,
                       double jump_attitude_deg) {
  e->jump_position_m = jump_position_m;
  e->jump_velocity_mps = jump_velocity_mps;
  e->jump_attitude_deg = jump_attitude_deg;
  ems_estimate_reset(e, 0.0, 0);
}

static int all_finite(const double *x) {
  int i;
  for (i = 0; i < NX; ++i)
    if (!isfinite(x[i])) return 0;
  return 1;
}

void ems_estimate_reset(ems_estimate *e, double t0, const double *x0) {
  e->has_t = e->has_good_t = e->has_x = e->has_next = 0;
  if (x0 && all_finite(x0)) {
    e->has_t = e->has_good_t = e->has_x = 1;
    e->last_t = e->last_good_t = t0;
    copy(e->last_x, x0, NX);
  }
}

int ems_estimate_start(const ems_estimate *e, double t, double *t0, double *x0,
                       double *x_pred) {
  if (!(e->has_x && e->has_t && e->last_good_t == e->last_t && t > e->last_t)) return 0;
  *t0 = e->last_t;
  copy(x0, e->last_x, NX);
  if (e->has_next && fabs(e->next_t - t) <= 1e-9) {
    copy(x_pred, e->next_x, NX);
    return 2;
  }
  return 1;
}

int ems_estimate_begin(const ems_estimate *e, double t, const double *x_meas, double *t0,
                       double *x0) {
  double unused[NX];
  if (!x_meas || !all_finite(x_meas)) {
    int i;
    if (!e->has_x) {
      for (i = 0; i < NX; ++i) x0[i] = 0.0; /* level, at rest at the origin */
      x0[EMS_DELAY_IQ] = 1.0;
      return EMS_EST_HOVER;
    }
    /* from the last finite estimate at its own time: after several non-finite periods in a
     * row, the prediction spans all of them (from last_t it would lag a period per extra one) */
    *t0 = e->last_good_t;
    copy(x0, e->last_x, NX);
    return EMS_EST_DEAD_RECKON;
  }
  return ems_estimate_start(e, t, t0, x0, unused) ? EMS_EST_CHECK : EMS_EST_OK;
}

/* |a - b| of 3 entries from k: numpy's norm, one fused multiply-add an entry */
static double distance3(const double *a, const double *b, int k) {
  double s = 0.0;
  int i;
  for (i = 0; i < 3; ++i) {
    double e = a[k + i] - b[k + i];
    s = fma(e, e, s);
  }
  return sqrt(s);
}

int ems_estimate_jump(const ems_estimate *e, const double *x_meas, const double *x_pred,
                      double *jump) {
  const double *q = x_meas + EMS_DELAY_IQ, *r = x_pred + EMS_DELAY_IQ;
  /* quaternion.angle_error_rad: 2 acos(clip(|sum q r|, -1, 1)) */
  double dot = fabs(((q[0] * r[0] + q[1] * r[1]) + q[2] * r[2]) + q[3] * r[3]);
  dot = dot < -1.0 ? -1.0 : (dot > 1.0 ? 1.0 : dot);
  jump[0] = distance3(x_meas, x_pred, EMS_DELAY_IP);
  jump[1] = distance3(x_meas, x_pred, EMS_DELAY_IV);
  jump[2] = 2.0 * acos(dot);
  return ems_estimate_jump_fault(e, jump);
}

int ems_estimate_jump_fault(const ems_estimate *e, const double *jump) {
  /* math.degrees: x * (180 / pi) */
  return jump[0] > e->jump_position_m || jump[1] > e->jump_velocity_mps ||
         jump[2] * (180.0 / 3.14159265358979323846) > e->jump_attitude_deg;
}

void ems_estimate_accept(ems_estimate *e, double t, const double *x, int nonfinite,
                         double t_next, const double *x_next) {
  if (!nonfinite) {
    e->has_good_t = e->has_x = 1;
    e->last_good_t = t;
    copy(e->last_x, x, NX);
    e->has_next = x_next != 0;
    if (x_next) {
      e->next_t = t_next;
      copy(e->next_x, x_next, NX);
    }
  } else {
    e->has_next = 0;
  }
  e->has_t = 1;
  e->last_t = t;
}

int ems_estimate_check(const ems_estimate *e, ems_delay *d, double t, const double *x_meas,
                       const double *jump, double *x) {
  double t0 = 0.0, x0[NX], x_pred[NX], dist[3];
  int code;
  if (jump) {
    copy(x, x_meas, NX);
    return ems_estimate_jump_fault(e, jump) ? EMS_EST_JUMP : 0;
  }
  code = ems_estimate_begin(e, t, x_meas, &t0, x0);
  if (code == EMS_EST_HOVER) {
    copy(x, x0, NX);
    return EMS_EST_NONFINITE;
  }
  if (code == EMS_EST_DEAD_RECKON)
    return ems_delay_propagate(d, t0, x0, t, 0, 0.0, x) ? -1 : EMS_EST_NONFINITE;
  copy(x, x_meas, NX);
  if (code == EMS_EST_OK) return 0;
  if (ems_delay_propagate(d, t0, x0, t, 0, 0.0, x_pred)) return -1;
  return ems_estimate_jump(e, x_meas, x_pred, dist) ? EMS_EST_JUMP : 0;
}
