"""Core2Link against a minimal CORE2 written here from the rosserial spec.

The "board" is the master side of a pty; the link opens the slave through a
symlink, exactly as it opens /dev/ttyS1. Every frame the board sends is built
by hand below (header, checksums, ROS1 serialisation, TopicInfo), and every
frame the link sends is parsed by hand, so the link is checked against the
protocol, not against the project's own codec. The ids follow the stock
firmware: subscribers from 100 (/config request, /cmd_vel), publishers from
125 (/config response first).
"""

from __future__ import annotations

import errno
import hashlib
import logging
import os
import select
import struct
import time
import tty
from pathlib import Path

import numpy as np
import pytest

from onboard.core2_link import Core2Link, SensorEvent

# --- the protocol, by hand -------------------------------------------------------

TOPIC_REQUEST = bytes.fromhex("ff fe 00 00 ff 00 00 ff")
MD5_TWIST = "9f195f881246fdfa2798d1d3eebca84a"
MD5_JOINT_STATE = "3066dcd76a6cfaef579bd0f34173e9fd"
MD5_RANGE = "c005c34273dc426c67a020a87bc24148"
MD5_POSE_STAMPED = "d3812c3cbc69362b77dc0b19b345f8f5"
MD5_BATTERY_OLD = "476f837fa6771f6e16e3bf4ef96f8770"
# rosbot_ekf/Configuration: md5 of the canonical text (constants first).
MD5_CONFIG_REQ = hashlib.md5(b"string command\nstring data").hexdigest()
MD5_CONFIG_RESP = hashlib.md5(
    b"uint8 SUCCESS=0\nuint8 FAILURE=1\nuint8 COMMAND_NOT_FOUND=2\nstring data\nuint8 result").hexdigest()
CONFIG_TYPE = "rosbot_ekf/Configuration"

ID_CONFIG_REQ, ID_CMD_VEL = 100, 101
ID_CONFIG_RESP, ID_JOINTS, ID_RANGE_FL, ID_RANGE_FR, ID_POSE, ID_BATTERY = 125, 126, 127, 128, 129, 130
# (frame id of the TopicInfo, topic id, name, type, md5)
ANNOUNCE = [
    (2, ID_CONFIG_RESP, "/config", CONFIG_TYPE, MD5_CONFIG_RESP),
    (0, ID_JOINTS, "/joint_states", "sensor_msgs/JointState", MD5_JOINT_STATE),
    (0, ID_RANGE_FL, "/range/fl", "sensor_msgs/Range", MD5_RANGE),
    (0, ID_RANGE_FR, "/range/fr", "sensor_msgs/Range", MD5_RANGE),
    (0, ID_POSE, "/pose", "geometry_msgs/PoseStamped", MD5_POSE_STAMPED),
    (0, ID_BATTERY, "/battery", "sensor_msgs/BatteryState", MD5_BATTERY_OLD),
    (3, ID_CONFIG_REQ, "/config", CONFIG_TYPE, MD5_CONFIG_REQ),
    (1, ID_CMD_VEL, "/cmd_vel", "geometry_msgs/Twist", MD5_TWIST),
]
CONFIG_EJSM_1 = bytes.fromhex("ff fe 0d 00 f2 64 00 04 00 00 00 45 4a 53 4d 01 00 00 00 31 36")


def frame(topic_id: int, payload: bytes) -> bytes:
    n = len(payload)
    tid = struct.pack("<H", topic_id)
    return (b"\xff\xfe" + struct.pack("<H", n) + bytes([255 - ((n & 255) + (n >> 8)) % 256]) + tid
            + payload + bytes([255 - (sum(tid) + sum(payload)) % 256]))


def rstr(s: str) -> bytes:
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def topic_info(topic_id: int, name: str, mtype: str, md5: str) -> bytes:
    return struct.pack("<H", topic_id) + rstr(name) + rstr(mtype) + rstr(md5) + struct.pack("<i", 512)


def header(seq: int, t: float, frame_id: str) -> bytes:
    ns = round(t * 1e9)
    return struct.pack("<III", seq, ns // 10**9, ns % 10**9) + rstr(frame_id)


def joint_state(seq: int, t: float, angles: list[float]) -> bytes:
    names = ["front_left_wheel_hinge", "front_right_wheel_hinge", "rear_left_wheel_hinge",
             "rear_right_wheel_hinge"]
    return (header(seq, t, "base_link") + struct.pack("<I", 4) + b"".join(rstr(n) for n in names)
            + struct.pack("<I4d", 4, *angles) + struct.pack("<II", 0, 0))


def range_msg(seq: int, t: float, r: float, frame_id: str = "range_fl") -> bytes:
    return header(seq, t, frame_id) + struct.pack("<B4f", 1, 0.436, 0.03, 0.9, r)


def twist_of(payload: bytes) -> tuple[float, ...]:
    assert len(payload) == 48
    return struct.unpack("<6d", payload)


class FakeBoard:
    """The board's end of a pty: reads the link's frames, writes hand-built ones."""

    def __init__(self, link_path: Path, *, create: bool = True) -> None:
        self.link_path = link_path
        self.fd = -1
        self.raw = bytearray()
        self.frames: list[tuple[int, bytes]] = []
        self.cursor = 0
        self._buf = bytearray()
        if create:
            self.new_pty()

    def new_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # before anyone opens it: nothing gets cooked or echoed
        path = os.ttyname(slave)
        os.close(slave)
        os.set_blocking(master, False)
        self.fd = master
        tmp = self.link_path.with_name(self.link_path.name + ".tmp")
        if tmp.is_symlink():
            tmp.unlink()
        os.symlink(path, tmp)
        os.replace(tmp, self.link_path)
        self._buf.clear()

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def send(self, data: bytes) -> None:
        os.write(self.fd, data)

    def pump(self, timeout: float = 0.02) -> None:
        ready, _, _ = select.select([self.fd], [], [], timeout)
        if not ready:
            return
        try:
            data = os.read(self.fd, 65536)
        except BlockingIOError:
            return
        except OSError as exc:  # EIO: nobody has the slave open right now
            assert exc.errno == errno.EIO
            time.sleep(timeout)
            return
        self.raw += data
        self._buf += data
        self._parse()

    def _parse(self) -> None:
        buf = self._buf
        while True:
            i = buf.find(b"\xff\xfe")
            if i < 0 or len(buf) - i < 7:
                return
            del buf[:i]
            n = buf[2] | buf[3] << 8
            assert buf[4] == 255 - ((n & 255) + (n >> 8)) % 256, "bad length checksum from the link"
            if len(buf) < 8 + n:
                return
            tid = buf[5] | buf[6] << 8
            payload = bytes(buf[7:7 + n])
            assert buf[7 + n] == 255 - (buf[5] + buf[6] + sum(payload)) % 256, "bad checksum from the link"
            self.frames.append((tid, payload))
            del buf[:8 + n]

    def expect(self, pred, timeout: float = 10.0) -> tuple[int, bytes]:
        """The next frame (after the cursor) satisfying ``pred``; fails after ``timeout``."""
        deadline = time.monotonic() + timeout
        while True:
            while self.cursor < len(self.frames):
                f = self.frames[self.cursor]
                self.cursor += 1
                if pred(*f):
                    return f
            assert time.monotonic() < deadline, f"no expected frame; got {self.frames[-5:]}"
            self.pump()

    def announce(self, entries=ANNOUNCE) -> None:
        self.send(frame(10, bytes(8)))  # the board's time request comes first
        self.send(b"".join(frame(fid, topic_info(tid, name, mtype, md5)) for fid, tid, name, mtype, md5 in entries))

    def handshake(self, answer_config: bool = True) -> None:
        self.expect(lambda tid, p: tid == 0 and p == b"")
        self.announce()
        self.expect(lambda tid, p: tid == 10 and len(p) == 8)  # the link answers the time request
        if answer_config:
            self.expect(lambda tid, p: tid == ID_CONFIG_REQ)
            self.send(frame(ID_CONFIG_RESP, rstr("") + b"\x00"))


@pytest.fixture()
def board(tmp_path):
    b = FakeBoard(tmp_path / "core2")
    yield b
    b.close()


def make_link(path: "Path | str", **kw) -> Core2Link:
    kw.setdefault("silence_timeout_s", 1.0)
    kw.setdefault("service_timeout_s", 0.5)
    kw.setdefault("reopen_backoff_s", (0.05, 0.2))
    return Core2Link(str(path), **kw)


def wait(pred, timeout: float = 10.0, board: FakeBoard | None = None) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, "condition not reached"
        if board is not None:
            board.pump(0.01)
        else:
            time.sleep(0.01)


def drain_until(link: Core2Link, topic: str, stamp: float, board: FakeBoard) -> list[SensorEvent]:
    assert link.wait_for_stamp(topic, stamp, 10.0)
    board.pump(0.0)
    return link.poll()


# --- tests -------------------------------------------------------------------------


def test_constructor_does_no_io(tmp_path):
    link = Core2Link(str(tmp_path / "nothing-here"))
    st = link.status()
    assert not st.port_open and not st.connected and st.open_failures == 0
    link.send_velocity(0.2)  # not started: dropped and counted, no exception
    assert link.status().dropped_commands == 1
    assert link.poll() == []


def test_handshake_config_cmd_vel_sensors_and_stop(board):
    link = make_link(board.link_path)
    link.start()
    try:
        board.expect(lambda tid, p: tid == 0 and p == b"")
        assert bytes(board.raw[:8]) == TOPIC_REQUEST
        board.announce()
        tid, payload = board.expect(lambda tid, p: tid == 10)
        secs, nsecs = struct.unpack("<II", payload)
        assert secs > 0 and 0 <= nsecs < 10**9  # the link's clock
        board.expect(lambda tid, p: tid == ID_CONFIG_REQ)
        assert CONFIG_EJSM_1 in board.raw  # exact bytes: EJSM 1 on the request side's id
        assert not link.status().joint_states_enabled
        board.send(frame(ID_CONFIG_RESP, rstr("") + b"\x00"))
        assert link.wait_connected(10.0, joint_states=True)

        link.send_velocity(0.3, 0.1)
        _, payload = board.expect(lambda tid, p: tid == ID_CMD_VEL)
        assert twist_of(payload) == (0.3, 0.0, 0.0, 0.0, 0.0, 0.1)
        assert frame(ID_CMD_VEL, struct.pack("<6d", 0.3, 0, 0, 0, 0, 0.1)) in board.raw

        angles = [1.0, 2.0, 1.5, 2.5]
        board.send(frame(ID_JOINTS, joint_state(7, 1.25, angles)) + frame(ID_RANGE_FL, range_msg(3, 1.3, 0.42)))
        assert link.wait_for_stamp("joint_states", 1.25, 10.0)
        assert link.wait_for_stamp("/range/fl", 1.3, 10.0)
        assert not link.wait_for_stamp("joint_states", 1.3, 0.2)  # nothing stamped that late
        events = link.poll()
        assert [e.topic for e in events] == ["joint_states", "range/fl"]
        assert events[0].stamp_s == pytest.approx(1.25, abs=1e-9)
        assert list(events[0].msg.position) == angles
        assert events[0].msg.name[0] == "front_left_wheel_hinge"
        assert events[1].stamp_s == pytest.approx(1.3, abs=1e-9)
        assert events[1].msg.range == pytest.approx(0.42, abs=1e-7)
        assert link.poll() == []  # drained
        st = link.status()
        assert st.connected and st.commands_sent == 1 and st.md5_warnings == ()
        assert st.last_message_age_s is not None and st.last_message_age_s < 60

        link.send_velocity(0.25)
        board.expect(lambda tid, p: tid == ID_CMD_VEL)
    finally:
        link.stop()
    # The last cmd_vel is zero speed, followed by TX_STOP, and nothing after it.
    board.pump(0.2)
    sent = board.frames
    cmds = [twist_of(p) for tid, p in sent if tid == ID_CMD_VEL]
    assert cmds[-2][0] == 0.25 and cmds[-1] == (0.0,) * 6
    assert sent[-1] == (11, b"")
    assert sent[-2][0] == ID_CMD_VEL
    assert link.status().port_open is False


def test_garbage_and_bad_checksums_are_survived_and_counted(board):
    link = make_link(board.link_path)
    link.start()
    try:
        board.handshake()
        assert link.wait_connected(10.0, joint_states=True)
        good = frame(ID_RANGE_FL, range_msg(1, 2.0, 0.5))
        bad_sum = bytearray(frame(ID_RANGE_FL, range_msg(2, 2.1, 0.6)))
        bad_sum[-1] ^= 0x55
        bad_len = bytearray(frame(ID_RANGE_FL, range_msg(3, 2.2, 0.7)))
        bad_len[4] ^= 0x01
        noise = bytes(np.random.default_rng(4).integers(0, 256, 500, dtype=np.uint8))
        # Also: a torn header, a frame whose payload does not decode as a Range.
        torn = b"\xff\xfe\x30"
        undecodable = frame(ID_RANGE_FL, b"\x01\x02\x03")
        board.send(noise + bytes(bad_sum) + bytes(bad_len) + torn + undecodable + good)
        events = drain_until(link, "range/fl", 2.0, board)
        assert [(e.topic, round(e.stamp_s, 6)) for e in events] == [("range/fl", 2.0)]
        st = link.status()
        assert st.bad_checksums >= 1
        assert st.bad_frames >= 2
        assert st.garbage_bytes >= 500
        assert st.decode_failures == 1
        assert st.connected and st.io_errors == 0
        link.send_velocity(0.1)  # still fully working
        _, payload = board.expect(lambda tid, p: tid == ID_CMD_VEL)
        assert twist_of(payload)[0] == 0.1
    finally:
        link.stop()


def test_pty_closed_and_reopened(board, caplog):
    link = make_link(board.link_path)
    link.start()
    try:
        board.handshake()
        assert link.wait_connected(10.0, joint_states=True)
        caplog.set_level(logging.INFO, logger="onboard.core2_link")
        board.close()  # the pty disappears (EIO / no data for the link)
        wait(lambda: not link.status().port_open)
        st = link.status()
        assert st.io_errors >= 1 and not st.connected and "port closed by the other end" in st.last_error
        link.send_velocity(0.2)  # not connected: dropped, counted, no exception
        assert link.status().dropped_commands >= 1
        time.sleep(0.5)  # the link retries against a missing path meanwhile
        assert link.status().open_failures >= 1
        # The hang-up itself is said calmly; a port that stays away is a warning (the reopen's failure).
        closed = [r for r in caplog.records if "port closed by the other end" in r.getMessage()]
        assert closed and all(r.levelno == logging.INFO for r in closed)
        assert not any("readiness to read" in r.getMessage() for r in caplog.records)
        assert any(r.levelno == logging.WARNING and "cannot open" in r.getMessage() for r in caplog.records)
        board.new_pty()
        board.raw.clear()
        board.frames.clear()
        board.cursor = 0
        board.handshake()  # a fresh topic request, then EJSM 1 again
        assert link.wait_connected(10.0, joint_states=True)
        st = link.status()
        assert st.reopens >= 1 and st.reconnects >= 1 and st.config_calls >= 2
        link.send_velocity(0.15)
        _, payload = board.expect(lambda tid, p: tid == ID_CMD_VEL)
        assert twist_of(payload)[0] == 0.15
        board.send(frame(ID_JOINTS, joint_state(1, 9.0, [0.0] * 4)))
        assert any(e.topic == "joint_states" for e in drain_until(link, "joint_states", 9.0, board))
    finally:
        link.stop()


def test_silent_board_is_re_requested_and_recovers(board):
    link = make_link(board.link_path, silence_timeout_s=1.0)
    link.start()
    try:
        board.handshake()
        assert link.wait_connected(10.0, joint_states=True)
        t_quiet = time.monotonic()
        # The board stops talking: the link asks for the topics again.
        board.expect(lambda tid, p: tid == 0 and p == b"", timeout=10.0)
        assert time.monotonic() - t_quiet >= 0.9
        assert not link.status().connected
        board.announce()  # the board comes back (same ids)
        board.expect(lambda tid, p: tid == ID_CONFIG_REQ)  # EJSM 1 again: harmless
        board.send(frame(ID_CONFIG_RESP, rstr("") + b"\x00"))
        assert link.wait_connected(10.0, joint_states=True)
        board.send(frame(ID_JOINTS, joint_state(2, 3.0, [0.1] * 4)))
        assert [e.topic for e in drain_until(link, "joint_states", 3.0, board)] == ["joint_states"]
        st = link.status()
        assert st.reconnects == 1 and st.topic_requests >= 2 and st.reopens == 0
    finally:
        link.stop()


def test_config_retried_until_answered(board):
    link = make_link(board.link_path, service_timeout_s=0.3)
    link.start()
    try:
        board.handshake(answer_config=False)
        board.expect(lambda tid, p: tid == ID_CONFIG_REQ)  # first call: ignored by the board
        board.expect(lambda tid, p: tid == ID_CONFIG_REQ)  # the link calls again after the timeout
        assert link.status().connected and not link.status().joint_states_enabled
        board.send(frame(ID_CONFIG_RESP, rstr("") + b"\x00"))
        assert link.wait_connected(10.0, joint_states=True)
        assert link.status().config_calls == 2
    finally:
        link.stop()


def test_md5_mismatch_optional_warns_required_blocks(board):
    link = make_link(board.link_path)
    link.start()
    try:
        board.expect(lambda tid, p: tid == 0)
        entries = [e if e[2] != "/battery" else (0, ID_BATTERY, "/battery", e[3], "0" * 32) for e in ANNOUNCE]
        board.announce(entries)
        board.expect(lambda tid, p: tid == ID_CONFIG_REQ)
        board.send(frame(ID_CONFIG_RESP, rstr("") + b"\x00"))
        assert link.wait_connected(10.0, joint_states=True)  # a bad optional topic: warning only
        assert any("/battery" in w for w in link.status().md5_warnings)
    finally:
        link.stop()

    board.pump(0.2)  # the first link's final zero and TX_STOP
    assert board.frames[-1] == (11, b"")
    board.frames.clear()
    board.cursor = 0
    link = make_link(board.link_path, silence_timeout_s=30.0)
    link.start()
    try:
        board.expect(lambda tid, p: tid == 0)
        entries = [e if e[2] != "/cmd_vel" else (1, ID_CMD_VEL, "/cmd_vel", e[3], "f" * 32) for e in ANNOUNCE]
        board.announce(entries)
        wait(lambda: any("/cmd_vel" in w for w in link.status().md5_warnings), board=board)
        assert not link.wait_connected(0.3)  # we must not publish on a topic of unknown layout
        link.send_velocity(0.3)
        board.pump(0.4)
        assert not any(tid == ID_CMD_VEL for tid, _ in board.frames)
        wait(lambda: link.status().dropped_commands >= 1, board=board)  # held, then dropped
    finally:
        link.stop()


def test_missing_port_backs_off_then_connects(tmp_path):
    path = tmp_path / "late"
    link = make_link(path, reopen_backoff_s=(0.02, 0.1))
    link.start()
    try:
        wait(lambda: link.status().open_failures >= 3)
        assert not link.status().port_open
        board = FakeBoard(path)
        board.handshake()
        assert link.wait_connected(10.0, joint_states=True)
        assert link.status().reopens == 0  # the first successful open is not a re-open
    finally:
        link.stop()
        board.close()


def test_loop_url_opens(tmp_path):
    """pyserial URLs work: on loop:// our own topic request comes back (and is ignored)."""
    link = make_link("loop://")
    link.start()
    try:
        wait(lambda: link.status().frames >= 1)
        st = link.status()
        assert st.port_open and not st.connected and st.io_errors == 0
    finally:
        link.stop()


# --- every firmware's exact announcement (tests/firmware_facts.py) ------------------------------


@pytest.mark.parametrize("firmware", ["0.13.1", "June 2019", "all slashed (0.9.2)"])
def test_link_drives_on_every_firmwares_names(board, firmware):
    from tests.firmware_facts import FIRMWARES

    entries = FIRMWARES[firmware]
    ids = {(fid, name.lstrip("/")): tid for fid, tid, name, *_ in entries}
    link = make_link(board.link_path)
    link.start()
    try:
        board.expect(lambda tid, p: tid == 0 and p == b"")
        board.announce([e[:5] for e in entries])
        board.expect(lambda tid, p: tid == 10)
        if (3, "config") in ids:  # EJSM 1 goes to the config service's request id, whatever its spelling
            tid, payload = board.expect(lambda tid, p: tid == ids[(3, "config")])
            assert payload == rstr("EJSM") + rstr("1")
            board.send(frame(ids[(2, "config")], rstr("") + b"\x00"))
        else:  # no config service (June 2019): joint_states flow anyway, and that counts
            assert not link.wait_connected(0.3, joint_states=True)
            board.send(frame(ids[(0, "joint_states")], joint_state(1, 0.05, [0.0] * 4)))
        wait(lambda: link.wait_connected(0.01, joint_states=True), board=board)
        assert link.status().config_calls == (1 if (3, "config") in ids else 0)
        link.send_velocity(0.25)
        _tid, payload = board.expect(lambda tid, p: tid == ids[(1, "cmd_vel")])
        assert twist_of(payload)[0] == 0.25
        board.send(frame(ids[(0, "range/fl")], range_msg(2, 0.1, 0.42)))
        events = drain_until(link, "range/fl", 0.1, board)
        assert [(e.topic, e.msg.range) for e in events if e.topic == "range/fl"] == [("range/fl", pytest.approx(0.42))]
        assert not link.status().md5_warnings
    finally:
        link.stop()


def _raised_from(cause: BaseException, wrapper: BaseException) -> BaseException:
    try:
        raise cause
    except BaseException:  # noqa: BLE001
        try:
            raise wrapper
        except BaseException as exc:  # noqa: BLE001
            return exc


def test_hung_up_tells_the_other_end_closing_from_a_fault() -> None:
    import serial

    from onboard.serial_io import hung_up

    eio = OSError(errno.EIO, "Input/output error")
    assert hung_up(serial.SerialException("device reports readiness to read but returned no data"))
    assert hung_up(eio) and hung_up(_raised_from(eio, serial.SerialException(f"write failed: {eio}")))
    assert not hung_up(serial.SerialException("could not open port /dev/ttyS1"))
    assert not hung_up(OSError(errno.ENOENT, "No such file or directory"))
    assert not hung_up(_raised_from(OSError(errno.EBADF, "bad"), serial.SerialException("read failed")))
