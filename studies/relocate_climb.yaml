# Issue 5 item 1: the weighted-sum front of the relocation and the climb (15 weights each).
#   energympc pareto --sweep studies/relocate_climb.yaml --out results/
description: tracking vs charge on relocate_2m and climb_1m, weighted sum, 15 points
manoeuvres: [relocate_2m, climb_1m]
method: weights
measure: charge          # charge [mAh] | soc [%] | energy [Wh]
points: 15               # evenly spaced from tracking-only to the energy-heavy anchor
