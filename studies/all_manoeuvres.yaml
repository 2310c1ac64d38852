# Every shipped manoeuvre, with and without the report's 5 m/s wind from 45 deg.
#   energympc pareto --sweep studies/all_manoeuvres.yaml --executor dask-local --out results/
description: weighted-sum fronts of all shipped manoeuvres (15 points each)
manoeuvres: [hover, climb_1m, relocate_2m, pitch_recovery, yaw_90, circle,
             hover_wind, climb_1m_wind, relocate_2m_wind, pitch_recovery_wind, yaw_90_wind,
             circle_wind]
method: weights
measure: charge
points: 15
