"""Scoring of the real-time bench (pmpc_app.bench.realtime) against the issue's targets."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from pmpc_app.bench.realtime import DEFAULT_CASES, _score, row
from pmpc_app.demo.metrics import gap_excess_after

ROOT = Path(__file__).resolve().parent.parent
_EMU = {"profile": "tinker-board", "board_half_ms": 14.0, "host_half_ms": 1.505, "factor": 9.3,
        "crypto_factor": 9.3, "python_factor": 4.6, "method": "cgroup"}


def _cpu(avg: float, busiest: float) -> dict:
    return {"emulation": _EMU, "budget": {"board_cores": avg, "busiest_thread": "loop",
                                          "busiest_board_cores": busiest, "threads": {"loop": busiest}}}


def _metrics(**kw):
    m = {"deadline_misses": 3, "robot_steps": 2400, "simulated_s": 60.0,
         "fallback_s": {"r1": 0.4, "r2": 0.5, "r3": 0.6, "r4": 0.7}, "min_gap_m": 0.49, "d_safe_m": 0.5,
         "step_latency_ms": {"p99": 70.0, "median": 40.0}, "collisions": {"count": 0}, "wall_s": 75.0,
         "gap_excess_m": {"max_m": 0.1}, "time_gap_s": [{"robot": "r2", "p90": 0.9}],
         "robot_cpu": {"r1": _cpu(0.4, 0.2), "r2": _cpu(0.45, 0.25)}}
    m.update(kw)
    return m


def test_a_run_within_every_target_is_met():
    r = _score(DEFAULT_CASES[0], _metrics())
    assert r["met"] and r["late_pct"] == 0.125, r["checks"]
    line = row({**r, "case": DEFAULT_CASES[0].name, "environment": {"load_avg_1m_before": 0.1}})
    assert line.startswith("| join, 60 s | tinker-board 14 ms / host 1.50 ms = crypto x9.3, Python x4.6, cgroup | 0 | 3 of 2400 (0.12 %) | 0.4-0.7 s | "
                           "0.490 m | 70.0 ms | 0.10 m | 0.90 s | 0.40 / loop 0.20, 0.45 / loop 0.25 | yes |")


def test_each_target_fails_on_its_own():
    case = DEFAULT_CASES[0]   # late <= 0.5 %, fallback <= 0.5 s + 1 % of 60 s = 1.1 s, gap >= 0.48, p99 <= 80
    cases = {
        "late": _metrics(deadline_misses=13),
        "fallback": _metrics(fallback_s={"r1": 1.2}),
        "min gap": _metrics(min_gap_m=0.479),
        "p99": _metrics(step_latency_ms={"p99": 80.5, "median": 40.0}),
        "no collision": _metrics(collisions={"count": 1}),
        "gap excess": _metrics(gap_excess_m={"max_m": 0.16}),
        "board core per robot": _metrics(robot_cpu={"r1": _cpu(0.51, 0.2)}),
        "busiest thread": _metrics(robot_cpu={"r1": _cpu(0.4, 0.31)}),
    }
    for word, m in cases.items():
        r = _score(case, m)
        failed = [k for k, ok in r["checks"].items() if not ok]
        assert not r["met"] and len(failed) == 1 and word in failed[0], (word, failed)


def test_the_cases_run_at_the_board_profile_and_the_slower_board_has_its_own_targets():
    assert all(c.robot_cpu and c.robot_cpu.startswith("tinker-board") for c in DEFAULT_CASES)
    assert [c.scenario for c in DEFAULT_CASES[:4]] == ["join", "brake", "sinusoid", "tram"]
    slow = DEFAULT_CASES[4]
    assert slow.robot_cpu == "tinker-board:half_ms=28" and slow.scenario == "brake"
    r = _score(slow, _metrics(deadline_misses=40, min_gap_m=0.451, fallback_s={"r1": 9.0},
                              step_latency_ms={"p99": 150.0, "median": 50}))
    assert r["met"] or set(k for k, ok in r["checks"].items() if not ok) <= {"<= 0.5 board core per robot",
                                                                              "busiest thread <= 0.3"}
    assert not _score(slow, _metrics(min_gap_m=0.449))["checks"]["min gap >= 0.450 m"]


class _Trace:
    def __init__(self, t, v, gap):
        self.t, self.v, self.gap, self.robots = np.asarray(t), np.asarray(v), np.asarray(gap), ["r1", "r2"]


def test_gap_excess_counts_from_5_s_until_the_leader_slows():
    t = np.arange(0, 20, 0.1)
    v = np.column_stack([np.where(t < 12, 1.0, 0.2), np.full_like(t, 1.0)])
    gap = np.where(t < 5, 3.0, np.where(t < 12, 0.8, 2.0))[:, None]      # 0.2 m too far in the window
    e = gap_excess_after(_Trace(t, v, gap), 0.5, 0.1, after_s=5.0)
    assert abs(e["max_m"] - 0.2) < 1e-9 and 11.9 <= e["window_s"][1] <= 12.1


def test_the_table_script_formats_the_bench_json(tmp_path):
    r = _score(DEFAULT_CASES[0], _metrics())
    doc = {"bench": "realtime", "results": {"cases": [{**r, "case": "join, 60 s",
                                                       "environment": {"load_avg_1m_before": 0.3}}]}}
    (tmp_path / "b.json").write_text(json.dumps(doc))
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "realtime_table.py"), str(tmp_path / "b.json")],
                         capture_output=True, text=True, check=True).stdout.splitlines()
    assert out[0].startswith("| case | robot CPU |") and out[2].startswith("| join, 60 s |") and len(out) == 3
    assert out[1].count("---") == out[0].count(" | ") + 1
