"""Network faults between robots and coordinator (a TCP proxy per robot), in real time.

Real time, because in lockstep the world waits for the robots: a delay would
only show as wall time, never as a late step. Each run carries its faults one
after the other, each followed by a clean stretch to measure recovery.
"""

from __future__ import annotations

import pytest

from tests.faults.harness import Action, analyse, assert_safe, record_result, run_platoon

pytestmark = pytest.mark.slow  # hardware-in-the-loop / long runs: `pytest -m 'not slow'` skips them

TEST = "tests/test_faults_network.py::"


def _set(robots, **attrs):
    def fn(ctx):
        for r in robots:
            for k, v in attrs.items():
                setattr(ctx.proxies[r], k, v)
    return fn


ALL = ("r1", "r2", "r3", "r4")


def _cases(run, spec):
    out = []
    for label, start, end in spec:
        win = analyse(run, run.fired[start], run.fired[end])
        out.append((label, win))
    return out


def _check(run, cases, test):
    for label, win in cases:
        record_result(TEST + test, label, run, win)
    assert_safe(run)
    for label, win in cases:
        assert win["recovered"], (label, win)


def test_delay_all_and_one_slow_robot(tmp_path):
    actions = [
        Action("+50 on", _set(ALL, delay_s=0.05), t_s=3.0), Action("+50 off", _set(ALL, delay_s=0.0), t_s=6.0),
        Action("+200 on", _set(ALL, delay_s=0.2), t_s=9.0), Action("+200 off", _set(ALL, delay_s=0.0), t_s=12.0),
        Action("r3 on", _set(["r3"], delay_s=0.2), t_s=15.0), Action("r3 off", _set(["r3"], delay_s=0.0), t_s=18.0),
    ]
    run, _ = run_platoon(tmp_path / "run", duration_s=23.0, realtime=True, actions=actions, proxies=True)
    cases = _cases(run, [("network delay +50 ms, all robots, 3 s", "+50 on", "+50 off"),
                         ("network delay +200 ms, all robots, 3 s", "+200 on", "+200 off"),
                         ("network delay +200 ms, r3 only, 3 s", "r3 on", "r3 off")])
    _check(run, cases, "test_delay_all_and_one_slow_robot")
    # +200 ms per direction cannot fit a 65 ms step budget: everyone must have left pmpc
    w200 = dict(cases)["network delay +200 ms, all robots, 3 s"]
    assert all(p["left_pmpc_after_s"] is not None for p in w200["robots"].values()), w200


def test_dropped_connections(tmp_path):
    actions = [
        Action("5% on", _set(ALL, drop_rate=0.05), t_s=3.0), Action("5% off", _set(ALL, drop_rate=0.0), t_s=7.0),
        Action("30% on", _set(ALL, drop_rate=0.30), t_s=10.0), Action("30% off", _set(ALL, drop_rate=0.0), t_s=14.0),
    ]
    # the run lasts until the last window's settle time (analyse's 6 s) is over: ending at
    # 19 s cut it to 5 s, and a slow reconnect then read as "not recovered"
    run, ctx = run_platoon(tmp_path / "run", duration_s=21.0, realtime=True, actions=actions, proxies=True)
    cases = _cases(run, [("5 % dropped connections per 0.1 s, all robots, 4 s", "5% on", "5% off"),
                         ("30 % dropped connections per 0.1 s, all robots, 4 s", "30% on", "30% off")])
    _check(run, cases, "test_dropped_connections")
    assert sum(p.drops for p in ctx.proxies.values()) >= 10  # the fault really happened
