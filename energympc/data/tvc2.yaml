# TVC drone 2: identified parameters (EPFL project report, section 2.2).
# Units are SI unless the key says otherwise. Frames: NED world, body z down.
mass_kg: 1.04                       # 2.2.1
inertia_kgm2:                       # 2.2.6, bifilar pendulum (eq. 13)
  xx: 0.0265
  yy: 0.0265
  zz: 0.0037
gimbal_to_com_m: 0.178              # r_z, 2.1.3
thrust_n:                           # eq. 7: measured F_D = c2 dF^2 + c1 dF + c0 (negative = lift)
  c2: -13.3795
  c1: -12.9215
  c0: 0.0013
diff_torque_nm:                     # eq. 8: T_z = c2 dFdiff^2 + c1 dFdiff + c0
  c2: 0.0753
  c1: 0.1608
  c0: 0.0017
gimbal_deg:                         # eq. 12: theta = c1 * d + c0 (x from dR; y from dP by symmetry)
  x: {c1: -7.2364, c0: 0.5727}
  y: {c1: -7.2364, c0: 0.5727}
vectoring:                          # eq. 9-10 at dF = 0.5, kept for identification cross-checks
  fn_dp_n: {c1: 1.1613, c0: -0.0734}
  fe_dr_n: {c1: -1.1348, c0: 0.2347}
  ty_dp_nm: {c1: 0.5238, c0: -0.0135}
  tx_dr_nm: {c1: 0.4940, c0: -0.0235}
input_delay_s: 0.028                # 2.2.7
sensor_bias:                        # Table 1, force/torque sensor without the drone
  fn_n: 0.5742
  fe_n: -3.1334
  fd_n: -3.3331
  tx_nm: -0.0123
  ty_nm: -0.0570
  tz_nm: 0.1219
aero:                               # not identified in the report: quadratic drag, documented guess
  drag_area_m2: 0.02                # C_d * A of the fuselage (about 0.1 m x 0.25 m at C_d ~ 0.8)
  air_density_kgm3: 1.225
gravity_mps2: 9.81
battery:
  # SYNTHETIC DEFAULT, not measured: the current curve below is the cubic fit of the momentum-
  # theory prior in energympc/battery.py under the `prior` assumptions (9-inch coaxial pair,
  # figure of merit 0.6, coaxial factor 1.16, 80% motor x ESC efficiency, 4S pack at 3.7 V/cell).
  # `energympc fit-current BENCH.csv --params FILE` replaces it with a bench fit.
  source: momentum-theory prior (synthetic default)
  capacity_ah: 2.2
  cells: 4
  nominal_cell_voltage_v: 3.7
  cell_voltage_full_v: 4.2
  cell_voltage_empty_v: 3.5
  internal_resistance_ohm: 0.025
  initial_soc_pct: 100.0
  current_a:                        # I = a0 + a1 dF + a2 dF^2 + a3 dF^3 + a_diff dFdiff^2 [A]
    a: [0.4, 5.7476, 40.3886, 23.3858]
    a_diff: 0.0
    throttle_range: [0.0, 1.0]
  prior:
    rotor_radius_m: 0.1143
    air_density_kgm3: 1.225
    figure_of_merit: 0.6
    coaxial_factor: 1.16
    drive_efficiency: 0.8
    avionics_current_a: 0.5
