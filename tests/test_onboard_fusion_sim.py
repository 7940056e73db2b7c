"""The fusion benchmark's targets, measured on plant_sim truth.

Ratios within one run, not timings: the Kalman speed must beat the naive
finite-difference encoder speed by 2x, the fused gap must beat one raw,
geometry-corrected front sensor by 30 %, and 20 % failed reads may at most
double the fused errors. A short run keeps it quick; the figures are stable
across seeds (the bench is deterministic for a seed).
"""

from __future__ import annotations

import math

import pytest

from pmpc_app.bench.fusion import TARGETS, format_table, main, run_fusion_bench, run_fusion_suite


@pytest.fixture(scope="module")
def suite():
    return run_fusion_suite(seconds=20.0, seed=3)


def test_speed_beats_finite_difference(suite):
    r = suite["nominal"]
    assert r["speed_samples"] >= 19 * 20 - 5  # every joint_states after the warm-up
    assert r["speed_ratio"] <= TARGETS["speed_ratio"], format_table(suite)


def test_gap_beats_one_raw_sensor(suite):
    r = suite["nominal"]
    assert r["gap_samples"] >= 19 * 10 - 2
    assert r["gap_ratio"] <= TARGETS["gap_ratio"], format_table(suite)
    assert r["collisions"] == 0


def test_failed_reads_stay_bounded(suite):
    d, n = suite["degraded"], suite["nominal"]
    # About 20 % of the raw readings really failed (so the degraded run is degraded).
    assert 0.7 * n["raw_valid_samples"] <= d["raw_valid_samples"] <= 0.9 * n["raw_valid_samples"]
    rejected = sum(h["rejected"] for h in d["sensor_health"].values())
    assert rejected >= 0.15 * 2 * d["gap_samples"]
    assert math.isfinite(d["gap_max_abs_fused"]) and d["gap_max_abs_fused"] < 0.03  # no divergence
    assert suite["degraded_factor"] <= TARGETS["degraded_factor"], format_table(suite)
    assert suite["ok"]


def test_a_broken_filter_fails_the_targets(monkeypatch):
    """The bench can fail: a filter that ignores its range sensors misses the gap target."""
    import onboard.fusion as fusion

    monkeypatch.setattr(fusion.Fusion, "update_range", lambda self, t, sensor, r: False)
    r = run_fusion_bench(seconds=5.0)
    assert not r["gap_ratio"] <= TARGETS["gap_ratio"]


def test_main_prints_table(capsys):
    assert main(["--seconds", "3", "--seed", "1"]) in (0, 1)
    out = capsys.readouterr().out
    assert "speed RMS fused" in out and "nominal" in out and "fail 20%" in out
