/* energympc_battery.h - the supervisor's battery check in C99 (report 5.2, 6): the decisions of
 * energympc/supervisor/checks.py (BatteryCheck) and energympc/supervisor/supervisor.py (the
 * hold-and-land triggers, the fallback's throttle held to the NMPC's battery limits), which call
 * it.
 *
 * - the trigger: the configured loaded cell voltage, or the pack's cut-off + a margin;
 * - the SOC [%] one horizon ahead: the lower of the plan's last node and hovering that long from
 *   now (report eq. 20 at the hover current); a plan without times counts as 2 s;
 * - the lowest predicted loaded cell voltage [V]: the lowest finite one of the pack terminal
 *   voltages predicted (by the caller, with the model's compiled CasADi functions: the present
 *   state, the end of a landing started one horizon from now, the plan's nodes) per series cell;
 *   inf when none is;
 * - hold-and-land starts when the predicted SOC falls below the reserve or, when it did not, the
 *   predicted cell voltage below the trigger ("<" both; never while a landing runs);
 * - the fallback's throttle is at most the model's throttle cap at the present estimate (the
 *   largest throttle meeting the NMPC's v_min_cell_v and i_max_a, CasADi's generated C of
 *   energympc.vehicle.model.get_model().throttle_cap: ems_battery_throttle_cap,
 *   ems_battery_model.c, never typed in C), and never pushed below the lowest throttle command.
 *
 * No allocation (the caller owns the struct), no system call. Fixed worst case per call:
 * ems_battery_limits and ems_battery_soc_pct a handful of operations; ems_battery_cell_voltage_v
 * and ems_battery_check one comparison per voltage (n) and a handful more;
 * ems_battery_within_limits EMS_BATT_NX + EMS_BATT_NU finiteness tests and one call of the
 * generated cap (a fixed 12 Newton steps). The numbers are computed in the order of the Python
 * they replaced (Python's min(a, b) is a unless b < a, max(a, b) a unless b > a): built without
 * FMA contraction, they are its numbers bit for bit.
 */
#ifndef ENERGYMPC_BATTERY_H
#define ENERGYMPC_BATTERY_H

#include "energympc_battery_dims.h"

#define EMS_BATT_NO_TIMES_HORIZON_S 2.0 /* horizon of the SOC prediction without plan times [s] */

/* ems_battery_limits' results: the limit that starts hold-and-land this period */
#define EMS_BATT_NONE 0
#define EMS_BATT_SOC_RESERVE 1 /* the predicted SOC crossed the reserve */
#define EMS_BATT_V_MIN_CELL 2  /* the predicted loaded cell voltage crossed the trigger */
#define EMS_BATT_NEEDS_VOLTAGE -1 /* call again with the predicted cell voltage */

typedef struct {
  /* configuration (ems_battery_init) */
  double p[EMS_BATT_NP];       /* the model's parameter vector */
  double cells;                /* cells in series */
  double v_min_cell_v;         /* trigger: loaded cell voltage [V] (not finite: no trigger) */
  int has_reserve;             /* a SOC reserve triggers hold-and-land */
  double reserve_pct;          /* the SOC reserve [%] */
  double hover_soc_rate_pct_s; /* SOC drop of hovering [%/s] */
  /* work of the generated throttle cap */
  const double *arg[EMS_BATT_SZ_ARG];
  double *res[EMS_BATT_SZ_RES];
  long long iw[EMS_BATT_SZ_IW];
  double w[EMS_BATT_SZ_W];
  double cap[3]; /* the cap's outputs: dF_cap, V_cap [V], I_cap [A] */
} ems_battery;

/* Configure: p the model's parameters (EMS_BATT_NP), cells in series, the pack's capacity [Ah]
 * and hover current [A] (hover_soc_rate_pct_s = 100 i_hover / (3600 capacity)), the trigger
 * v_min_cell_v [V] when has_v_min, else the cut-off v_cutoff_cell_v + v_margin_cell_v [V], the
 * SOC reserve [%] when has_reserve. */
void ems_battery_init(ems_battery *b, const double *p, int cells, double capacity_ah,
                      double i_hover_a, double v_cutoff_cell_v, double v_margin_cell_v,
                      int has_v_min, double v_min_cell_v, int has_reserve, double reserve_pct);

/* The SOC [%] one horizon ahead: min(the plan's last SOC soc_plan_pct (soc_now_pct when it is
 * not finite: no plan, or a broken one), soc_now_pct - hover_soc_rate_pct_s horizon), horizon
 * the plan's (last time - first) when has_times, else EMS_BATT_NO_TIMES_HORIZON_S. */
double ems_battery_soc_pct(const ems_battery *b, double soc_now_pct, double soc_plan_pct,
                           int has_times, double horizon_s);

/* The lowest finite entry of the n pack voltages v_pack_v [V] per cell; inf when none is. */
double ems_battery_cell_voltage_v(const ems_battery *b, const double *v_pack_v, int n);

/* The hold-and-land decision of one period (landing: one runs already, nothing is decided), from
 * the SOC now and of the plan (ems_battery_soc_pct's arguments) and the lowest predicted cell
 * voltage v_cell_v [V] (ems_battery_cell_voltage_v; NaN: not computed, returns
 * EMS_BATT_NEEDS_VOLTAGE when the decision needs it). Returns EMS_BATT_* and writes the note's
 * numbers for a start: out[0] the predicted SOC [%] (for EMS_BATT_V_MIN_CELL the SOC now),
 * out[1] the predicted cell voltage [V] (EMS_BATT_V_MIN_CELL only). */
int ems_battery_limits(const ems_battery *b, int landing, double soc_now_pct, double soc_plan_pct,
                       int has_times, double horizon_s, double v_cell_v, double *out);

/* The whole check of a period with the pack voltages v_pack_v (n) at hand: their lowest cell
 * voltage (ems_battery_cell_voltage_v) into out[2], then ems_battery_limits with it. */
int ems_battery_check(const ems_battery *b, int landing, double soc_now_pct, double soc_plan_pct,
                      int has_times, double horizon_s, const double *v_pack_v, int n,
                      double *out);

/* The fallback's command u (EMS_BATT_NU) held to the battery limits v_min_cell_v [V] and
 * i_max_a [A] (not finite: none) at the state x (EMS_BATT_NX): the throttle at most the model's
 * cap (a limit that is none taken as -1e3 V or 1e9 A), at least throttle_min (the lowest
 * throttle command) when the cap is below it. Returns 1 with the held command in u_out, or 0
 * when u passes unchanged (no limit, or a non-finite u or x; u_out not written). */
int ems_battery_within_limits(ems_battery *b, const double *x, const double *u,
                              double v_min_cell_v, double i_max_a, double throttle_min,
                              double *u_out);

#endif
