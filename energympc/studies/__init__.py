"""Studies: Pareto fronts of tracking vs battery use, the convex lower bound, executors."""
