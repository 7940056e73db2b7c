"""The onboard stack hardware-in-the-loop: real `pmpc onboard` process, plant_sim pty.

A scripted leader (the simulator drives it from the scenario) and one
follower whose only link to the world is its emulated CORE2 board. The board
runs each firmware the simulator emulates (the robot file's ``firmware``):
v0.13.1's relative names, the June 2019 build's mixed names, v0.9.2's
all-slashed names, the micro-ROS firmware's XRCE-DDS (the robot file tells
the stack that one: the board is the client there, the stack the agent).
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


def firmware_files(tmp_path: Path, firmware: str) -> tuple[Path, Path]:
    """(robot file, fleet file) for a platoon2-robot fleet whose boards run ``firmware``."""
    if firmware == "0.13":
        return bundled("robots/rosbot2.yaml"), bundled("fleets/platoon2-robot.yaml")
    if firmware == "2019-06":
        robot = bundled("robots/rosbot2-fw2019.yaml")
    elif firmware == "micro-ros-0.x":
        robot = bundled("robots/rosbot2-microros.yaml")
    elif firmware == "0.16":
        robot = bundled("robots/rosbot2-fw016.yaml")
    else:  # 0.9: rosbot2.yaml with the firmware swapped; rates kept (its 60 ms pose fits no 0.1 s period)
        robot = tmp_path / f"rosbot2-fw{firmware}.yaml"
        robot.write_text(bundled("robots/rosbot2.yaml").read_text().replace(
            "kind: robot\n", f'kind: robot\nfirmware: "{firmware}"\n'))
    fleet = tmp_path / f"platoon2-fw{firmware}.yaml"
    fleet.write_text(bundled("fleets/platoon2-robot.yaml").read_text().replace(
        "robot: ../robots/rosbot2.yaml", f"robot: {robot}"))
    return robot, fleet


def _run_follower(tmp_path, fleet2, scenario: str, duration: float, extra=(), stop_after: float | None = None,
                  firmware: str = "0.13", sim_extra=(), onboard_robot: Path | None = None):
    links = tmp_path / "links"
    robot, fleet = firmware_files(tmp_path, firmware)
    robot = onboard_robot or robot
    sim = _start(["sim", "--fleet", str(fleet), "--scenario", scenario,
                  "--script-leader", "--links", str(links), "--trace", str(tmp_path / "sim.jsonl"),
                  "--duration", str(duration), *sim_extra], tmp_path / "sim.log")
    deadline = time.monotonic() + 30
    while not (links / "r2").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    onboard = _start(["onboard", "--robot", str(robot), "--keystore", str(fleet2 / "robots" / "r2"),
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


@pytest.mark.parametrize("firmware", ["0.13", "2019-06", "0.9", "0.16", "micro-ros-0.x"])
def test_follower_keeps_its_gap_behind_a_scripted_braking_leader(tmp_path, fleet2, firmware):
    trace = _run_follower(tmp_path, fleet2, "brake", 16.0, ["--controller", "baseline"], firmware=firmware)
    sim_log = (tmp_path / "sim.log").read_text()
    assert " 0 stalls" in sim_log, sim_log[-500:]  # the board published once synced: no start stall
    onboard_log = (tmp_path / "onboard.log").read_text()
    assert "not connected" not in onboard_log and "md5 mismatch" not in onboard_log, onboard_log[-2000:]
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


def test_micro_ros_board_reset_mid_run_is_survived(tmp_path, fleet2):
    """The micro-ROS board reboots at 4 s: the stack takes up its new session and entities."""
    faults = tmp_path / "faults.yaml"
    faults.write_text("faults:\n  - {t: 4.0, robot: r2, kind: board_reset, duration: 0.1}\n")
    trace = _run_follower(tmp_path, fleet2, "brake", 10.0, ["--controller", "baseline"], firmware="micro-ros-0.x",
                          sim_extra=["--faults", str(faults)])
    events = [e for e in trace.events if e.get("robot") == "r2"]
    whats = [e["what"] for e in events]
    assert whats.count("connected") == 2 and "reset" in whats, whats
    host_cmds = [c for c in trace.commands if c["robot"] == "r2" and c["source"] == "host"]
    assert any(c["t"] > 5.0 for c in host_cmds)            # commands flow again after the reboot
    assert trace.collisions == [] and float(np.min(trace.gap)) > 0.25


def test_the_stack_finds_the_boards_baud_by_itself(tmp_path, fleet2):
    """A 0.16.2 board at 525000 baud behind a UART-like pty; the robot file says 500000."""
    wrong = tmp_path / "rosbot2-wrong-baud.yaml"
    wrong.write_text(bundled("robots/rosbot2-fw016.yaml").read_text().replace("serial_baud: 525000",
                                                                               "serial_baud: 500000"))
    trace = _run_follower(tmp_path, fleet2, "brake", 8.0, ["--controller", "baseline", "--log-level", "INFO"],
                          firmware="0.16",
                          sim_extra=["--strict-baud"], onboard_robot=wrong)
    log = (tmp_path / "onboard.log").read_text()
    assert "the board answers at 525000 baud" in log, log[-2000:]
    assert trace.collisions == [] and any(c["robot"] == "r2" and c["source"] == "host" for c in trace.commands)

