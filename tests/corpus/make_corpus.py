"""Regenerate the fuzz seed corpora (``python tests/corpus/make_corpus.py``).

``rosserial/``: real rosserial frames as a ROSbot 2.0's CORE2 board and the
host exchange them (topic negotiation, time sync, every message type the
onboard link parses, the config service, TX_STOP), one file each, plus a
whole board burst. ``messages/``: real robot <-> coordinator streams (the
length-prefixed msgpack frames of :mod:`pmpc.wire.messages`) with real
ciphertext widths of a 1024- and a 2048-bit key, one message per file plus
whole conversations in both directions. Deterministic: same bytes every run.
"""

from __future__ import annotations

import random
from pathlib import Path

from pmpc.wire import ros_msgs as rm
from pmpc.wire import rosserial as rs
from pmpc.wire.messages import (Bye, Contribution, CoordinatorSide, Error, Join, KeyUpdate, RobotSide, RoundAnswer,
                                RoundRequest, StepResult, Welcome, encode_message, sealed_blob_size)
from pmpc.wire.framing import encode_frame

HERE = Path(__file__).parent


def _ros_frames() -> dict[str, bytes]:
    t = rm.Time(secs=1_700_000_000, nsecs=123_456_789)
    h = rm.Header(seq=7, stamp=t, frame_id="base_link")
    msgs = {
        "topic_request": rs.topic_request(),
        "time": rs.encode_frame(rs.TOPIC_TIME, t.serialize()),
        "tx_stop": rs.encode_frame(rs.TOPIC_TX_STOP, b""),
        "topicinfo_velocity": rs.encode_frame(rs.TOPIC_PUBLISHER, rm.TopicInfo(
            topic_id=101, topic_name="velocity", message_type=rm.Twist.TYPE, md5sum=rm.Twist.MD5,
            buffer_size=512).serialize()),
        "topicinfo_cmd_vel": rs.encode_frame(rs.TOPIC_SUBSCRIBER, rm.TopicInfo(
            topic_id=100, topic_name="cmd_vel", message_type=rm.Twist.TYPE, md5sum=rm.Twist.MD5,
            buffer_size=512).serialize()),
        "twist": rs.encode_frame(101, rm.Twist(linear=rm.Vector3(x=0.65), angular=rm.Vector3(z=-0.1)).serialize()),
        "pose": rs.encode_frame(102, rm.PoseStamped(header=h, pose=rm.Pose(
            position=rm.Point(x=1.25, y=-0.5), orientation=rm.Quaternion(w=1.0))).serialize()),
        "joint_states": rs.encode_frame(103, rm.JointState(
            header=h, name=("fl", "fr", "rl", "rr"), position=(0.1, 0.2, 0.3, 0.4),
            velocity=(1.0, 1.0, 1.0, 1.0), effort=()).serialize()),
        "range": rs.encode_frame(104, rm.Range(header=h, radiation_type=1, field_of_view=0.436,
                                               min_range=0.03, max_range=0.9, range=0.512).serialize()),
        "range_failed": rs.encode_frame(105, rm.Range(header=h, range=-1.0).serialize()),
        "battery": rs.encode_frame(106, rm.BatteryState(header=h, voltage=11.7).serialize()),
        "log": rs.encode_frame(rs.TOPIC_LOG, rm.Log(level=2, msg="imu init ok").serialize()),
        "config_request": rs.encode_frame(107, rm.ConfigurationRequest(command="EJSM", data="1").serialize()),
        "config_response": rs.encode_frame(108, rm.ConfigurationResponse(data="", result=0).serialize()),
        "max_payload": rs.encode_frame(200, bytes(range(256)) * 16),
    }
    rng = random.Random(1)
    burst = b"".join(rng.choice(list(msgs.values())) for _ in range(40))
    msgs["board_burst"] = burst
    return msgs


def _conversation(width: int, slots: tuple[int, ...]) -> tuple[list[bytes], list[bytes]]:
    """Frames robot->coordinator and coordinator->robot of a 2-step exchange (real state machines)."""
    rng = random.Random(width)
    fleet, robot_side, coord_side = "platoon2-robot", RobotSide(), CoordinatorSide()
    up, down = [], []

    def r2c(msg):
        data = robot_side.send(msg)
        coord_side.receive_data(data)
        coord_side.next_event()
        up.append(data)

    def c2r(msg):
        data = coord_side.send(msg)
        robot_side.receive_data(data)
        robot_side.next_event()
        down.append(data)

    def ct() -> int:
        return rng.getrandbits(8 * width - 2) | 1

    def blob() -> bytes:  # a sealed blob's bytes are uniform to everyone but its two robots
        return bytes(rng.getrandbits(8) for _ in range(sealed_blob_size(width)))

    r2c(Join(fleet_id=fleet, robot="r2", key_fingerprint=bytes(rng.getrandbits(8) for _ in range(32))))
    c2r(Welcome(fleet_id=fleet, robot_index=1, slot_counts=slots, ciphertext_width=width,
                ciphertexts_per_contribution=2, step_period_ms=100, step_budget_ms=80, max_iter_per_step=8,
                next_step=0, keys=(b"PMKS" + bytes(900),) * 3, key_epoch=0))
    for k in range(2):
        # robot 1 owns block 1 and contributes to it and to robot 2's block (sealed for robot 2)
        r2c(Contribution(fleet_id=fleet, step=k, width=width, ciphertexts=(ct(), ct()),
                         mode=("pmpc", "fallback")[k % 2], sealed=(b"", blob()), key_epoch=k))
        for r in (1, 2):
            c2r(RoundRequest(fleet_id=fleet, step=k, round=r, width=width, ciphertexts=(ct(),),
                             y=tuple(rng.uniform(-0.1, 3.0) for _ in range(sum(slots))), deadline_ms=70,
                             sealed=(blob(),) if r == 1 else ()))
            r2c(RoundAnswer(fleet_id=fleet, step=k, round=r, mu_plus=tuple(rng.uniform(0, 3) for _ in range(slots[1])),
                            s=rng.uniform(-1, 1), converged=r == 2))
        c2r(StepResult(fleet_id=fleet, step=k, mu=tuple(rng.uniform(0, 3) for _ in range(sum(slots))), rounds=2,
                       status="ok", modes=("pmpc", ("pmpc", "fallback")[k % 2]) + ("absent",) * (len(slots) - 2)))
        if k == 0:  # robot 2 was re-keyed: its new signed statement, the fleet's key epoch 1
            c2r(KeyUpdate(fleet_id=fleet, keys=(b"PMKS" + bytes(900),) * 3, key_epoch=1))
    r2c(Bye(reason="robot shutting down"))
    down.append(encode_frame(encode_message(Error(code="bad_ciphertext", message="round 3: slot 0: guard bits set"))))
    return up, down


def main() -> None:
    ros = HERE / "rosserial"
    ros.mkdir(exist_ok=True)
    for name, data in _ros_frames().items():
        (ros / f"{name}.bin").write_bytes(data)
    msg = HERE / "messages"
    msg.mkdir(exist_ok=True)
    for width, slots in ((256, (10, 9)), (512, (10, 9, 9, 9))):
        up, down = _conversation(width, slots)
        for i, data in enumerate(up):
            (msg / f"w{width}-up-{i:02d}.bin").write_bytes(data)
        for i, data in enumerate(down):
            (msg / f"w{width}-down-{i:02d}.bin").write_bytes(data)
        (msg / f"w{width}-up-stream.bin").write_bytes(b"".join(up))
        (msg / f"w{width}-down-stream.bin").write_bytes(b"".join(down))


if __name__ == "__main__":
    main()
