"""Acceptance: one emulated CORE2 board driven through a real pty by a minimal host.

The host here is written from the rosserial spec (frame layout, TopicInfo,
ROS1 serialisation) with ``struct`` by hand. It deliberately does not use
pmpc.wire, so a bug shared by the codec and the board cannot hide.
Rates and speeds are measured in simulated time (lockstep).
"""

from __future__ import annotations

import os
import select
import struct
import threading
import time

import numpy as np
import pytest

import hw_config
from plant_sim.runner import SimOptions, Simulator

WHEEL_R = 0.085 / 2
# md5sums of the ROS message definitions (ROS1 msg md5s as published by ROS).
MD5 = {
    "geometry_msgs/Twist": "9f195f881246fdfa2798d1d3eebca84a",
    "geometry_msgs/PoseStamped": "d3812c3cbc69362b77dc0b19b345f8f5",
    "sensor_msgs/JointState": "3066dcd76a6cfaef579bd0f34173e9fd",
    "sensor_msgs/Range": "c005c34273dc426c67a020a87bc24148",
    "rosbot_ekf/Imu": "3d83bdcabfe2927ed38c36f102a9f646",
    "std_msgs/UInt8": "7c8164229e7d2c17eb95e9231617fdee",
}
BATTERY_MD5S = {"476f837fa6771f6e16e3bf4ef96f8770", "4ddae7f048e32fda22cac764685e3974"}
# Names as firmware v0.13.1 announces them: relative, no leading slash.
PUBLISHED = {
    "velocity": "geometry_msgs/Twist", "pose": "geometry_msgs/PoseStamped",
    "joint_states": "sensor_msgs/JointState", "range/fl": "sensor_msgs/Range",
    "range/fr": "sensor_msgs/Range", "range/rl": "sensor_msgs/Range",
    "range/rr": "sensor_msgs/Range", "battery": "sensor_msgs/BatteryState",
    "mpu9250": "rosbot_ekf/Imu", "buttons": "std_msgs/UInt8",   # announced, never sent by the emulation
}


# -- the spec, by hand ---------------------------------------------------------
def frame(topic_id: int, payload: bytes = b"") -> bytes:
    n = len(payload)
    head = b"\xff\xfe" + struct.pack("<H", n) + bytes([255 - ((n & 0xFF) + (n >> 8)) % 256])
    tid = struct.pack("<H", topic_id)
    return head + tid + payload + bytes([255 - (sum(tid) + sum(payload)) % 256])


def ros_str(s: str) -> bytes:
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def read_str(p: bytes, off: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", p, off)
    return p[off + 4:off + 4 + n].decode(), off + 4 + n


def twist(vx: float, wz: float = 0.0) -> bytes:
    return struct.pack("<6d", vx, 0, 0, 0, 0, wz)


def topic_info(p: bytes) -> tuple[int, str, str, str]:
    (tid,) = struct.unpack_from("<H", p, 0)
    name, off = read_str(p, 2)
    mtype, off = read_str(p, off)
    md5, off = read_str(p, off)
    return tid, name, mtype, md5


def header_stamp(p: bytes) -> tuple[float, int]:
    """Header (seq, secs, nsecs, frame_id) -> (stamp in s, offset after the header)."""
    _seq, secs, nsecs = struct.unpack_from("<3I", p, 0)
    _fid, off = read_str(p, 12)
    return secs + nsecs * 1e-9, off


def joint_positions(p: bytes) -> tuple[float, list[str], list[float]]:
    t, off = header_stamp(p)
    (n,) = struct.unpack_from("<I", p, off)
    off += 4
    names = []
    for _ in range(n):
        s, off = read_str(p, off)
        names.append(s)
    (m,) = struct.unpack_from("<I", p, off)
    return t, names, list(struct.unpack_from(f"<{m}d", p, off + 4))


class RawHost:
    """Reads frames off the pty by the spec; answers time requests itself."""

    def __init__(self, path: str):
        self.path = path
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        self.buf = b""
        self.raw_log = b""
        self.infos: dict[tuple[int, str], tuple[int, str, str]] = {}
        self.ids: dict[int, str] = {}
        self.log: list[tuple[str, bytes]] = []
        self.time_requests = 0

    def send(self, data: bytes) -> None:
        os.write(self.fd, data)

    def close(self) -> None:
        os.close(self.fd)

    def _frames(self):
        while True:
            i = self.buf.find(b"\xff\xfe")
            if i < 0 or len(self.buf) < i + 7:
                self.buf = self.buf[i:] if i >= 0 else b""
                return
            self.buf = self.buf[i:]
            n = struct.unpack_from("<H", self.buf, 2)[0]
            if self.buf[4] != 255 - ((n & 0xFF) + (n >> 8)) % 256:
                self.buf = self.buf[1:]
                continue
            if len(self.buf) < 8 + n:
                return
            body = self.buf[5:7 + n]
            if self.buf[7 + n] != 255 - sum(body) % 256:
                self.buf = self.buf[1:]
                continue
            tid = struct.unpack_from("<H", self.buf, 5)[0]
            payload = self.buf[7:7 + n]
            self.buf = self.buf[8 + n:]
            yield tid, payload

    def pump(self, until, wall_timeout: float = 20.0) -> None:
        """Read and dispatch frames until ``until()`` is true."""
        end = time.monotonic() + wall_timeout
        while not until():
            left = end - time.monotonic()
            assert left > 0, "host timed out waiting for the board"
            r, _, _ = select.select([self.fd], [], [], min(left, 0.2))
            if not r:
                continue
            data = os.read(self.fd, 65536)
            self.raw_log += data
            self.buf += data
            for tid, payload in self._frames():
                self._dispatch(tid, payload)

    def _dispatch(self, tid: int, payload: bytes) -> None:
        if tid in (0, 1, 2, 3):
            t_id, name, mtype, md5 = topic_info(payload)
            self.infos[(tid, name)] = (t_id, mtype, md5)
            if tid in (0, 2):
                self.ids[t_id] = name
        elif tid == 10:
            self.time_requests += 1
            self.send(frame(10, struct.pack("<2I", 1000, 0)))
        elif tid in self.ids:
            self.log.append((self.ids[tid], payload))

    def stamped(self, topic: str) -> list[tuple[float, bytes]]:
        return [(header_stamp(p)[0], p) for name, p in self.log if name == topic]


class Stepper:
    """Lockstep driver: send a cmd_vel, wait for the pose that closes the period."""

    def __init__(self, host: RawHost):
        self.host = host
        self.boundary = -1.0
        self.last_cmd_at = -1.0  # the boundary a cmd_vel was sent at (it applies from there)

    def last_boundary(self) -> float:
        poses = [t for t, _ in self.host.stamped("pose") if round(t * 1000) % 100 == 0]
        return max(poses) if poses else -1.0

    def step(self, vx: float | None) -> float:
        cmd_id = self.host.infos[(1, "cmd_vel")][0]
        start = self.last_boundary()
        if vx is not None:
            self.host.send(frame(cmd_id, twist(vx)))
            self.last_cmd_at = start
        self.host.pump(lambda: self.last_boundary() > start + 1e-9)
        self.boundary = self.last_boundary()
        return self.boundary


def handshake(host: RawHost) -> None:
    host.send(b"\xff\xfe\x00\x00\xff\x00\x00\xff")  # topic request: empty frame on id 0
    host.pump(lambda: (1, "cmd_vel") in host.infos and len(host.infos) >= 14)


@pytest.fixture()
def sim_single(tmp_path):
    robot = hw_config.load_robot(hw_config.bundled("robots/rosbot2.yaml"))
    opt = SimOptions(links_dir=tmp_path, stall_timeout_s=0.2, duration_s=600.0)
    sim = Simulator(robot, ["r1"], [], [0.0], 600.0, options=opt)
    th = threading.Thread(target=sim.run, daemon=True)
    th.start()
    yield sim, tmp_path / "r1"
    sim.stop()
    th.join(10)
    sim.close()


def _speed(samples: list[tuple[float, list[float]]], t0: float, t1: float) -> np.ndarray:
    """Least-squares wheel surface speed per wheel over stamps in [t0, t1]."""
    pts = [(t, pos) for t, pos in samples if t0 - 1e-9 <= t <= t1 + 1e-9]
    assert len(pts) >= 3, f"too few joint_states in [{t0}, {t1}]"
    ts = np.array([t for t, _ in pts])
    pos = np.array([p for _, p in pts]) * WHEEL_R
    return np.array([np.polyfit(ts, pos[:, k], 1)[0] for k in range(pos.shape[1])])


def test_handshake_rates_speed_watchdog_garbage_reopen(sim_single):
    sim, link = sim_single
    assert link.is_symlink()
    host = RawHost(str(link))
    handshake(host)
    # The board's first answer to the topic request is its time request (empty Time on id 10).
    assert host.raw_log.startswith(b"\xff\xfe\x08\x00\xf7\x0a\x00" + bytes(8) + b"\xf5")
    pubs = {name: (mtype, md5) for (kind, name), (_i, mtype, md5) in host.infos.items() if kind == 0}
    assert set(pubs) == set(PUBLISHED)
    for name, mtype in PUBLISHED.items():
        assert pubs[name][0] == mtype
        if mtype == "sensor_msgs/BatteryState":
            assert pubs[name][1] in BATTERY_MD5S
        else:
            assert pubs[name][1] == MD5[mtype], name
    assert host.infos[(1, "cmd_vel")][1:] == ("geometry_msgs/Twist", MD5["geometry_msgs/Twist"])
    assert host.infos[(2, "config")][1] == "rosbot_ekf/Configuration"
    assert host.infos[(3, "config")][1] == "rosbot_ekf/Configuration"

    st = Stepper(host)
    for _ in range(10):  # 1 s at rest: joint_states stays off until EJSM 1
        st.step(0.0)
    assert not host.stamped("joint_states")
    req_id, resp_id = host.infos[(3, "config")][0], host.infos[(2, "config")][0]
    host.send(frame(req_id, ros_str("EJSM") + ros_str("1")))
    host.pump(lambda: any(n == "config" for n, _ in host.log))
    resp = next(p for n, p in host.log if n == "config")
    _data, off = read_str(resp, 0)
    assert resp[off] == 0  # SUCCESS
    assert host.ids[resp_id] == "config"

    t_start = st.step(0.3)
    for _ in range(40):
        st.step(0.3)
    t_end = st.boundary
    assert t_end == pytest.approx(t_start + 4.0)

    # Rates over 3 s of simulated time, within 10 %.
    w0, w1 = t_start + 1.0, t_start + 4.0
    def count(topic):
        return sum(1 for t, _ in host.stamped(topic) if w0 < t <= w1 + 1e-9)
    for topic, hz in (("pose", 20), ("joint_states", 20), ("range/fl", 10), ("range/fr", 10),
                      ("range/rl", 10), ("range/rr", 10), ("battery", 2.5)):
        assert count(topic) == pytest.approx(hz * 3.0, rel=0.10), topic
    # velocity (Twist) carries no stamp: count the frames between the poses stamped w0 and w1.
    names = [n for n, _ in host.log]
    stamps = [header_stamp(p)[0] if n == "pose" else None for n, p in host.log]
    i0 = next(i for i, s in enumerate(stamps) if s is not None and abs(s - w0) < 1e-6)
    i1 = next(i for i, s in enumerate(stamps) if s is not None and abs(s - w1) < 1e-6)
    assert names[i0 + 1:i1 + 1].count("velocity") == pytest.approx(20 * 3.0, rel=0.10)

    joints = [(t, joint_positions(p)[2]) for t, p in host.stamped("joint_states")]
    _t, jnames, _ = joint_positions(host.stamped("joint_states")[0][1])
    assert jnames == ["front_left_wheel_hinge", "front_right_wheel_hinge",
                      "rear_left_wheel_hinge", "rear_right_wheel_hinge"]
    speeds = _speed(joints, t_start + 1.0, t_end)
    assert speeds == pytest.approx([0.3] * 4, rel=0.05)

    # Garbage on the line (noise, a frame with a bad checksum, a torn header) is ignored.
    bad = bytearray(frame(host.infos[(1, "cmd_vel")][0], twist(5.0)))
    bad[-1] ^= 0xFF
    host.send(bytes(np.random.default_rng(1).integers(0, 256, 300, dtype=np.uint8)) + bytes(bad) + b"\xff\xfe\x05")
    for _ in range(10):
        st.step(0.3)
    assert _speed([(t, p) for t, p in
                   [(t, joint_positions(p)[2]) for t, p in host.stamped("joint_states")]],
                  st.boundary - 0.8, st.boundary) == pytest.approx([0.3] * 4, rel=0.05)

    # Watchdog: stop commanding; the clock runs on by stalls; motors stop 1 s after the last cmd.
    t_cmd = st.last_cmd_at  # the last cmd_vel was applied from this boundary on
    while st.boundary < t_cmd + 2.5:
        st.step(None)
    joints = [(t, joint_positions(p)[2]) for t, p in host.stamped("joint_states")]
    assert _speed(joints, t_cmd + 0.3, t_cmd + 0.95) == pytest.approx([0.3] * 4, rel=0.05)
    assert np.all(np.abs(_speed(joints, t_cmd + 1.45, t_cmd + 2.5)) < 0.005)
    # The slow-down starts between 1.0 and 1.1 s after the last command.
    slow = [t for (t, a), (t2, b) in zip(joints, joints[1:])
            if t >= t_cmd and (b[0] - a[0]) * WHEEL_R / (t2 - t) < 0.27]
    assert t_cmd + 1.0 <= slow[0] <= t_cmd + 1.1
    assert sim.firmwares[0].watchdog_trips == 1

    # Close and reopen the port: the board answers a new handshake, time goes on.
    host.close()
    time.sleep(0.1)
    host2 = RawHost(str(link))
    handshake(host2)
    st2 = Stepper(host2)
    t_again = st2.step(0.2)
    assert t_again > t_cmd + 2.5
    st2.step(0.2)
    assert len(host2.stamped("pose")) >= 2
    host2.close()


def test_joint_states_flag_and_config_errors(tmp_path):
    robot = hw_config.load_robot(hw_config.bundled("robots/rosbot2.yaml"))
    opt = SimOptions(links_dir=tmp_path, stall_timeout_s=0.2, duration_s=60.0, joint_states_on=True)
    sim = Simulator(robot, ["r1"], [], [0.0], 60.0, options=opt)
    th = threading.Thread(target=sim.run, daemon=True)
    th.start()
    try:
        host = RawHost(str(tmp_path / "r1"))
        handshake(host)
        st = Stepper(host)
        st.step(0.0)
        st.step(0.0)
        assert host.stamped("joint_states")  # on without EJSM
        req_id = host.infos[(3, "config")][0]
        host.send(frame(req_id, ros_str("NOPE") + ros_str("1")))
        host.send(frame(req_id, ros_str("EJSM") + ros_str("x")))
        host.pump(lambda: sum(1 for n, _ in host.log if n == "config") >= 2)
        results = [p[read_str(p, 0)[1]] for n, p in host.log if n == "config"]
        assert results == [2, 1]  # COMMAND_NOT_FOUND, FAILURE
        host.close()
    finally:
        sim.stop()
        th.join(10)
        sim.close()
