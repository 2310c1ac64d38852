# Manoeuvre library (issue 5): each entry is a reference, an initial state, a duration and an
# optional wind. Positions in m, NED (down is positive: z = -1 is 1 m above the ground); angles in
# degrees; wind blows FROM `from_deg` (clockwise from North, the report's windFrom_deg) with
# Gauss-Markov gusts of std `gust_std_mps`. `tolerance_m`: radius around the final reference
# position that counts as "reached". Add your own in a file of the same form and pass it with
# `--manoeuvres FILE`. The `_wind` variants reuse their base entry through YAML merge keys.
manoeuvres:
  hover: &hover
    description: hold still at 1 m altitude
    duration_s: 5.0
    initial: {position_m: [0.0, 0.0, -1.0], euler_deg: [0.0, 0.0, 0.0]}
    reference: {kind: setpoint, position_m: [0.0, 0.0, -1.0], yaw_deg: 0.0}
    tolerance_m: 0.1

  climb_1m: &climb_1m
    description: vertical climb from 1 m to 2 m altitude (set-point step)
    duration_s: 5.0
    initial: {position_m: [0.0, 0.0, -1.0], euler_deg: [0.0, 0.0, 0.0]}
    reference: {kind: setpoint, position_m: [0.0, 0.0, -2.0], yaw_deg: 0.0}
    tolerance_m: 0.1

  relocate_2m: &relocate_2m
    description: lateral relocation of 2 m north at 1 m altitude (set-point step)
    duration_s: 5.0
    initial: {position_m: [0.0, 0.0, -1.0], euler_deg: [0.0, 0.0, 0.0]}
    reference: {kind: setpoint, position_m: [2.0, 0.0, -1.0], yaw_deg: 0.0}
    tolerance_m: 0.1

  pitch_recovery: &pitch_recovery
    description: the report's benchmark (3.1, Fig. 13) - recover upright from -30 deg pitch
    duration_s: 5.0
    initial: {position_m: [0.0, 0.0, -1.0], euler_deg: [0.0, -30.0, 0.0]}
    reference: {kind: setpoint, position_m: [0.0, 0.0, -1.0], yaw_deg: 0.0}
    tolerance_m: 0.1

  yaw_90: &yaw_90
    description: turn 90 deg in yaw on the spot (differential thrust)
    duration_s: 5.0
    initial: {position_m: [0.0, 0.0, -1.0], euler_deg: [0.0, 0.0, 0.0]}
    reference: {kind: setpoint, position_m: [0.0, 0.0, -1.0], yaw_deg: 90.0}
    tolerance_m: 0.1

  circle: &circle
    description: one lap (13.1 s) of a 1 m radius circle at 0.5 m/s, speed ramped up over 1 s, 1 m altitude
    duration_s: 13.1
    initial: {position_m: [0.0, 0.0, -1.0], euler_deg: [0.0, 0.0, 0.0]}
    reference: {kind: circle, centre_m: [-1.0, 0.0, -1.0], radius_m: 1.0, speed_mps: 0.5,
                ramp_s: 1.0, yaw_deg: 0.0, shape: circle}
    tolerance_m: 0.15

  # The report's wind case (4.1.1): 5 m/s from 45 deg, with moderate gusts.
  hover_wind:
    <<: *hover
    description: hold still at 1 m altitude in 5 m/s wind from 45 deg
    wind: &wind {speed_mps: 5.0, from_deg: 45.0, gust_std_mps: 0.5}

  climb_1m_wind:
    <<: *climb_1m
    description: vertical climb of 1 m in 5 m/s wind from 45 deg
    wind: *wind

  relocate_2m_wind:
    <<: *relocate_2m
    description: lateral relocation of 2 m north in 5 m/s wind from 45 deg
    wind: *wind

  pitch_recovery_wind:
    <<: *pitch_recovery
    description: recover upright from -30 deg pitch in 5 m/s wind from 45 deg
    wind: *wind

  yaw_90_wind:
    <<: *yaw_90
    description: turn 90 deg in yaw in 5 m/s wind from 45 deg
    wind: *wind

  circle_wind:
    <<: *circle
    description: one lap of a 1 m radius circle at 0.5 m/s in 5 m/s wind from 45 deg
    wind: *wind
