# Epsilon-constraint sweep of the relocation: minimise tracking s.t. energy over the horizon <= eps
# (eps from no cap down to the energy-heavy anchor's horizon use, 15 values).
description: relocate_2m, epsilon-constraint on the horizon charge
manoeuvres: [relocate_2m]
method: epsilon
measure: charge
points: 15
