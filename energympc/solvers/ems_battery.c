/* ems_battery.c - the supervisor's battery check (energympc_battery.h).
 *
 * BatteryCheck of energympc/supervisor/checks.py and the Supervisor of
 * energympc/supervisor/supervisor.py call this code; the numbers are computed in the order of
 * the Python it replaced (Python's min(a, b) is a unless b < a, max(a, b) a unless b > a), so a
 * build without FMA contraction gives the numbers Python gave bit for bit. The throttle cap is
 * CasADi's generated ems_battery_throttle_cap (ems_battery_model.c). */
#include <math.h>

#include "energympc_battery.h"

static double py_min(double a, double b) { return b < a ? b : a; }
static double py_max(double a, double b) { return b > a ? b : a; }

void ems_battery_init(ems_battery *b, const double *p, int cells, double capacity_ah,
                      double i_hover_a, double v_cutoff_cell_v, double v_margin_cell_v,
                      int has_v_min, double v_min_cell_v, int has_reserve, double reserve_pct) {
  int i;
  for (i = 0; i < EMS_BATT_NP; ++i) b->p[i] = p[i];
  b->cells = (double)cells;
  b->v_min_cell_v = has_v_min ? v_min_cell_v : v_cutoff_cell_v + v_margin_cell_v;
  b->has_reserve = has_reserve != 0;
  b->reserve_pct = reserve_pct;
  /* report eq. 20: dSOC/dt = 100 I / (3600 C) [%/s] */
  b->hover_soc_rate_pct_s = 100.0 * i_hover_a / (3600.0 * capacity_ah);
}

double ems_battery_soc_pct(const ems_battery *b, double soc_now_pct, double soc_plan_pct,
                           int has_times, double horizon_s) {
  double soc = isfinite(soc_plan_pct) ? soc_plan_pct : soc_now_pct;
  double horizon = has_times ? horizon_s : EMS_BATT_NO_TIMES_HORIZON_S;
  /* hovering that long matters when the NMPC holds a terminal SOC reserve itself: its plan bends
   * to keep the last SOC at the reserve instead of showing the crossing */
  return py_min(soc, soc_now_pct - b->hover_soc_rate_pct_s * horizon);
}

double ems_battery_cell_voltage_v(const ems_battery *b, const double *v_pack_v, int n) {
  double lowest = HUGE_VAL;
  int i, any = 0;
  for (i = 0; i < n; ++i)
    if (isfinite(v_pack_v[i]) && (!any || v_pack_v[i] < lowest)) {
      lowest = v_pack_v[i];
      any = 1;
    }
  return any ? lowest / b->cells : HUGE_VAL;
}

int ems_battery_limits(const ems_battery *b, int landing, double soc_now_pct, double soc_plan_pct,
                       int has_times, double horizon_s, double v_cell_v, double *out) {
  if (landing) return EMS_BATT_NONE;
  if (b->has_reserve) {
    double soc = ems_battery_soc_pct(b, soc_now_pct, soc_plan_pct, has_times, horizon_s);
    if (soc < b->reserve_pct) {
      out[0] = soc;
      return EMS_BATT_SOC_RESERVE;
    }
  }
  if (!isfinite(b->v_min_cell_v)) return EMS_BATT_NONE;
  if (isnan(v_cell_v)) return EMS_BATT_NEEDS_VOLTAGE;
  if (!(v_cell_v < b->v_min_cell_v)) return EMS_BATT_NONE;
  /* the landing must still be possible: the prediction includes one started a horizon from now */
  out[0] = soc_now_pct;
  out[1] = v_cell_v;
  return EMS_BATT_V_MIN_CELL;
}

int ems_battery_check(const ems_battery *b, int landing, double soc_now_pct, double soc_plan_pct,
                      int has_times, double horizon_s, const double *v_pack_v, int n,
                      double *out) {
  out[2] = ems_battery_cell_voltage_v(b, v_pack_v, n);
  return ems_battery_limits(b, landing, soc_now_pct, soc_plan_pct, has_times, horizon_s, out[2],
                            out);
}

int ems_battery_within_limits(ems_battery *b, const double *x, const double *u,
                              double v_min_cell_v, double i_max_a, double throttle_min,
                              double *u_out) {
  double v_min, i_max;
  int i;
  /* the PID knows nothing of the pack: late in a discharge it could pull the cell voltage below
   * the cut-off the NMPC was keeping */
  if (!(isfinite(v_min_cell_v) || isfinite(i_max_a))) return 0;
  for (i = 0; i < EMS_BATT_NU; ++i)
    if (!isfinite(u[i])) return 0;
  for (i = 0; i < EMS_BATT_NX; ++i)
    if (!isfinite(x[i])) return 0;
  v_min = isfinite(v_min_cell_v) ? v_min_cell_v : -1e3;
  i_max = isfinite(i_max_a) ? i_max_a : 1e9;
  b->arg[0] = x;
  b->arg[1] = &u[EMS_BATT_IDFDIFF];
  b->arg[2] = b->p;
  b->arg[3] = &v_min;
  b->arg[4] = &i_max;
  for (i = 0; i < 3; ++i) b->res[i] = &b->cap[i];
  ems_battery_throttle_cap(b->arg, b->res, b->iw, b->w, 0);
  for (i = 0; i < EMS_BATT_NU; ++i) u_out[i] = u[i];
  u_out[EMS_BATT_IDF] = py_min(u[EMS_BATT_IDF], py_max(b->cap[0], throttle_min));
  return 1;
}
