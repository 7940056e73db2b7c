"""Benchmark: how much faster than real time the lockstep simulator runs.

``run_sim_bench`` builds a platoon of ``vehicles`` ROSbots behind real ptys
and drives every one with a deliberately thin host (topic request, time
answers, one cmd_vel per period when the period's closing ``pose`` arrives),
so the figure is the simulator's cost plus the bare serial traffic, not a
control stack's. The hosts run in a child process (``python -m
plant_sim.bench --serve PTY...``), as onboard stacks run apart from the
simulator; ``same_process=True`` serves them in the simulator's own loop
instead (a pessimistic figure: every host byte is parsed on the same core).
"""

from __future__ import annotations

import os
import selectors
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from pmpc.wire import ros_msgs as rm
from pmpc.wire.ros_names import resolve_name
from pmpc.wire.rosserial import TOPIC_PUBLISHER, TOPIC_SUBSCRIBER, TOPIC_TIME, FrameParser, encode_frame

from plant_sim.runner import SimOptions, Simulator

__all__ = ["run_sim_bench", "ThinHost"]

_TIME_REQUEST = encode_frame(TOPIC_TIME, rm.Time().serialize())
_POSE_LEN = len(rm.PoseStamped(header=rm.Header(frame_id="odom")).serialize())
_POSE_FRAME = _POSE_LEN + 8
_POSE_HEAD = encode_frame(0, bytes(_POSE_LEN))[:5]


@dataclass
class ThinHost:
    """A minimal rosserial host on one pty: enough to keep the lockstep clock going."""

    path: str
    speed_mps: float = 0.3
    period_ns: int = 100_000_000
    fd: int = -1
    parser: FrameParser = field(default_factory=FrameParser)
    ids: dict[str, int] = field(default_factory=dict)
    poses: int = 0
    _cmd_frame: bytes | None = field(default=None, init=False, repr=False)

    def open(self) -> None:
        self.fd = os.open(self.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        os.write(self.fd, encode_frame(TOPIC_PUBLISHER, b""))

    def _cmd(self) -> None:
        if "/cmd_vel" in self.ids:
            if self._cmd_frame is None:  # the same command every period: frame it once
                twist = rm.Twist(linear=rm.Vector3(x=self.speed_mps))
                self._cmd_frame = encode_frame(self.ids["/cmd_vel"], twist.serialize())
            os.write(self.fd, self._cmd_frame)

    def serve(self) -> None:
        """Read what is there and answer it.

        Frames are fully parsed until the pose topic is known; after that the
        host only looks at the tail of each read (the simulator writes a
        whole period at once and ends it with the pose frame) and searches
        for the board's time request, so its cost stays negligible.
        """
        try:
            data = os.read(self.fd, 65536)
        except BlockingIOError:
            return
        if "/pose" in self.ids and "/cmd_vel" in self.ids:
            self._serve_fast(data)
            return
        self.parser.feed(data)
        for f in self.parser.frames():
            if f.topic_id in (TOPIC_PUBLISHER, TOPIC_SUBSCRIBER):
                info = rm.TopicInfo.deserialize(f.payload)
                # By resolved name: the board may say "cmd_vel" (v0.13.1) or "/cmd_vel".
                self.ids[resolve_name(info.topic_name)] = info.topic_id
                self._cmd_frame = None
                if resolve_name(info.topic_name) == "/cmd_vel":
                    self._cmd()
            elif f.topic_id == TOPIC_TIME:
                self._answer_time()

    def _answer_time(self) -> None:
        os.write(self.fd, encode_frame(TOPIC_TIME, rm.Time(0, 0).serialize()))

    def _serve_fast(self, data: bytes) -> None:
        if _TIME_REQUEST in data:
            self._answer_time()
        tail = data[-_POSE_FRAME:]
        pose_head = _POSE_HEAD + self.ids["/pose"].to_bytes(2, "little")
        if len(tail) == _POSE_FRAME and tail.startswith(pose_head):
            self.poses += 1
            # Stamp nsecs: payload bytes 8..12 (after seq and secs).
            nsecs = int.from_bytes(tail[7 + 8:7 + 12], "little")
            if nsecs % self.period_ns == 0:
                self._cmd()

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


def serve_hosts(paths: list[str], max_s: float = 600.0) -> int:
    """Child-process side: serve a ThinHost per pty until they close or ``max_s`` passes."""
    hosts = [ThinHost(p) for p in paths]
    sel = selectors.DefaultSelector()
    for h in hosts:
        h.open()
        sel.register(h.fd, selectors.EVENT_READ, h)
    end = time.monotonic() + max_s
    try:
        while time.monotonic() < end:
            for key, _ in sel.select(0.5):
                try:
                    key.data.serve()
                except OSError:  # the simulator closed the pty: done
                    return 0
    finally:
        for h in hosts:
            h.close()
    return 0


def _wait_connected(sim: Simulator, child: subprocess.Popen[bytes], timeout_s: float = 30.0) -> None:
    end = time.monotonic() + timeout_s
    while not sim.clock.started and time.monotonic() < end:
        if child.poll() is not None:
            raise RuntimeError("benchmark host process exited early")
        sim.step_loop(max_wait=0.01)


def run_sim_bench(vehicles: int = 10, seconds: float = 10.0, robot_cfg: Any = None,
                  same_process: bool = False) -> dict[str, Any]:
    """Run ``seconds`` of simulated time with ``vehicles`` robots in lockstep; returns figures.

    Keys: ``vehicles``, ``sim_s``, ``wall_s``, ``ratio`` (simulated / wall
    time, timed from the moment every host is connected), ``stalls``,
    ``hosts`` ("child process" or "same process").
    """
    if same_process:
        return _run_same_process(vehicles, seconds, robot_cfg)
    sim = _bench_sim(vehicles, seconds, robot_cfg)
    paths = [path for path, _ in sim.paths.values()]
    child = subprocess.Popen([sys.executable, "-m", "plant_sim.bench", "--serve", *paths])
    try:
        _wait_connected(sim, child)
        t0 = time.perf_counter()
        while not sim.done:
            sim.step_loop(max_wait=0.05)
        wall = time.perf_counter() - t0
    finally:
        sim.close()
        try:
            child.wait(timeout=10)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
    return _figures(sim, vehicles, wall, "child process")


def _bench_sim(vehicles: int, seconds: float, robot_cfg: Any) -> Simulator:
    if robot_cfg is None:
        from hw_config import bundled, load_robot

        robot_cfg = load_robot(bundled("robots/rosbot2.yaml"))
    names = [f"r{i + 1}" for i in range(vehicles)]
    opt = SimOptions(duration_s=seconds, stall_timeout_s=None, joint_states_on=True)
    return Simulator(robot_cfg, names, [0.6] * (vehicles - 1), [0.3] * vehicles, seconds, options=opt)


def _figures(sim: Simulator, vehicles: int, wall: float, hosts: str) -> dict[str, Any]:
    sim_s = sim.world.time_s
    return {"vehicles": vehicles, "sim_s": sim_s, "wall_s": wall,
            "ratio": sim_s / wall if wall else float("inf"), "stalls": sim.clock.stalls, "hosts": hosts}


def _run_same_process(vehicles: int, seconds: float, robot_cfg: Any) -> dict[str, Any]:
    """Hosts served between simulator loop turns (one core does everything)."""
    sim = _bench_sim(vehicles, seconds, robot_cfg)
    hosts = [ThinHost(path) for path, _ in sim.paths.values()]
    try:
        for h in hosts:
            h.open()
        t0 = time.perf_counter()
        while not sim.done:
            sim.step_loop(max_wait=0.0)
            for h in hosts:
                h.serve()
        wall = time.perf_counter() - t0
    finally:
        for h in hosts:
            h.close()
        sim.close()
    return _figures(sim, vehicles, wall, "same process")


def main(argv: list[str]) -> int:
    """``--serve PTY...`` (the host child) or a benchmark run: ``[vehicles [seconds]]``."""
    if argv[:1] == ["--serve"]:
        return serve_hosts(argv[1:])
    vehicles = int(argv[0]) if argv else 10
    seconds = float(argv[1]) if len(argv) > 1 else 10.0
    for same in (False, True):
        res = run_sim_bench(vehicles, seconds, same_process=same)
        print(f"{res['vehicles']} robots, hosts in {res['hosts']}: {res['sim_s']:.1f} s simulated in "
              f"{res['wall_s']:.2f} s = {res['ratio']:.1f}x real time")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv[1:]))
