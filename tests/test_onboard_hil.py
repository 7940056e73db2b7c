"""The onboard stack hardware-in-the-loop: real `pmpc onboard` process, plant_sim pty.

A scripted leader (the simulator drives it from the scenario) and one
follower whose only link to the world is its emulated CORE2 board.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hw_config import bundled
from plant_sim.trace import load_trace


def _start(argv, log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "pmpc", *argv], stdout=open(log, "wb"),
                            stderr=subprocess.STDOUT, start_new_session=True)


@pytest.fixture(scope="module")
def fleet2(tmp_path_factory):
    out = tmp_path_factory.mktemp("fleet2")
    proc = subprocess.run([sys.executable, "-m", "pmpc", "provision", "--fleet",
                           str(bundled("fleets/platoon2-robot.yaml")), "--out", str(out / "f"), "--key-bits", "1024"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return out / "f"


def _run_follower(tmp_path, fleet2, scenario: str, duration: float, extra=(), stop_after: float | None = None):
    links = tmp_path / "links"
    sim = _start(["sim", "--fleet", str(bundled("fleets/platoon2-robot.yaml")), "--scenario", scenario,
                  "--script-leader", "--links", str(links), "--trace", str(tmp_path / "sim.jsonl"),
                  "--duration", str(duration)], tmp_path / "sim.log")
    deadline = time.monotonic() + 30
    while not (links / "r2").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    onboard = _start(["onboard", "--robot", str(bundled("robots/rosbot2.yaml")), "--keystore", str(fleet2 / "robots" / "r2"),
                      "--port", str(links / "r2"), "--clock", "lockstep", "--trace", str(tmp_path / "r2.jsonl"),
                      "--status-interval", "0", *extra], tmp_path / "onboard.log")
    try:
        if stop_after is not None:
            while time.monotonic() < deadline + 60:
                rows = (tmp_path / "r2.jsonl").read_text().splitlines() if (tmp_path / "r2.jsonl").exists() else []
                if rows and json.loads(rows[-1])["t"] >= stop_after:
                    break
                time.sleep(0.1)
            onboard.send_signal(signal.SIGTERM)
            assert onboard.wait(timeout=20) == 0, (tmp_path / "onboard.log").read_text()[-2000:]
            time.sleep(0.5)
            sim.send_signal(signal.SIGTERM)
        assert sim.wait(timeout=120) == 0, (tmp_path / "sim.log").read_text()[-2000:]
    finally:
        for p in (onboard, sim):
            if p.poll() is None:
                p.kill()
                p.wait()
    return load_trace(tmp_path / "sim.jsonl")


def test_follower_keeps_its_gap_behind_a_scripted_braking_leader(tmp_path, fleet2):
    trace = _run_follower(tmp_path, fleet2, "brake", 16.0, ["--controller", "baseline"])
    assert trace.collisions == []
    # the AUTOTRAC law stops at d_stop = d_safe / 2 = 0.25 m; the follower settles above it
    assert float(np.min(trace.gap)) > 0.25
    assert trace.v[-1, 0] < 0.02 and trace.v[-1, 1] < 0.05  # both stopped after the leader's stop
    rows = [json.loads(x) for x in (tmp_path / "r2.jsonl").read_text().splitlines()]
    assert len(rows) >= 150 and all(r["gap"] is not None for r in rows)


def test_coordinator_unreachable_means_fallback_not_a_crash(tmp_path, fleet2):
    trace = _run_follower(tmp_path, fleet2, "join", 8.0, ["--coordinator", "127.0.0.1:9"])
    rows = [json.loads(x) for x in (tmp_path / "r2.jsonl").read_text().splitlines()]
    assert {r["link"] for r in rows} == {"unreachable"}
    assert {r["mode"] for r in rows} <= {"fallback", "brake"}
    assert trace.collisions == []


def test_sigterm_commands_zero_speed_last(tmp_path, fleet2):
    trace = _run_follower(tmp_path, fleet2, "join", 30.0, ["--controller", "baseline"], stop_after=4.0)
    host_cmds = [c for c in trace.commands if c["robot"] == "r2" and c["source"] == "host"]
    assert len(host_cmds) > 30
    assert host_cmds[-1]["linear_x"] == 0.0
    assert any(c["linear_x"] > 0.3 for c in host_cmds[:-1])
