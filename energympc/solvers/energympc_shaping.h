/* energympc_shaping.h - the supervisor's reference shaping in C99 (report 5.2):
 * energympc/supervisor/shaping.py's ReferenceShaper, Clamped and Shifted, which call it.
 *
 * - below-ground set points are clamped to z_limit_m (NED; -min_altitude_m) over the whole
 *   horizon, and where the clamp bites a descending vertical velocity is zeroed
 *   (ems_shape_clamp); ems_shaper_safe flags the period the clamp starts to bite;
 * - once a battery limit triggers, the reference becomes hold and land (ems_shaper_start_landing):
 *   hold land_hold_s, descend at land_descent_mps to flare_m, touch down at a quarter of that
 *   speed, each phase at least 0.1 s; its knots (times, positions, yaw) are kept here and
 *   ems_landing_states samples it (PCHIP: shape-preserving, so monotone between the knots);
 *   ems_shaper_touched_down ends it;
 * - the offset-free integrator offset += k_i (p_ref - p) T, each entry clamped to
 *   +-integral_max_m, only near a set point (position error below integral_zone_m, speed below
 *   0.5 m/s, reference speed below 0.05 m/s) and never during a landing (ems_shaper_integrate);
 *   ems_shape_shift adds the offset to a reference's positions.
 *
 * References are sampled arrays here: rows of EMS_SHAPE_NREF entries (v_w [m/s], omega_b
 * [rad/s], p_w [m], q [qw qx qy qz]); states are the model's (the same first 13 entries).
 * No allocation, no system call. Fixed worst case per call: ems_shape_clamp and ems_shape_shift
 * a comparison and one or two operations per row (n rows); ems_shaper_integrate three
 * 3-vector norms (CPython's math.hypot, correctly rounded in practice) and three clamped
 * updates; ems_shaper_start_landing one atan2 and a handful of operations; the others a few
 * comparisons; ems_landing_states the coefficients of 4 PCHIPs of EMS_LAND_NKNOT knots (88
 * divisions) then per row their values and derivatives (about 70 operations) and, when the
 * yaw differs from the row before's, one cos and one sin. Every number is computed in the
 * order shaping.py documents (Python's min and max, numpy's elementwise operations, SciPy's
 * PCHIP steps): built without FMA contraction, the numbers are Python's bit for bit. */
#ifndef ENERGYMPC_SHAPING_H
#define ENERGYMPC_SHAPING_H

#define EMS_SHAPE_NREF 13 /* entries of a reference row */
#define EMS_LAND_NKNOT 4  /* knots of a landing: start, hold end, descent end, touchdown */

/* ems_shaper_safe's result bits */
#define EMS_SHAPE_LANDING 1 /* a landing runs: fly its reference (nothing else is decided) */
#define EMS_SHAPE_CLAMPED 2 /* the reference of now is below z_limit_m: the clamp bites */
#define EMS_SHAPE_NOTE 4    /* ... and it did not the period before (note it once a dive) */

typedef struct {
  /* configuration (set by the caller, then ems_shaper_reset) */
  double z_limit_m;           /* highest NED z of a reference: -min_altitude_m [m] */
  double land_hold_s;         /* hold before the descent [s] */
  double land_descent_mps;    /* descent speed down to the flare height [m/s] */
  double flare_m;             /* flare height [m] */
  double touchdown_m;         /* on the ground when this close to it [m] */
  double integral_gain_per_s; /* k_i [1/s] (<= 0: no integrator) */
  double integral_max_m;      /* |offset| limit of each entry [m] */
  double integral_zone_m;     /* integrate only with a position error below this [m] */
  double period_s;            /* control period T [s] */
  /* state */
  int landing;                /* a hold-and-land runs */
  double landing_end_s;       /* its last knot's time [s] (inf without a landing) */
  int clamped;                /* the clamp bit the period before */
  double offset_m[3];         /* the integrator's reference shift (NED) [m] */
  double land_t_s[EMS_LAND_NKNOT];     /* the landing's knots: times [s] */
  double land_p_m[3 * EMS_LAND_NKNOT]; /* positions (NED, 3 a knot) [m] */
  double land_yaw_rad;                 /* heading held [rad] */
} ems_shaper;

/* No landing, no clamp noted, the offset zero. */
void ems_shaper_reset(ems_shaper *s);

/* The reference decision at the start of a period whose reference has NED z z_ref_m now:
 * EMS_SHAPE_* bits (LANDING alone while a landing runs, the clamp state unchanged then). */
int ems_shaper_safe(ems_shaper *s, double z_ref_m);

/* The n rows of states (row-major, EMS_SHAPE_NREF a row) clamped in place to NED z <= z_limit_m:
 * where z > z_limit_m, z = z_limit_m and v_d = min(v_d, 0) (numpy.minimum: NaN stays, -0 becomes 0). */
void ems_shape_clamp(double z_limit_m, double *states, int n);

/* The n rows' positions shifted in place by offset_m (3, NED) [m]. */
void ems_shape_shift(const double *offset_m, double *states, int n);

/* (flare height [m], descent time [s], flare time [s]) of a landing from NED z height_m:
 * flare = min(flare_m, |z|), descent (|z| - flare) / land_descent_mps, flare time
 * flare / (land_descent_mps / 4), each at least 0.1 s. */
void ems_landing_phases(const ems_shaper *s, double height_m, double *out);

/* Duration [s] of a hold-and-land from the state x: hold + descent + flare. */
double ems_landing_time_s(const ems_shaper *s, const double *x);

/* Start hold-and-land at t [s] from the position and yaw of the state x: the knots (t, hold end,
 * descent end, touchdown) at (p, p, (pn, pe, -flare), (pn, pe, 0)), yaw atan2(2 (qw qz + qx qy),
 * 1 - 2 (qy^2 + qz^2)) held; the integrator reset. */
void ems_shaper_start_landing(ems_shaper *s, double t, const double *x);

/* The landing's reference rows at the n times t_s [s] into states (n rows of EMS_SHAPE_NREF,
 * row-major), from the knots s holds (ems_shaper_start_landing; strictly increasing times):
 * positions and yaw the shape-preserving piecewise cubic Hermite interpolants of the knots
 * (PCHIP, Fritsch-Butland derivatives, one-sided three-point ends: pchip_coefficients), v_w
 * and the yaw rate (omega_b z; x and y zero) their derivatives, q = (cos(yaw/2), 0, 0,
 * sin(yaw/2)). Before the first knot the first one holds, after the last the last, at rest
 * (zero v_w and yaw rate); a NaN time gives NaN entries (0 for omega x, y and q x, y).
 * control.reference.TimeSeries of the knots, bit for bit. */
void ems_landing_states(const ems_shaper *s, const double *t_s, int n, double *states);

/* 1 when a landing ran to its end by t [s] and the state x is within touchdown_m of the ground. */
int ems_shaper_touched_down(const ems_shaper *s, double t, const double *x);

/* 1 when the integrator runs (k_i > 0, no landing): ems_shaper_integrate reads its
 * reference then, else it returns at once. */
int ems_shaper_integrating(const ems_shaper *s);

/* One period of the integrator from the state x and the reference row r of now (clamp: r is
 * the row before the clamp to z_limit_m, which is applied to a copy of it here): returns 1 when
 * the offset was updated, 0 when the conditions held it. */
int ems_shaper_integrate(ems_shaper *s, const double *x, const double *r, int clamp);

#endif
