"""plant_sim announces what the real firmware announces, field by field, and publishes once synced.

The expectation is tests/firmware_facts.py (typed in from the firmware's
main.cpp and ros_lib; see the commits cited there), not plant_sim's tables.
"""

from __future__ import annotations

import dataclasses

import pytest

import hw_config
from pmpc.wire import ros_msgs as rm
from pmpc.wire.rosbot_firmware import FIRMWARES, PROFILES, identify_firmware
from pmpc.wire.rosserial import TOPIC_TIME, FrameParser, encode_frame
from plant_sim.runner import SimOptions, Simulator
from tests.firmware_facts import ALL_SLASHED, JUNE_2019, V0_13_1, V0_16_2, V0_16_2_BAUD


def _robot(firmware: str | None):
    if firmware == "2019-06":
        return hw_config.load_robot(hw_config.bundled("robots/rosbot2-fw2019.yaml"))
    robot = hw_config.load_robot(hw_config.bundled("robots/rosbot2.yaml"))
    return robot if firmware is None else dataclasses.replace(robot, firmware=firmware)


def _board(firmware: str | None):
    sim = Simulator(_robot(firmware), ["r1"], [], [0.2], 10.0,
                    options=SimOptions(use_ptys=False, stall_timeout_s=None))
    out: list[bytes] = []
    board = sim.boards[0]
    board.send = out.append
    return sim, board, out


def _frames(data: list[bytes]):
    p = FrameParser()
    p.feed(b"".join(data))
    return list(p.frames())


def _announced(firmware: str | None):
    _sim, board, out = _board(firmware)
    board.receive(encode_frame(0, b""))  # topic request
    frames = _frames(out)
    infos = [(f.topic_id, rm.TopicInfo.deserialize(f.payload)) for f in frames if f.topic_id < TOPIC_TIME]
    return frames, [(fid, i.topic_id, i.topic_name, i.message_type, i.md5sum, i.buffer_size) for fid, i in infos]


def test_the_default_board_announces_exactly_what_v0_13_1_announces():
    frames, got = _announced(None)
    assert frames[0].topic_id == TOPIC_TIME  # requestSyncTime() comes before negotiateTopics()
    assert len(got) == len(V0_13_1)
    for i, (mine, theirs) in enumerate(zip(got, V0_13_1)):
        for field, a, b in zip(("frame id", "topic_id", "name", "type", "md5", "buffer"), mine, theirs):
            assert a == b, f"TopicInfo {i} ({theirs[2]}): {field} {a!r}, firmware {b!r}"


def test_the_june_2019_board_announces_exactly_what_556cdd8_announces():
    _frames_, got = _announced("2019-06")
    assert got == JUNE_2019


def test_the_0_9_board_announces_exactly_what_6f8f24f_announces():
    _frames_, got = _announced("0.9")
    assert got == ALL_SLASHED


def test_the_0_16_board_announces_exactly_what_0_16_2_announces():
    _frames_, got = _announced("0.16")
    assert got == V0_16_2
    robot = hw_config.load_robot(hw_config.bundled("robots/rosbot2-fw016.yaml"))
    assert robot.firmware == "0.16" and robot.serial_baud == V0_16_2_BAUD == PROFILES["0.16"].baud


def test_the_0_16_board_sends_the_noetic_battery_layout():
    _sim, msgs = _published_right_after_sync("0.16")
    battery = rm.BatteryState.deserialize(dict(msgs)["battery"], rm.BatteryState.MD5)
    assert battery.voltage > 10 and battery.present


def test_firmware_names_agree_with_the_robot_file_loader():
    assert tuple(hw_config.loader.FIRMWARES) == FIRMWARES


@pytest.mark.parametrize("entries, label", [
    (V0_13_1, "0.11 or later"), (JUNE_2019, "0.1.0 (June 2019"), (ALL_SLASHED, "0.4-0.9"), (V0_16_2, "0.14-0.16"),
])
def test_the_firmware_is_told_from_what_it_announces(entries, label):
    infos = [rm.TopicInfo(tid, name, mtype, md5, size) for _f, tid, name, mtype, md5, size in entries]
    assert identify_firmware(infos).startswith(label)


def _published_right_after_sync(firmware: str | None):
    """What the board sends in answer to a topic request alone (no cmd_vel, no time passing)."""
    sim, board, out = _board(firmware)
    board.receive(encode_frame(0, b""))
    sim.step_loop(max_wait=0.0)  # the start rule is met (its only host is connected): boards publish
    frames = _frames(out)
    ids = {rm.TopicInfo.deserialize(f.payload).topic_id: rm.TopicInfo.deserialize(f.payload).topic_name
           for f in frames if f.topic_id in (0, 2)}
    return sim, [(ids[f.topic_id], f.payload) for f in frames if f.topic_id in ids]


def test_a_synced_board_publishes_at_once_before_any_cmd_vel():
    sim, msgs = _published_right_after_sync(None)
    assert sim.world.time_ms == 0
    names = [n for n, _ in msgs]
    assert names[-1] == "pose" and "velocity" in names and "range/fr" in names and "battery" in names
    assert "joint_states" not in names  # v0.13: off until EJSM 1
    pose = rm.PoseStamped.deserialize(dict(msgs)["pose"])
    assert pose.header.stamp.to_sec() == 0.0 and pose.header.frame_id == "odom"
    assert rm.Twist.deserialize(dict(msgs)["velocity"]).linear.x == pytest.approx(0.2, abs=0.01)


def test_the_june_2019_board_differs_where_its_main_cpp_does():
    sim, msgs = _published_right_after_sync("2019-06")
    by = dict(msgs)
    assert "/joint_states" in by  # always on: that firmware has no config service
    assert rm.PoseStamped.deserialize(by["/pose"]).header.frame_id == "rosbot"
    fw = sim.firmwares[0]
    assert not fw.watchdog_enabled  # the speed watchdog came in 0.4.0
    assert fw.periods["battery"] == 500 and fw.periods["range"] == 200  # every 50th / 20th 10 ms turn
    assert PROFILES["2019-06"].baud == 230400 == sim.world.robots[0].cfg.serial_baud


def test_in_lockstep_the_first_state_waits_until_every_host_is_connected():
    """No stack may start its step 0 (and the coordinator's) before the others are in."""
    sim = Simulator(_robot(None), ["r1", "r2"], [0.6], [0.2, 0.2], 10.0,
                    options=SimOptions(use_ptys=False, stall_timeout_s=None))
    outs: list[list[bytes]] = [[], []]
    for board, out in zip(sim.boards, outs):
        board.send = out.append
    sim.boards[0].receive(encode_frame(0, b""))
    sim.step_loop(max_wait=0.0)
    user = lambda out: [f for f in _frames(out) if f.topic_id >= 100]  # noqa: E731
    assert user(outs[0]) == [] and not sim.clock.started
    sim.boards[1].receive(encode_frame(0, b""))
    sim.step_loop(max_wait=0.0)
    assert sim.clock.started and sim.world.time_ms == 0
    assert user(outs[0]) and user(outs[1])  # both got their stamp-0 state at the start
