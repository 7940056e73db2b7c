"""Scoring of the real-time bench (pmpc_app.bench.realtime) against the issue's targets."""

from __future__ import annotations

from pmpc_app.bench.realtime import DEFAULT_CASES, _row, _score


def _metrics(**kw):
    m = {"deadline_misses": 3, "robot_steps": 2400, "simulated_s": 60.0,
         "fallback_s": {"r1": 0.4, "r2": 0.5, "r3": 0.6, "r4": 0.7}, "min_gap_m": 0.49, "d_safe_m": 0.5,
         "step_latency_ms": {"p99": 70.0, "median": 40.0}, "collisions": {"count": 0}, "wall_s": 75.0}
    m.update(kw)
    return m


def test_a_run_within_every_target_is_met():
    r = _score(DEFAULT_CASES[0], _metrics())
    assert r["met"] and r["late_pct"] == 0.125
    assert "| defaults (join, 60 s) | 0 | 3 of 2400 (0.12 %) | 0.4-0.7 s | 0.490 m | 70.0 ms | yes |" in \
        _row({**r, "case": DEFAULT_CASES[0].name, "environment": {"load_avg_1m_before": 0.1}})


def test_each_target_fails_on_its_own():
    case = DEFAULT_CASES[0]   # late <= 0.5 %, fallback <= 0.5 s + 1 % of 60 s = 1.1 s, gap >= 0.48, p99 <= 80
    cases = {
        "late": _metrics(deadline_misses=13),
        "fallback": _metrics(fallback_s={"r1": 1.2}),
        "min gap": _metrics(min_gap_m=0.479),
        "p99": _metrics(step_latency_ms={"p99": 80.5, "median": 40.0}),
        "no collision": _metrics(collisions={"count": 1}),
    }
    for word, m in cases.items():
        r = _score(case, m)
        failed = [k for k, ok in r["checks"].items() if not ok]
        assert not r["met"] and len(failed) == 1 and word in failed[0], (word, failed)


def test_the_slow_cpu_case_has_its_own_looser_targets():
    brake = DEFAULT_CASES[1]
    assert brake.robot_cpu_factor == 10 and brake.scenario == "brake"
    r = _score(brake, _metrics(deadline_misses=20, min_gap_m=0.475, step_latency_ms={"p99": 88.0, "median": 50}))
    assert r["met"], r["checks"]
