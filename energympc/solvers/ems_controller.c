/* ems_controller.c - the supervised controller's period (energympc_controller.h).
 *
 * The composition of energympc/supervisor/supervisor.py's Supervisor.step, part for part and in
 * its order (the step's helpers keep its names: estimate, safe, solve_primary, battery_limits,
 * hand_over, command, release_ms); the parts are the C the Python supervisor calls, the
 * kernels the C StepKernels calls (energympc/supervisor/kernels.py). Python's min(a, b) is a
 * unless b < a, max(a, b) a unless b > a; numpy's norm of the quaternion one fused
 * multiply-add an entry (as ems_delay.c). */
#include <math.h>
#include <string.h>

#include "energympc_controller.h"

#define NX EMS_CTRL_NX
#define NU EMS_CTRL_NU
#define NODES EMS_CTRL_NODES
#define NREF EMS_CTRL_NREF
#define NR EMS_SHAPE_NREF
#define RING EMS_KERN_RING
#define SEG EMS_KERN_SEGMENTS
#define NXP (EMS_DELAY_NX) /* the plan's states: the plant's (a reduced OCP's padded) */

struct ems_controller {
  ems_controller_config cfg;
  ems_nmpc *nmpc;
  ems_modes modes;
  ems_primary_check check;
  ems_shaper shaper;
  ems_pid pid;
  ems_delay comp;     /* the supervisor's compensator (the commands sent) */
  ems_delay pid_comp; /* the PID's own (its commands since the hand-over) */
  ems_estimate est;
  ems_battery batt;
  /* the pre kernel's inputs and outputs (its ring: the last RING commands of comp) */
  double x_meas[NX], x_last[NX], U_check[NU * SEG], DT_check[SEG], ring_t[RING + 1];
  double ring_u[NU * RING], times[3], h;
  double x_pred[NX], x_hat[NX], x_next[NX], jump[3], fits;
  int check_filled; /* DT_check holds sub-steps (else zeros) */
  /* the post kernel's */
  double px[NX], pu_last[NU], X[NXP * NODES], U[NU * NODES], pu[NU], lo_tol[NU], hi_tol[NU];
  double us[2], de, horizon, land[3];
  double v[NODES + 2], out[5];
  const double *k_arg[EMS_KERN_SZ_ARG];
  double *k_res[EMS_KERN_SZ_RES];
  long long k_iw[EMS_KERN_SZ_IW];
  double k_w[EMS_KERN_SZ_W];
  /* the run */
  int initialised, deadline_misses, reserve_lowered;
  int has_prev_plan;
  double prev_t[NODES], prev_p[3 * NODES]; /* the last finite plan: times, positions */
  double inject_ms;
  int fail_now; /* this period's NMPC step is failed (ems_controller_inject_failure) */
  double u_failed[NU];
  double v_min_now, v_min_next; /* the NMPC's cell-voltage limit, and one set for its next step */
  int has_v_min_next;
  double now_t, now_row[NR]; /* the reference at the last safe(), before the clamp */
  int now_valid;
  double ref_times[NREF], ref_rows[NREF * NR];
};

static double py_min(double a, double b) { return b < a ? b : a; }
static double py_max(double a, double b) { return b > a ? b : a; }
static void copy(double *dst, const double *src, int n) {
  int i;
  for (i = 0; i < n; ++i) dst[i] = src[i];
}
static int all_finite(const double *x, int n) {
  int i;
  for (i = 0; i < n; ++i)
    if (!isfinite(x[i])) return 0;
  return 1;
}
static int bits(int b) {
  int n = 0;
  for (; b; b &= b - 1) ++n;
  return n;
}

static size_t head_size(void) { return (sizeof(struct ems_controller) + 63) / 64 * 64; }

size_t ems_controller_workspace_size(void) {
  size_t m = ems_workspace_size();
  return m ? head_size() + m : 0;
}

const ems_nmpc *ems_controller_nmpc(const ems_controller *c) { return c->nmpc; }
int ems_controller_deadline_misses(const ems_controller *c) { return c->deadline_misses; }
void ems_controller_inject_latency(ems_controller *c, double extra_ms) { c->inject_ms += extra_ms; }
void ems_controller_inject_failure(ems_controller *c) { c->fail_now = 1; }
void ems_controller_set_v_min_cell_v(ems_controller *c, double v_min_cell_v) {
  c->v_min_next = v_min_cell_v;
  c->has_v_min_next = 1;
}

/* ---- the NMPC's settings (RTISolver.configure) ---------------------------------------- */
static int configure_nmpc(ems_controller *c) {
  const ems_controller_config *g = &c->cfg;
  ems_nmpc *m = c->nmpc;
  int s = ems_set_params(m, g->nmpc_params);
  s = s ? s : ems_set_input_bounds(m, g->nmpc_lo, g->nmpc_hi);
  s = s ? s : ems_set_limits(m, g->nmpc_z_max_m, g->nmpc_energy_eps, g->nmpc_soc_reserve_pct);
  s = s ? s : ems_set_initial_input(m, g->nmpc_u_init);
  s = s ? s : ems_set_options(m, g->cold_iterations, g->sqp_tol);
  s = s ? s : ems_set_qp_options(m, g->qp_max_iter, g->qp_tol, g->qp_reg);
  s = s ? s
        : ems_set_battery_limits(m, g->nmpc_v_min_cell_v, g->nmpc_i_max_a, g->battery_l1,
                                 g->battery_l2);
  s = s ? s : ems_set_max_plan_age(m, g->max_plan_age_s);
  s = s ? s : ems_set_realtime_cold(m, g->realtime_cold, g->cold_settle_m);
  c->reserve_lowered = 0;
  c->v_min_now = g->nmpc_v_min_cell_v;
  c->has_v_min_next = 0;
  return s;
}

static void configure_shaper(ems_controller *c) {
  const ems_controller_config *g = &c->cfg;
  ems_shaper *s = &c->shaper;
  s->z_limit_m = -g->min_altitude_m;
  s->land_hold_s = g->land_hold_s;
  s->land_descent_mps = g->land_descent_mps;
  s->flare_m = g->flare_m;
  s->touchdown_m = g->touchdown_m;
  s->integral_gain_per_s = g->integral_gain_per_s;
  s->integral_max_m = g->integral_max_m;
  s->integral_zone_m = g->integral_zone_m;
  s->period_s = g->period_s;
  ems_shaper_reset(s);
}

static void wire_kernels(ems_controller *c) {
  const ems_controller_config *g = &c->cfg;
  int i;
  for (i = 0; i < NU; ++i) { /* as PrimaryCheck and StepKernels: lo - bound_tol, hi + bound_tol */
    c->lo_tol[i] = g->lo[i] - g->bound_tol;
    c->hi_tol[i] = g->hi[i] + g->bound_tol;
  }
  c->us[0] = g->u_trim[0];
  c->us[1] = g->u_trim[1];
  c->de = g->d_eff_hover;
  c->land[0] = g->land_hold_s;
  c->land[1] = g->flare_m;
  c->land[2] = g->land_descent_mps;
  c->h = g->delay_max_step_s;
}

ems_controller *ems_controller_init(void *buffer, size_t size, const ems_controller_config *cfg) {
  size_t need = ems_controller_workspace_size();
  ems_controller *c = (ems_controller *)buffer;
  const ems_controller_config *g;
  int i;
  if (!buffer || !need || size < need || ((size_t)buffer % 8) != 0 || !cfg || !cfg->reference)
    return 0;
  memset(buffer, 0, head_size());
  c->cfg = *cfg;
  g = &c->cfg;
  c->nmpc = ems_init((char *)buffer + head_size(), size - head_size());
  if (!c->nmpc || configure_nmpc(c)) return 0;
  c->check.deadline_ms = g->deadline_ms;
  c->check.plan_max_tilt_deg = g->plan_max_tilt_deg;
  c->check.z_max_m = g->z_max_m;
  wire_kernels(c);
  for (i = 0; i < NU; ++i) {
    c->check.lo_tol[i] = c->lo_tol[i];
    c->check.hi_tol[i] = c->hi_tol[i];
  }
  /* healthy >= rearm_after on whole counts (ModeMachine: ceil); the fallback hands over */
  ems_modes_init(&c->modes, g->rearm_after, g->blend_s, g->period_s, 1);
  configure_shaper(c);
  ems_pid_init(&c->pid, g->pid_gains, g->p, g->lo, g->hi, g->u_trim, g->pid_delay_s,
               g->pid_predict_delay, g->pid_period_s);
  ems_delay_init(&c->comp, g->p, g->delay_s, g->delay_max_step_s, g->u_trim, 1.0);
  if (ems_history_track(&c->comp.history, c->ring_t, c->ring_u, RING)) return 0;
  ems_delay_init(&c->pid_comp, g->p, g->pid_delay_s, g->pid_max_step_s, g->u_trim, 1.0);
  ems_estimate_init(&c->est, g->jump_position_m, g->jump_velocity_mps, g->jump_attitude_deg);
  ems_battery_init(&c->batt, g->p, g->cells, g->capacity_ah, g->i_hover_a, g->v_cutoff_cell_v,
                   g->v_margin_cell_v, g->has_v_min, g->v_min_cell_v, g->has_reserve,
                   g->reserve_pct);
  ems_controller_reset(c, 0.0, 0);
  return c;
}

void ems_controller_reset(ems_controller *c, double t0, const double *x0) {
  const ems_controller_config *g = &c->cfg;
  int k;
  ems_modes_reset(&c->modes);
  ems_shaper_reset(&c->shaper);
  c->has_prev_plan = 0;
  ems_estimate_reset(&c->est, t0, x0);
  c->deadline_misses = 0;
  c->initialised = 0;
  c->now_valid = 0;
  c->inject_ms = 0.0;
  c->fail_now = 0;
  for (k = 0; k < NU; ++k) c->u_failed[k] = NAN;
  c->check_filled = 0;
  ems_history_reset(&c->comp.history, g->u_trim);
  ems_reset(c->nmpc);
  configure_nmpc(c); /* accepted at init: the tuning of the run (a landing lowered it) */
  ems_pid_reset(&c->pid);
  ems_history_reset(&c->pid_comp.history, g->u_trim);
}

/* ---- the kernels ------------------------------------------------------------------------ */
static void call_pre(ems_controller *c) {
  const double **a = c->k_arg;
  double **r = c->k_res;
  a[0] = c->x_meas, a[1] = c->x_last, a[2] = c->U_check, a[3] = c->DT_check;
  a[4] = c->ring_t, a[5] = c->ring_u, a[6] = c->times, a[7] = &c->h, a[8] = c->cfg.p;
  r[0] = c->x_pred, r[1] = c->x_hat, r[2] = c->x_next, r[3] = c->jump, r[4] = &c->fits;
  EMS_KERN_PRE(a, r, c->k_iw, c->k_w, 0);
}

static void call_post(ems_controller *c) {
  const double **a = c->k_arg;
  double **r = c->k_res;
  a[0] = c->px, a[1] = c->pu_last, a[2] = c->X, a[3] = c->U, a[4] = c->pu, a[5] = c->lo_tol;
  a[6] = c->hi_tol, a[7] = c->cfg.p, a[8] = c->us, a[9] = &c->de, a[10] = &c->horizon;
  a[11] = c->land;
  r[0] = c->v, r[1] = c->out;
  EMS_KERN_POST(a, r, c->k_iw, c->k_w, 0);
}

/* ---- the reference ----------------------------------------------------------------------- */
static int offset_nonzero(const ems_controller *c) {
  const double *o = c->shaper.offset_m;
  return o[0] != 0.0 || o[1] != 0.0 || o[2] != 0.0;
}

/* The shaped reference at n times (ReferenceShaper.safe's: the landing once one runs, else
 * the caller's clamped), shifted by the integrator's offset when shift (for_primary). */
static void reference_rows(ems_controller *c, int n, const double *times, double *rows,
                           int shift) {
  if (c->shaper.landing) {
    ems_landing_states(&c->shaper, times, n, rows);
  } else {
    c->cfg.reference(c->cfg.user, n, times, rows);
    ems_shape_clamp(c->shaper.z_limit_m, rows, n);
  }
  if (shift && offset_nonzero(c)) ems_shape_shift(c->shaper.offset_m, rows, n);
}

/* ReferenceShaper.safe: the clamp decided on the reference of now (kept, before the clamp) */
static void safe(ems_controller *c, double t, ems_controller_info *info) {
  int b;
  if (c->shaper.landing) return;
  c->cfg.reference(c->cfg.user, 1, &t, c->now_row);
  b = ems_shaper_safe(&c->shaper, c->now_row[EMS_DELAY_IP + 2]);
  if (b & EMS_SHAPE_NOTE) {
    info->clamp_note = 1;
    info->z_ref_m = c->now_row[EMS_DELAY_IP + 2];
  }
  c->now_t = t;
  c->now_valid = 1;
}

/* ---- the estimate (Supervisor._estimate, StepKernels.predict) ---------------------------- */
static int estimate(ems_controller *c, double t, const double *x_meas, double *x, int *has_hat,
                    int *has_next) {
  const ems_controller_config *g = &c->cfg;
  double t0 = 0.0, x0[NX], t_next = t + g->period_s, t_hat = t + c->comp.delay_s, q2 = 0.0, nq;
  int code, check = 0, delay = 0, nxt = 0, r, i;
  *has_hat = *has_next = 0;
  if (!all_finite(x_meas, NX)) {
    r = ems_estimate_check(&c->est, &c->comp, t, x_meas, 0, x);
    if (r < 0) { /* a prediction refused: the last finite estimate held */
      ems_estimate_begin(&c->est, t, x_meas, &t0, x);
      r = EMS_EST_NONFINITE;
    }
    return r;
  }
  code = ems_estimate_start(&c->est, t, &t0, x0, c->x_pred);
  if (code == 2) { /* predicted by the last call: nothing to integrate */
    if (c->check_filled) {
      for (i = 0; i < SEG; ++i) c->DT_check[i] = 0.0;
      c->check_filled = 0;
    }
    copy(c->x_last, c->x_pred, NX);
    check = 1;
  } else if (code == 1 && ems_delay_fill(&c->comp, t0, t, c->U_check, c->DT_check, SEG)) {
    copy(c->x_last, x0, NX);
    check = c->check_filled = 1;
  }
  if (g->delay_compensation && t_hat > t && ems_ring_covers(c->ring_t, RING, t)) {
    delay = 1;
    nxt = t + EMS_DELAY_EPS_S < t_next && t_next <= t_hat + EMS_DELAY_EPS_S;
    c->times[0] = t, c->times[1] = t_hat, c->times[2] = nxt ? t_next : t_hat;
  }
  if (check || delay) {
    copy(c->x_meas, x_meas, NX);
    call_pre(c);
    if (delay && c->fits == 1.0) {
      for (i = 0; i < 4; ++i) q2 = fma(c->x_hat[EMS_DELAY_IQ + i], c->x_hat[EMS_DELAY_IQ + i], q2);
      nq = sqrt(q2);
      for (i = 0; i < 4; ++i) c->x_hat[EMS_DELAY_IQ + i] /= nq;
      *has_hat = 1;
      *has_next = nxt;
    }
  }
  r = ems_estimate_check(&c->est, &c->comp, t, x_meas, check ? c->jump : 0, x);
  return r < 0 ? 0 : r; /* (a refused prediction: the estimate as it is, unchecked) */
}

/* ---- the primary (Supervisor._solve_primary, StepKernels.plan) --------------------------- */
/* The NMPC's step from x_hat at t_hat on the reference (shifted when shift), under the
 * cell-voltage limit set since its last step (its QP rows; the fallback's cap from then). */
static int nmpc_step(ems_controller *c, double t_hat, const double *x_hat, int shift) {
  const ems_controller_config *g = &c->cfg;
  double x[EMS_NX];
  int k;
  if (c->has_v_min_next) {
    c->v_min_now = c->v_min_next;
    c->has_v_min_next = 0;
    ems_set_battery_limits(c->nmpc, c->v_min_now, g->nmpc_i_max_a, g->battery_l1, g->battery_l2);
  }
  for (k = 0; k < NREF; ++k) c->ref_times[k] = t_hat + g->ref_times_s[k];
  reference_rows(c, NREF, c->ref_times, c->ref_rows, shift);
  copy(x, x_hat, EMS_NX);
  return ems_step_measured(c->nmpc, t_hat, x, c->ref_rows);
}

/* The post kernel on the state x, the last command sent, and (plan) the NMPC's plan and
 * command with its horizon [s] (without: the present state and the landing only). */
static void post(ems_controller *c, const double *x, int plan, double horizon) {
  const double *w = ems_plan(c->nmpc);
  int k, i;
  copy(c->px, x, NX);
  copy(c->pu_last, ems_history_last(&c->comp.history), NU);
  c->horizon = horizon;
  if (plan) {
    copy(c->pu, c->fail_now ? c->u_failed : ems_u0(c->nmpc), NU);
    for (k = 0; k < NODES; ++k) {
      const double *xk = w + k * (EMS_NX + NU);
      for (i = 0; i < NXP; ++i) c->X[k * NXP + i] = i < EMS_NX ? xk[i] : 0.0;
      /* node k flies u_k; the last node (without one) the last input */
      copy(c->U + k * NU, w + (k < NODES - 1 ? k : k - 1) * (EMS_NX + NU) + EMS_NX, NU);
    }
  }
  call_post(c);
}

/* The plan's node times [s] and positions [m] into t_s, p (3 a node). */
static void plan_positions(const ems_controller *c, double t_hat, double *t_s, double *p) {
  const double *w = ems_plan(c->nmpc);
  int k;
  for (k = 0; k < NODES; ++k) {
    t_s[k] = t_hat + c->cfg.node_times_s[k];
    copy(p + 3 * k, w + k * (EMS_NX + NU) + EMS_DELAY_IP, 3);
  }
}

/* hold-and-land now (Supervisor._start_landing): the NMPC's SOC reserve lowered (the landing
 * may use it), the landing's reference from x */
static void start_landing(ems_controller *c, double t, const double *x) {
  const ems_controller_config *g = &c->cfg;
  if (isfinite(g->nmpc_soc_reserve_pct)) {
    ems_set_limits(c->nmpc, g->nmpc_z_max_m, g->nmpc_energy_eps, -HUGE_VAL);
    c->reserve_lowered = 1;
  }
  ems_shaper_start_landing(&c->shaper, t, x);
}

/* The primary's step, its checks and the battery decision; returns its fault bits. */
static int solve_primary(ems_controller *c, double t, const double *x, const double *x_hat,
                         int has_hat, ems_controller_info *info) {
  const ems_controller_config *g = &c->cfg;
  const ems_info *ni;
  double t_hat = t, xh[NX], elapsed, z = 0.0, tilt = 0.0, soc_plan = NAN, o[3];
  int plan_kind = EMS_PLAN_NONE, faults, landing = c->shaper.landing, limit = EMS_BATT_NONE, plan;
  copy(xh, x, NX);
  if (g->delay_compensation) {
    t_hat = t + c->comp.delay_s;
    if (has_hat)
      copy(xh, x_hat, NX);
    else
      ems_delay_propagate(&c->comp, t, x, t_hat, 1, t + g->period_s, xh);
  }
  info->nmpc_status = nmpc_step(c, t_hat, xh, 1);
  ni = ems_last_info(c->nmpc);
  info->nmpc = *ni;
  info->t_hat = t_hat;
  info->injected_ms = c->inject_ms;
  c->inject_ms = 0.0;
  elapsed = g->compute_base_ms + g->compute_per_sqp_iteration_ms * (double)ni->iterations +
            g->compute_per_qp_iteration_ms * (double)ni->qp_iterations;
  elapsed = elapsed + info->injected_ms;
  info->nmpc_ms = elapsed;
  plan = info->plan = ni->fly;
  if (plan) {
    const double *w = ems_plan(c->nmpc);
    double t0 = t_hat + g->node_times_s[0], t1 = t_hat + g->node_times_s[NODES - 1];
    post(c, x, 1, t1 - t0);
    plan_kind = c->out[2] == 1.0 ? EMS_PLAN_FINITE : EMS_PLAN_NONFINITE;
    z = c->out[0], tilt = c->out[1];
    soc_plan = w[(NODES - 1) * (EMS_NX + NU) + EMS_ISOC];
    limit = ems_battery_check(&c->batt, landing, x[EMS_ISOC], soc_plan, 1, t1 - t0, c->v,
                              NODES + 2, o);
  }
  faults = ems_check_primary(&c->check, elapsed, ni->fly && !c->fail_now,
                             c->fail_now ? c->u_failed : ems_u0(c->nmpc), plan_kind, z, tilt);
  info->injected_failure = c->fail_now;
  if (faults & EMS_FAULT_DEADLINE_MISS) ++c->deadline_misses;
  if (!plan) { /* the general path: the voltages only when the decision needs them */
    limit = ems_battery_limits(&c->batt, landing, x[EMS_ISOC], NAN, 0, 0.0, NAN, o);
    if (limit == EMS_BATT_NEEDS_VOLTAGE) {
      post(c, x, 0, 0.0);
      limit = ems_battery_limits(&c->batt, landing, x[EMS_ISOC], NAN, 0, 0.0,
                                 ems_battery_cell_voltage_v(&c->batt, c->v, 2), o);
    }
    o[2] = o[1];
  }
  if (limit == EMS_BATT_SOC_RESERVE || limit == EMS_BATT_V_MIN_CELL) {
    info->landing_limit = limit;
    info->soc_predicted_pct = o[0];
    info->v_cell_predicted_v = o[2];
    start_landing(c, t, x);
  }
  return faults;
}

/* ---- the command -------------------------------------------------------------------------- */
/* The PID's state and reference at the time its command acts (CascadedPID._predicted,
 * _reference_at): xs, ref (its row), a_ref by central differences over +-20 ms. */
static void pid_inputs(ems_controller *c, double t, const double *x, double *xs, double *ref,
                       double *a_ref) {
  const ems_controller_config *g = &c->cfg;
  double td = t + (g->pid_predict_delay ? g->pid_delay_s : 0.0), h = 0.02, times[3], rows[3 * NR];
  int i;
  if (!g->pid_predict_delay || ems_delay_propagate(&c->pid_comp, t, x, t + g->pid_delay_s, 0,
                                                   0.0, xs))
    copy(xs, x, NX);
  times[0] = td - h, times[1] = td, times[2] = td + h;
  reference_rows(c, 3, times, rows, 0);
  copy(ref, rows + NR, NR);
  for (i = 0; i < 3; ++i) a_ref[i] = (rows[2 * NR + i] - rows[i]) / (2 * h);
}

/* CascadedPID.handover from the last command sent */
static void hand_over(ems_controller *c, double t, const double *x, const double *u_last) {
  double up[NU], xs[NX], ref[NR], a_ref[3], u[NU];
  ems_pid_handover_begin(&c->pid, u_last, up);
  ems_history_reset(&c->pid_comp.history, up); /* the command in flight: the last one */
  pid_inputs(c, t, x, xs, ref, a_ref);
  ems_pid_handover(&c->pid, t, up, x, xs, ref, a_ref, u);
}

/* Supervisor._command: the command of the mode, blended, finite and within bounds */
static void command(ems_controller *c, double t, const double *x, double *u,
                    ems_controller_info *info) {
  const ems_controller_config *g = &c->cfg;
  double tmp[NU];
  int i;
  if (c->modes.mode == EMS_MODE_NMPC) {
    copy(u, ems_u0(c->nmpc), NU);
  } else if (c->modes.mode == EMS_MODE_LANDED) {
    copy(u, g->u_trim, NU);
    u[EMS_IDF] = g->lo[EMS_IDF]; /* motors to idle on the ground */
  } else {
    double xs[NX], ref[NR], a_ref[3];
    ems_pid_info pi;
    pid_inputs(c, t, x, xs, ref, a_ref);
    ems_pid_step(&c->pid, t, xs, ref, a_ref, u, &pi);
    ems_delay_record(&c->pid_comp, t, u, 0.0);
    info->fallback_ran = 1;
    info->pid_saturated = pi.saturated;
    info->pid_thrust_n = pi.thrust_n;
    info->pid_tilt_cmd_deg = pi.tilt_cmd_deg;
    if (ems_battery_within_limits(&c->batt, x, u, c->v_min_now, g->nmpc_i_max_a,
                                  g->lo[EMS_IDF], tmp))
      copy(u, tmp, NU);
  }
  if (ems_modes_blend(&c->modes, t, u, tmp)) copy(u, tmp, NU);
  if (!all_finite(u, NU)) {
    copy(u, ems_history_last(&c->comp.history), NU);
    info->held_last_command = 1;
    if (!all_finite(u, NU)) copy(u, g->u_trim, NU);
  }
  for (i = 0; i < NU; ++i) { /* numpy.minimum(numpy.maximum(u, lo), hi) */
    double v = (u[i] >= g->lo[i] || isnan(u[i])) ? u[i] : g->lo[i];
    u[i] = (v <= g->hi[i] || isnan(v)) ? v : g->hi[i];
  }
}

/* ---- the period ----------------------------------------------------------------------------- */
static void preflight(ems_controller *c, double t, const double *x_meas,
                      ems_controller_info *info) {
  const ems_controller_config *g = &c->cfg;
  double x_hat[NX], t_hat = t;
  if (all_finite(x_meas, NX)) { /* one untimed solve, not part of a period */
    safe(c, t, info);
    copy(x_hat, x_meas, NX);
    if (g->delay_compensation) {
      t_hat = t + c->comp.delay_s;
      ems_delay_propagate(&c->comp, t, x_meas, t_hat, 1, t + g->period_s, x_hat);
    }
    nmpc_step(c, t_hat, x_hat, 0);
  }
  c->initialised = 1;
}

/* 1 when this period's plan agrees with the last finite one (PlanCheck.consistent) */
static int consistent(ems_controller *c, const ems_controller_info *info) {
  double t_s[NODES], p[3 * NODES];
  if (!info->plan) return 1; /* nothing to compare */
  if (!c->has_prev_plan) return 0;
  plan_positions(c, info->t_hat, t_s, p);
  return ems_plan_consistent(t_s, p, NODES, c->prev_t, c->prev_p, NODES,
                             c->cfg.plan_consistency_m);
}

int ems_controller_step(ems_controller *c, double t, const double *x_meas, double *u,
                        ems_controller_info *info) {
  const ems_controller_config *g = &c->cfg;
  double x[NX], u_last[NU], step_ms, latency_ms;
  int has_hat, has_next, n_faults, n, k, touched, pf = 0, est;
  memset(info, 0, sizeof(*info));
  info->soc_predicted_pct = info->v_cell_predicted_v = NAN;
  if (g->preflight_init && !c->initialised) preflight(c, t, x_meas, info);
  est = estimate(c, t, x_meas, x, &has_hat, &has_next);
  info->estimate_faults = est;
  safe(c, t, info);
  if (!(est & EMS_EST_NONFINITE)) { /* no primary step without a finite estimate */
    info->primary_ran = 1;
    pf = solve_primary(c, t, x, c->x_hat, has_hat, info);
    info->primary_faults = pf;
  }
  n_faults = bits(est) + bits(pf);
  copy(u_last, ems_history_last(&c->comp.history), NU);
  touched = ems_shaper_touched_down(&c->shaper, t, x);
  n = ems_modes_update(&c->modes, t, n_faults, -1, touched, u_last, info->entered);
  if (n < 0)
    n = ems_modes_update(&c->modes, t, n_faults, consistent(c, info), touched, u_last,
                         info->entered);
  info->n_entered = n;
  for (k = 0; k < n; ++k)
    if (info->entered[k] == EMS_MODE_FALLBACK) hand_over(c, t, x, u_last);
  command(c, t, x, u, info);
  /* the cost model: the supervisor's work, the primary's, the PID's */
  step_ms = g->compute_supervisor_ms + info->nmpc_ms +
            (c->modes.mode != EMS_MODE_NMPC && c->modes.mode != EMS_MODE_LANDED
                 ? g->compute_fallback_ms
                 : 0.0);
  /* the release time: an on-time NMPC command when it is ready; a late one is dropped at the
   * deadline and the fallback's command goes out then */
  latency_ms = step_ms;
  if (pf & EMS_FAULT_DEADLINE_MISS) latency_ms = g->deadline_ms + py_max(step_ms - info->nmpc_ms, 0.0);
  latency_ms = py_min(latency_ms, g->period_s * 1e3);
  ems_delay_record(&c->comp, t, u, latency_ms * 1e-3);
  if (c->modes.mode == EMS_MODE_NMPC && n_faults == 0 && ems_shaper_integrating(&c->shaper)) {
    if (c->now_valid && c->now_t == t) {
      ems_shaper_integrate(&c->shaper, x, c->now_row, 1);
    } else {
      double row[NR];
      reference_rows(c, 1, &t, row, 0);
      ems_shaper_integrate(&c->shaper, x, row, 0);
    }
  }
  if (est & EMS_EST_NONFINITE)
    ems_estimate_accept(&c->est, t, 0, 1, 0.0, 0);
  else
    ems_estimate_accept(&c->est, t, x, 0, t + g->period_s, has_next ? c->x_next : 0);
  if (info->plan && c->out[2] == 1.0) { /* the plan kept for the next consistency check */
    plan_positions(c, info->t_hat, c->prev_t, c->prev_p);
    c->has_prev_plan = 1;
  }
  c->fail_now = 0; /* (an injected failure is this period's only) */
  info->mode = c->modes.mode;
  info->step_ms = step_ms;
  info->latency_s = latency_ms * 1e-3;
  info->deadline_miss = (pf & EMS_FAULT_DEADLINE_MISS) != 0;
  copy(info->offset_m, c->shaper.offset_m, 3);
  return info->mode;
}
