"""The capacity bench at a tiny scale (V = 2, 1024-bit keys, 1-2 fleets, a few steps): it records real
robots' traffic, the coordinator accepts the replay, and the report carries the bound and the ratio."""

from __future__ import annotations

import pytest

from pmpc_app.bench.capacity import format_report, run_capacity_bench

pytestmark = pytest.mark.slow  # real TLS processes and a real recording run


def test_capacity_bench_runs_at_tiny_scale() -> None:
    lines = []
    r = run_capacity_bench([2], 1024, record_steps=6, duration_s=1.5, max_fleets=2, workers=(1,), say=lines.append)
    (case,) = r["cases"]
    assert case["rounds_per_step_mean"] >= 1 and case["arithmetic_cpu_ms_per_fleet_step"] > 0
    assert case["bound_fleets_per_core"] == pytest.approx(100.0 / case["arithmetic_cpu_ms_per_fleet_step"], rel=0.01)
    trials = case["trials"]
    assert trials and all(t["fleet_steps"] == t["fleets"] * 15 for t in trials)
    # the replay passes the coordinator's checks: steps close with results for every robot
    assert min(t["late_pct"] for t in trials) < 50.0, trials
    assert all(t["coordinator_cpu_s"] > 0 and t["generator_cpu_s"] > 0 for t in trials)
    assert case["ratio_to_bound"] == pytest.approx(case["fleets_held_per_core"] / case["bound_fleets_per_core"],
                                                   abs=0.01)
    assert "fleets held" in format_report(r)
