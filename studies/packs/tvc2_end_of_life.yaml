# SYNTHETIC: the shipped tvc2.yaml with its pack at end of life (resistances x 2, capacity
# x 0.8), written by studies/packs/make_packs.py (energympc.vehicle.ageing). Not measured.
mass_kg: 1.04
inertia_kgm2:
  xx: 0.0265
  yy: 0.0265
  zz: 0.0037
gimbal_to_com_m: 0.178
thrust_n:
  c2: -13.3795
  c1: -12.9215
  c0: 0.0013
diff_torque_nm:
  c2: 0.0753
  c1: 0.1608
  c0: 0.0017
gimbal_deg:
  x:
    c1: -7.2364
    c0: 0.5727
  y:
    c1: -7.2364
    c0: 0.5727
vectoring:
  fn_dp_n:
    c1: 1.1613
    c0: -0.0734
  fe_dr_n:
    c1: -1.1348
    c0: 0.2347
  ty_dp_nm:
    c1: 0.5238
    c0: -0.0135
  tx_dr_nm:
    c1: 0.494
    c0: -0.0235
input_delay_s: 0.028
sensor_bias:
  fn_n: 0.5742
  fe_n: -3.1334
  fd_n: -3.3331
  tx_nm: -0.0123
  ty_nm: -0.057
  tz_nm: 0.1219
aero:
  drag_area_m2: 0.02
  air_density_kgm3: 1.225
gravity_mps2: 9.81
battery:
  source: 'aged: resistances x 2, capacity x 0.8 (energympc.vehicle.ageing) of: momentum-theory prior (synthetic default)'
  capacity_ah: 1.76
  cells: 4
  cells_parallel: 1
  nominal_cell_voltage_v: 3.7
  v_min_cell_v: 3.3
  v_max_cell_v: 4.2
  initial_soc_pct: 100.0
  ocv:
    soc_pct:
    - 0.0
    - 5.0
    - 10.0
    - 15.0
    - 20.0
    - 25.0
    - 30.0
    - 35.0
    - 40.0
    - 45.0
    - 50.0
    - 55.0
    - 60.0
    - 65.0
    - 70.0
    - 75.0
    - 80.0
    - 85.0
    - 90.0
    - 95.0
    - 100.0
    cell_v:
    - 2.654
    - 3.51636
    - 3.67457
    - 3.71036
    - 3.72503
    - 3.73638
    - 3.74769
    - 3.75975
    - 3.77288
    - 3.78733
    - 3.80336
    - 3.8212
    - 3.84109
    - 3.86328
    - 3.88799
    - 3.91548
    - 3.94598
    - 3.97973
    - 4.01697
    - 4.05795
    - 4.1029
  r0_ohm: 0.0125
  rc:
  - r_ohm: 0.007838
    tau_s: 32.81
  - r_ohm: 0.0083668
    tau_s: 223.034
  current_a:
    a:
    - 0.4
    - 5.7476
    - 40.3886
    - 23.3858
    a_diff: 0.0
    throttle_range:
    - 0.0
    - 1.0
  prior:
    rotor_radius_m: 0.1143
    air_density_kgm3: 1.225
    figure_of_merit: 0.6
    coaxial_factor: 1.16
    drive_efficiency: 0.8
    avionics_current_a: 0.5
propulsion:
  v_ref_v: 14.8
  voltage_exponent: 1.0
sensors:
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
