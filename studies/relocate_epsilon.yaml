# Epsilon-constraint sweep of the relocation: minimise tracking subject to a cap eps [A] on the
# pack current at every node of every horizon (a power cap, I(dF, 0) <= eps, applied as the
# throttle cap u_upper[2] = I^-1(eps): a runtime bound of the same compiled solver). eps is NOT
# a battery budget per horizon or per manoeuvre: the charge [mAh] each cap costs is measured.
# 15 points: no cap (tracking only), then 14 caps in equal steps of current from the
# tracking-only run's peak current down to the hover current + 2 A.
#   energympc pareto --sweep studies/relocate_epsilon.yaml --out results/
description: relocate_2m, epsilon-constraint on the pack current (power cap) at every node
manoeuvres: [relocate_2m]
method: epsilon
measure: charge          # the battery use reported and filtered on; eps itself is in A
points: 15
