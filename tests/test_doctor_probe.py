"""``pmpc doctor --probe``: each common ROSbot set-up problem gets its one-line diagnosis and fix.

Against the simulator (firmware 0.13 and June 2019, with ``strict_baud`` so a
host at the wrong baud is not heard, like a real UART) or a scripted pty.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import threading

import pytest

import hw_config
from onboard.board_probe import port_holders
from pmpc_app.cli import main
from pmpc.wire import ros_msgs as rm
from pmpc.wire import rosserial_session as rs
from plant_sim.runner import SimOptions, Simulator

TIMEOUT = "0.7"  # per baud; the scripted boards answer within milliseconds


def _doctor(capsys, port: str, *extra: str) -> tuple[int, list[str]]:
    rc = main(["doctor", "--port", port, "--probe", "--offline", "--probe-timeout", TIMEOUT, *extra])
    return rc, capsys.readouterr().out.splitlines()


def _line(lines: list[str], name: str) -> str:
    found = [ln for ln in lines if ln[6:].startswith(name)]
    assert len(found) == 1, lines
    return found[0]


@pytest.fixture()
def sim_board(tmp_path, request):
    robot_file = getattr(request, "param", "robots/rosbot2.yaml")
    robot = hw_config.load_robot(hw_config.bundled(robot_file))
    opt = SimOptions(links_dir=tmp_path, stall_timeout_s=0.2, duration_s=600.0, strict_baud=True)
    sim = Simulator(robot, ["r1"], [], [0.0], 600.0, options=opt)
    th = threading.Thread(target=sim.run, daemon=True)
    th.start()
    yield str(tmp_path / "r1")
    sim.stop()
    th.join(10)
    sim.close()


def test_a_stock_board_is_named_and_its_battery_md5_flagged(sim_board, capsys):
    rc, lines = _doctor(capsys, sim_board)
    assert "synced at 500000 baud, 14 endpoints announced" in _line(lines, "CORE2 board")
    assert "0.11 or later (0.13.1 is the stock release)" in _line(lines, "firmware")
    battery = _line(lines, "battery md5")
    assert battery.startswith("WARN") and "/battery" in battery and "pre-Noetic" in battery
    assert "476f837fa6771f6e16e3bf4ef96f8770" in battery and "ROS Noetic" in battery and "fix" in battery
    assert rc == 0  # a warning is not a failure


@pytest.mark.parametrize("sim_board", ["robots/rosbot2-fw2019.yaml"], indirect=True)
def test_wrong_baud_tries_the_others_and_says_which_answers(sim_board, capsys):
    rc, lines = _doctor(capsys, sim_board, "--baud", "500000")
    board = _line(lines, "CORE2 board")
    assert board.startswith("FAIL")
    assert "no answer at 500000 baud, but the board answers at 230400" in board
    assert "serial_baud: 230400" in board
    assert "0.1.0 (June 2019" in _line(lines, "firmware")
    assert rc == 1


def test_another_process_holding_the_port_is_named(pty_pair, tmp_path, capsys):
    _master, path = pty_pair
    fake = tmp_path / "husarnet-configurator"
    shutil.copy(shutil.which("sleep"), fake)
    with open(path, "rb") as port:
        holder = subprocess.Popen([str(fake), "30"], stdin=port)
    try:
        assert (holder.pid, "husarnet-configurator") in port_holders(path)
        rc, lines = _doctor(capsys, path)
        board = _line(lines, "CORE2 board")
        assert board.startswith("FAIL")
        assert f"is held by husarnet-configurator (pid {holder.pid})" in board
        assert "sudo systemctl disable --now husarnet-configurator" in board
        assert rc == 1
    finally:
        holder.kill()
        holder.wait()


def _scripted_board(master: int, session: rs.DeviceSession, stop: threading.Event) -> threading.Thread:
    """Answers the host from ``session`` (the board side) until ``stop``."""
    import select

    def serve() -> None:
        while not stop.is_set():
            if not select.select([master], [], [], 0.05)[0]:
                continue
            try:
                data = os.read(master, 4096)
            except OSError:  # EIO: nobody has the slave open (yet, or any more)
                stop.wait(0.02)
                continue
            reply = session.receive(data, 0.0)
            if reply:
                os.write(master, reply)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    return th


def test_a_board_that_talks_but_never_finishes_the_negotiation_is_unable_to_sync(pty_pair, capsys):
    master, path = pty_pair
    board = rs.DeviceSession()  # publishers only: the cmd_vel subscriber never comes
    board.advertise("pose", rm.PoseStamped)
    board.advertise("battery", rm.BatteryState)
    stop = threading.Event()
    th = _scripted_board(master, board, stop)
    try:
        rc, lines = _doctor(capsys, path)
    finally:
        stop.set()
        th.join(5)
    sync = _line(lines, "rosserial sync")
    assert sync.startswith("FAIL") and "Unable to sync" in sync
    assert "answers at 500000 baud" in sync and "never completes the topic negotiation" in sync
    assert "fix:" in sync
    assert rc == 1


def test_a_silent_board_is_tried_at_every_baud(pty_pair, capsys):
    _master, path = pty_pair
    rc, lines = _doctor(capsys, path)
    board = _line(lines, "CORE2 board")
    assert board.startswith("FAIL") and "no rosserial or Micro XRCE-DDS answer at 500000, 525000, 230400, 576000 baud" in board
    assert "fix:" in board
    assert rc == 1


@pytest.mark.parametrize("sim_board", ["robots/rosbot2-microros.yaml"], indirect=True)
def test_a_micro_ros_board_is_named_as_such(sim_board, capsys):
    rc, lines = _doctor(capsys, sim_board, "--baud", "576000", "--probe-timeout", "2.0")
    board = _line(lines, "CORE2 board")
    assert board.startswith("ok") and "Micro XRCE-DDS session at 576000 baud, 13 endpoints created" in board
    fw = _line(lines, "firmware")
    assert "micro-ROS" in fw and "rosbot_ros2_firmware" in fw and 'firmware: "micro-ros-0.x"' in fw
    assert rc == 0


@pytest.mark.parametrize("sim_board", ["robots/rosbot2-microros.yaml"], indirect=True)
def test_a_micro_ros_board_at_another_baud_is_found(sim_board, capsys):
    rc, lines = _doctor(capsys, sim_board, "--baud", "500000", "--probe-timeout", "2.0")
    board = _line(lines, "CORE2 board")
    assert board.startswith("FAIL") and "answers at 576000" in board
    assert "micro-ROS" in _line(lines, "firmware")
    assert rc == 1
