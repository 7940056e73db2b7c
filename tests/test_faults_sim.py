"""Sensor and serial faults injected by the simulator (``pmpc sim --faults``) in HIL runs.

Sensor faults run in lockstep on ``brake`` (the frozen sensor spans the
leader's emergency stop at t = 10 s, the worst moment to trust a stale
reading). Serial faults run in real time on ``join``: in lockstep a board
that stops publishing would just stop the world with it.
"""

from __future__ import annotations

import json

import pytest

from plant_sim.faults import FaultError, parse_schedule
from tests.faults.harness import analyse, assert_safe, record_result, run_platoon

pytestmark = pytest.mark.slow  # hardware-in-the-loop / long runs: `pytest -m 'not slow'` skips them

TEST = "tests/test_faults_sim.py::"


def _run_and_record(tmp_path, test, faults, labels, no_recovery=(), **kw):
    run, _ = run_platoon(tmp_path / "run", sim_faults=faults, **kw)
    started = [e for e in run.events if e.get("what") == "fault_start"]
    assert len(started) == len(faults), started  # every fault was injected
    wins = []
    for f, label in zip(faults, labels):
        win = analyse(run, f["t"], f["t"] + f["duration"])
        record_result(TEST + test, label, run, win)
        wins.append((label, win))
    assert_safe(run)
    for label, win in wins:
        if label in no_recovery:  # known gap: the braked robot lost the one ahead (> 0.9 m)
            assert all(p["recovery_s"] is not None for n, p in win["robots"].items() if n < no_recovery[label])
        else:
            assert win["recovered"], (label, win)
    return run, dict(wins)


def test_sensor_faults(tmp_path):
    faults = [
        {"t": 2.0, "robot": "r3", "kind": "range_failed", "sensor": "fl", "duration": 2.0},
        {"t": 4.5, "robot": "r2", "kind": "range_no_target", "sensor": "fr", "duration": 2.0},
        {"t": 7.0, "robot": "r4", "kind": "encoder_glitch", "duration": 2.0, "rate": 0.3, "magnitude": 1.0},
        {"t": 9.2, "robot": "r2", "kind": "range_frozen", "sensor": "fl", "duration": 2.0},
        {"t": 12.0, "robot": "r3", "kind": "range_failed", "sensor": "front", "duration": 1.0},
    ]
    labels = ["front range sensor (fl) stuck at -1, 2 s", "front range sensor (fr) stuck at 8.19, 2 s",
              "encoder glitches (30 % of joint_states, 1 rad), 2 s",
              "front range sensor (fl) frozen during the leader's brake, 2 s",
              "both front range sensors stuck at -1, 1 s"]
    run, wins = _run_and_record(tmp_path, "test_sensor_faults", faults, labels, scenario="brake", duration_s=16.0)
    both = wins["both front range sensors stuck at -1, 1 s"]["robots"]["r3"]
    assert "brake" in both["modes"], both  # blind follower must not drive on


def test_serial_faults(tmp_path):
    faults = [
        {"t": 2.0, "robot": "r2", "kind": "serial_garbage", "duration": 2.0, "rate": 0.5},
        {"t": 5.0, "robot": "r3", "kind": "serial_bad_checksum", "duration": 2.0, "rate": 0.2},
        {"t": 8.0, "robot": "r4", "kind": "board_silent", "duration": 2.0},
        {"t": 12.5, "robot": "r2", "kind": "pty_reopen", "duration": 1.0},
    ]
    labels = ["serial garbage bytes (50 % of writes), 2 s", "serial bad checksums (20 % of frames), 2 s",
              "board stops publishing, 2 s", "pty closed, reopened 1 s later"]
    run, wins = _run_and_record(tmp_path, "test_serial_faults", faults, labels, realtime=True, duration_s=19.0,
                                no_recovery={"board stops publishing, 2 s": "r4", "pty closed, reopened 1 s later": "r4"})
    assert "brake" in wins["board stops publishing, 2 s"]["robots"]["r4"]["modes"]  # blind: must not drive on
    assert wins["pty closed, reopened 1 s later"]["robots"]["r2"]["recovery_s"] is not None


@pytest.mark.parametrize("doc, text", [
    ({"faults": [{"t": 1, "robot": "r9", "kind": "range_failed", "duration": 1}]}, "not in the fleet"),
    ({"faults": [{"t": 1, "robot": "r1", "kind": "melt", "duration": 1}]}, "kind must be one of"),
    ({"faults": [{"t": -1, "robot": "r1", "kind": "board_silent", "duration": 1}]}, "t >= 0"),
    ({"faults": [{"t": 1, "robot": "r1", "kind": "board_silent", "duration": 1, "colour": 1}]}, "unknown key"),
    ({"faults": "x"}, "list 'faults'"),
])
def test_schedule_errors_are_one_line(doc, text):
    with pytest.raises(FaultError, match=text):
        parse_schedule(json.loads(json.dumps(doc)), ["r1", "r2"])
