"""The bench's supervisor section (issue 11, must-show 5): the supervisor's own work per step is
measured apart from the NMPC's solve, on the same run (no timing is asserted here)."""

from __future__ import annotations

from energympc.bench.overhead import supervisor_overhead


def test_supervisor_overhead_reports_its_own_time_beside_the_nmpc_step():
    r = supervisor_overhead(duration_s=0.4)
    assert r["steps"] == 19  # 0.4 s at 50 Hz, the pre-flight step excluded
    own, nmpc = r["supervisor_own"], r["nmpc_step"]
    assert 0 < own["median_ms"] <= own["p90_ms"] <= own["p99_ms"]
    assert 0 < nmpc["median_ms"]
    assert r["ratio_own_to_nmpc_median"] == own["median_ms"] / nmpc["median_ms"]
