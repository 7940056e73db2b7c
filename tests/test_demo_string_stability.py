"""String-stability figures against synthetic traces whose ratios are known by construction."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from pmpc_app.demo.string_stability import steady_window, string_stability, trace_string_stability

DT = 0.01
PERIOD = 5.0


def _platoon(speed_gains, gap_amps, t_end=60.0, lag_s=0.3, jitter=False):
    """Leader 0.65 + 0.05 sin(w t); follower i's amplitude is the leader's times the product of
    ``speed_gains[:i]``, each delayed ``lag_s`` more; gap i is 0.5 + gap_amps[i] sin(...)."""
    t = np.arange(0.0, t_end + DT / 2, DT)
    w = 2 * math.pi / PERIOD
    amps = 0.05 * np.cumprod([1.0, *speed_gains])
    v = np.column_stack([0.65 + a * np.sin(w * (t - i * lag_s)) for i, a in enumerate(amps)])
    gap = np.column_stack([0.5 + b + b * np.sin(w * (t - i * lag_s) + 0.7) for i, b in enumerate(gap_amps)])
    if jitter:  # PID-like jitter at 50 Hz that the 0.1 s mean removes
        v = v + 0.003 * np.sin(2 * math.pi * 50 * t)[:, None]
    return t, v, gap


def test_known_ratios_are_recovered():
    t, v, gap = _platoon([0.9, 1.1, 0.95], [0.02, 0.01, 0.015])
    r = string_stability(t, v, gap, ["a", "b", "c", "d"])
    assert r["window_s"] == [20.0, 60.0]
    got = [f["speed_oscillation_ratio"] for f in r["followers"]]
    assert got == pytest.approx([0.9, 1.1, 0.95], abs=2e-3)
    l2 = [f["l2_spacing_error_ratio"] for f in r["followers"]]
    assert l2[0] is None and l2[1:] == pytest.approx([0.5, 1.5], abs=2e-3)
    assert r["worst_speed_oscillation_ratio"] == pytest.approx(1.1, abs=2e-3)
    assert r["worst_l2_spacing_error_ratio"] == pytest.approx(1.5, abs=2e-3)
    # ||e|| over 40 s of b sin: b sqrt(40 / 2); e is the gap minus its mean, so the offset b drops out
    assert r["followers"][0]["spacing_error_l2"] == pytest.approx(0.02 * math.sqrt(20.0), rel=2e-3)
    assert r["followers"][0]["speed_std_mps"] == pytest.approx(0.045 / math.sqrt(2), rel=3e-3)
    assert [f["predecessor"] for f in r["followers"]] == ["a", "b", "c"]


def test_wheel_jitter_does_not_move_the_ratios():
    t, v, gap = _platoon([0.9, 1.1], [0.02, 0.01], jitter=True)
    got = [f["speed_oscillation_ratio"] for f in string_stability(t, v, gap, ["a", "b", "c"])["followers"]]
    assert got == pytest.approx([0.9, 1.1], abs=2e-3)


def test_window_rule():
    assert steady_window(60.0) == (20.0, 60.0)      # the last 40 s
    assert steady_window(30.0) == (10.0, 30.0)      # never the first third
    assert steady_window(180.0) == (140.0, 180.0)
    t, v, gap = _platoon([0.9], [0.02], t_end=30.0)
    assert string_stability(t, v, gap, ["a", "b"], window=(5.0, 25.0))["window_s"] == [5.0, 25.0]


def test_an_unexcited_string_gives_no_ratios():
    t = np.arange(0.0, 60.0, DT)
    v = np.full((t.size, 3), 0.65) + 1e-3 * np.random.default_rng(0).standard_normal((t.size, 3))
    gap = np.full((t.size, 2), 0.5)
    r = string_stability(t, v, gap, ["a", "b", "c"])
    assert r["excited"] is False and r["worst_speed_oscillation_ratio"] is None
    assert all(f["speed_oscillation_ratio"] is None for f in r["followers"])


def test_trace_wrapper_reads_a_trace():
    t, v, gap = _platoon([0.9, 0.8], [0.02, 0.01])
    tr = SimpleNamespace(t=t, v=v, gap=gap, robots=["r1", "r2", "r3"])
    r = trace_string_stability(tr)
    assert [f["robot"] for f in r["followers"]] == ["r2", "r3"]
    assert r["followers"][1]["speed_oscillation_ratio"] == pytest.approx(0.8, abs=2e-3)
