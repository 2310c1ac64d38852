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
  # SYNTHETIC DEFAULT, not measured: the current curve (current_a) below is the cubic fit of the momentum-
  # theory prior in energympc/battery/prior.py under the `prior` assumptions (9-inch coaxial pair,
  # figure of merit 0.6, coaxial factor 1.16, 80% motor x ESC efficiency, 4S pack at 3.7 V/cell).
  # `energympc fit-current BENCH.csv --params FILE` replaces it with a bench fit.
  source: momentum-theory prior (synthetic default)
  capacity_ah: 2.2
  cells: 4                          # in series
  cells_parallel: 1
  nominal_cell_voltage_v: 3.7
  v_min_cell_v: 3.3                 # low-voltage cut-off of the loaded cell
  v_max_cell_v: 4.2
  # Thevenin cell (energympc/battery/parameters.py): OCV and the RC time constants from Chen &
  # Rincon-Mora, IEEE Trans. Energy Convers. 21(2), 2006 (a cited Li-polymer cell); resistances
  # an ASSUMPTION for a 2.2 Ah high-rate LiPo (6.25 mohm DC per cell, RC in the paper's
  # proportion). `energympc fit-battery LOG --cells 4 --params FILE` replaces them.
  ocv:
    soc_pct: [0, 5, 10, 15, 20, 25, 30, 35, 40, 45, 50, 55, 60, 65, 70, 75, 80, 85, 90, 95, 100]
    cell_v: [2.654, 3.51636, 3.67457, 3.71036, 3.72503, 3.73638, 3.74769, 3.75975, 3.77288,
             3.78733, 3.80336, 3.8212, 3.84109, 3.86328, 3.88799, 3.91548, 3.94598, 3.97973,
             4.01697, 4.05795, 4.1029]
  r0_ohm: 0.00625                   # per cell (or {soc_pct: [...], ohm: [...]})
  rc:                               # per cell
    - {r_ohm: 0.003919, tau_s: 32.81}
    - {r_ohm: 0.0041834, tau_s: 223.034}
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
propulsion:
  # Supply voltage at which thrust_n (eq. 7), diff_torque_nm (eq. 8) and battery.current_a hold.
  # The report does not state it; the synthetic current curve assumed a 4S pack at 3.7 V/cell.
  # `energympc fit-propulsion BENCH.csv` fits both from a bench export that logs voltage.
  v_ref_v: 14.8
  voltage_exponent: 1.0             # d_eff = d (V / v_ref_v)^exponent (1: the ESC's PWM duty)
sensors:
  # The power module that measures pack voltage and current (energympc/simulation/sensors.py):
  # a Holybro PM02-class analog module on a 12-bit, 3.3 V ADC. Resolutions = one ADC count through
  # the module's divider (~18.1:1) and current scale (~36.4 A/V); noise levels are ASSUMPTIONS
  # (issue 19's 10 mV / 0.3 A); latency likewise. battery_status at 10 Hz (PX4 on the vehicle).
  rate_hz: 10.0
  voltage_noise_v: 0.01
  current_noise_a: 0.3
  voltage_resolution_v: 0.0146
  current_resolution_a: 0.029
  voltage_bias_v: 0.0
  current_bias_a: 0.0
  latency_s: 0.02
  latency_jitter_s: 0.005
  dropout_probability: 0.0
  dropout_mean_s: 0.5
  seed: 0
