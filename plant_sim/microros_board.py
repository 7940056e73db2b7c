"""An emulated CORE2 running the micro-ROS firmware: the board is the XRCE *client*.

Selected by the robot file's ``firmware: "micro-ros-0.x"``. What it does
follows husarion/rosbot_ros2_firmware (:mod:`pmpc.wire.microros_firmware`
has the facts and their sources):

- boot: ping the agent (GET_INFO) every 200 ms; after 30 unanswered pings
  the board resets itself and starts again;
- an answer: create the session, then every entity of ``microros_init`` in
  its order, as rmw_microxrcedds does it (participant; per endpoint a topic,
  a publisher or subscriber and a datawriter or datareader, binary
  representations, ``UXR_REPLACE | UXR_REUSE``, on the reliable stream, each
  waiting up to 100 ms for its STATUS), a READ_DATA per datareader (on the
  best-effort or reliable input stream after its QoS), then a time sync;
  any creation timeout: deinit, 2 s, reset;
- running: every 10 ms tick the firmware's loop (PID, watchdog of 1 s after
  the last ``_motors_cmd``), ``_motors_response`` every 50 ms, the four
  ranges every 200 ms, the battery every 400 ms, all best effort except the
  battery; every 2 s a ping of up to 5 attempts of 200 ms, and a reset when
  none is answered.

Session timers run on the wall clock (``poll``), as the board's do; the
firmware loop and its messages run on the simulator's ticks, stamped with
simulated time like every emulated board. The odd ones the stack does not
use (IMU, buttons, servo and LED subscriptions) are created but stay quiet.
"""

from __future__ import annotations

import math
import os
import time
from typing import Any, Callable

from pmpc.wire import microros_firmware as mf
from pmpc.wire import ros2_msgs as r2
from pmpc.wire import xrce_messages as xm
from pmpc.wire import xrce_session as xs

from plant_sim.board import BoardHooks
from plant_sim.firmware import Firmware

__all__ = ["MicroRosBoard"]

_CREATE_TIMEOUT_S = 0.1
_SYNC_TIMEOUT_S = 1.0
_FAIL_WAIT_S = 2.0
_BOOT_PING_S = 0.2
_RANGE_FRAME = dict(zip(mf.RANGE_NAMES, mf.RANGE_FRAMES))


def _bins(ep: mf.Endpoint, topic: xm.ObjectId) -> tuple[bytes, bytes, bytes]:
    """Binary representations of an endpoint's topic, publisher/subscriber and datawriter/reader."""
    flags = xm.QOS_KEEP_LAST | (xm.QOS_RELIABLE if ep.reliable else 0)
    return (xm.TopicBin(mf.dds_topic(ep.ros_name), ep.type_name).encode(), xm.PubSubBin().encode(),
            xm.EndpointBin(topic, flags, ep.depth, writer=ep.kind == "pub").encode())


class _Plan:
    """The entities rmw_microxrcedds creates for the firmware, in order, with their object ids."""

    def __init__(self) -> None:
        self.steps: list[tuple[xs.Entity, bytes]] = []
        self.writers: dict[str, tuple[xm.ObjectId, bool]] = {}   # ROS name -> datawriter, reliable
        self.readers: dict[xm.ObjectId, mf.Endpoint] = {}
        part = xm.ObjectId(0, xm.Kind.PARTICIPANT)
        self.steps.append((xs.Entity(part, None, mf.NODE_NAME), xm.ParticipantBin(mf.NODE_NAME).encode()))
        n = {"topic": 0, "pub": 0, "sub": 0}
        for ep in mf.ENDPOINTS:
            topic = xm.ObjectId(n["topic"], xm.Kind.TOPIC)
            n["topic"] += 1
            i = n[ep.kind]
            n[ep.kind] += 1
            pubsub = xm.ObjectId(i, xm.Kind.PUBLISHER if ep.kind == "pub" else xm.Kind.SUBSCRIBER)
            endpoint = xm.ObjectId(i, xm.Kind.DATAWRITER if ep.kind == "pub" else xm.Kind.DATAREADER)
            t_bin, ps_bin, e_bin = _bins(ep, topic)
            self.steps += [(xs.Entity(topic, part), t_bin), (xs.Entity(pubsub, part), ps_bin),
                           (xs.Entity(endpoint, pubsub), e_bin)]
            if ep.kind == "pub":
                self.writers[ep.ros_name] = (endpoint, ep.reliable)
            else:
                self.readers[endpoint] = ep


_PLAN = _Plan()


class MicroRosBoard(BoardHooks):
    """Firmware + XRCE client for one robot; the same simulator-facing API as :class:`plant_sim.board.Board`."""

    def __init__(self, name: str, firmware: Firmware, send: Callable[[bytes], None],
                 accept_commands: bool = True, wall: Callable[[], float] | None = None):
        BoardHooks.__init__(self, name, firmware, send, accept_commands)
        self.resets = 0
        self._wall = wall or time.monotonic
        self._r = float(firmware.cfg.wheel_diameter_m) / 2.0
        self._track = float(firmware.cfg.track_width_m)
        self._last_angles: tuple[float, float] | None = None
        self._wheel_speeds = (0.0, 0.0)
        self._boot(self._wall())

    # -- the session's state machine (wall clock) ----------------------------------------
    def _boot(self, now: float) -> None:
        self.client = xs.XrceClient(os.urandom(4))
        self.state = "boot"
        self._pings = 0
        self._next_at = now
        self._step = 0
        self._waiting_rid: int | None = None

    @property
    def connected(self) -> bool:
        return self.state == "connected"

    def reset(self) -> None:
        """A reboot from outside (fault injection): what the firmware does when its agent is gone."""
        self._reset("board reset")

    def _reset(self, why: str) -> None:
        was = self.connected
        self.resets += 1
        self.firmware.cmd_vel(self.t_ms, 0.0, 0.0)   # NVIC_SystemReset: the drive starts at rest
        self.on_event("reset", why)
        self._boot(self._wall())
        if was:
            self.on_connection(False)

    def poll(self, wall_now: float) -> None:
        """Session timers: boot pings, creation timeouts, the connected state's pings."""
        if wall_now < self._next_at:
            return
        if self.state == "boot":
            if self._pings >= mf.BOOT_PINGS:
                self._reset("no agent answered 30 pings")
                return
            self._pings += 1
            self._next_at = wall_now + _BOOT_PING_S
            self.send(self.client.ping())
        elif self.state in ("init", "sync"):
            self.state, self._next_at = "failed", wall_now + _FAIL_WAIT_S
            self.on_event("init_failed", f"no reply to entity step {self._step}")
        elif self.state == "failed":
            self._reset("entity creation failed")
        elif self.state == "connected":
            self._connected_ping(wall_now)
        out = self.client.tick(wall_now)
        if out:
            self.send(out)

    def _connected_ping(self, now: float) -> None:
        if self._pings >= mf.PING_ATTEMPTS:
            self.state, self._next_at = "failed", now + _FAIL_WAIT_S
            self.on_event("agent_lost", f"{mf.PING_ATTEMPTS} pings unanswered")
            self.on_connection(False)
            return
        self._pings += 1
        self._next_at = now + mf.PING_TIMEOUT_MS / 1000.0
        self.send(self.client.ping())

    def receive(self, data: bytes) -> None:
        now = self._wall()
        out = self.client.receive(data, now)
        if out:
            self.send(out)
        for ev in self.client.events():
            self._on_event(ev, now)

    def _on_event(self, ev: Any, now: float) -> None:
        if isinstance(ev, xs.Pong):
            if self.state == "boot":
                self.state = "init"
                self._next_at = now + _CREATE_TIMEOUT_S
                self.send(self.client.create_session())
            elif self.state == "connected":
                self._pings = 0
                self._next_at = now + mf.PING_PERIOD_MS / 1000.0
        elif isinstance(ev, xs.SessionStatus) and self.state == "init" and self._step == 0:
            if ev.status == xm.STATUS_OK:
                self._create_next(now)
        elif isinstance(ev, xs.CreateStatus) and ev.request_id == self._waiting_rid:
            self._create_next(now)
        elif isinstance(ev, xs.TimeReply) and self.state == "sync":
            self._up(now)
        elif isinstance(ev, xs.DataReceived):
            self._data(ev)

    def _create_next(self, now: float) -> None:
        if self._step < len(_PLAN.steps):
            entity, rep = _PLAN.steps[self._step]
            self._step += 1
            self._waiting_rid, data = self.client.create(entity, rep, now=now)
            self._next_at = now + _CREATE_TIMEOUT_S
            self.send(data)
            return
        self._waiting_rid = None
        out = b"".join(self.client.read_data(rid, xm.STREAM_RELIABLE if ep.reliable else xm.STREAM_BEST_EFFORT, now)
                       for rid, ep in _PLAN.readers.items())
        self.state, self._next_at = "sync", now + _SYNC_TIMEOUT_S
        self.send(out + self.client.request_time(now))

    def _up(self, now: float) -> None:
        self.state, self._pings = "connected", 0
        self._next_at = now + mf.PING_PERIOD_MS / 1000.0
        self.on_connection(True)
        self.on_event("connected", f"session {self.client.client_key.hex()}")
        if self.may_publish_on_sync():
            self.publish_now()

    def host_closed(self) -> None:
        """The host closed the port: the board does not know; its pings go unanswered."""

    # -- commands -----------------------------------------------------------------------
    def _data(self, ev: xs.DataReceived) -> None:
        ep = _PLAN.readers.get(ev.reader)
        if ep is None or ep.ros_name != mf.MOTORS_CMD:
            return
        try:
            msg = r2.decode(r2.Float32MultiArray, ev.data)
        except ValueError as exc:
            self.on_event("decode_failed", f"{mf.MOTORS_CMD}: {exc}")
            return
        if len(msg.data) != 4:
            return
        speeds = (0.0,) * 4 if any(math.isnan(v) for v in msg.data) else msg.data
        w = dict(zip(mf.WHEEL_ORDER, speeds))
        left, right = (w["rl"] + w["fl"]) / 2.0, (w["rr"] + w["fr"]) / 2.0
        lin, ang = self._r * (left + right) / 2.0, self._r * (right - left) / self._track
        if self.accept_commands:
            self.firmware.cmd_vel(self.t_ms, lin, ang)
        self.on_command(lin, ang)

    # -- the firmware loop (simulated time) ------------------------------------------
    def tick(self, t_ms: int) -> list[tuple[str, Any]]:
        self.t_ms = t_ms
        self._measure_speeds()
        due = self.firmware.tick(t_ms)
        if due and self.message_hook is not None:
            due = self.message_hook(t_ms, due)
        if due and self.connected:
            self._publish(due, t_ms)
        return due

    def publish_now(self) -> None:
        due = self.firmware.snapshot(self.t_ms)
        if due and self.message_hook is not None:
            due = self.message_hook(self.t_ms, due)
        if due and self.connected:
            self._publish(due, self.t_ms)

    def _measure_speeds(self) -> None:
        d = self.firmware.robot.drive
        angles = (d.left.angle_measured, d.right.angle_measured)
        if self._last_angles is not None:
            dt = self.firmware.tick_ms / 1000.0
            self._wheel_speeds = ((angles[0] - self._last_angles[0]) / dt, (angles[1] - self._last_angles[1]) / dt)
        self._last_angles = angles

    def _publish(self, due: list[tuple[str, Any]], t_ms: int) -> None:
        """Ranges and battery first, ``_motors_response`` last (it closes a lockstep period)."""
        stamp = r2.Time.from_ms(t_ms)
        out, joints = [], False
        for key, msg in due:
            if key.startswith("range/"):
                out.append(self._write(f"/{key}", self._range(stamp, key[6:], msg.range)))
            elif key == "battery":
                out.append(self._write("/battery", r2.BatteryState(
                    r2.Header(stamp, "battery"), voltage=msg.voltage,
                    power_supply_technology=r2.BatteryState.POWER_SUPPLY_TECHNOLOGY_LION, present=True)))
            elif key == "joint_states":
                joints = True
        if joints:   # written last: its sequence number must follow the others' (best effort drops older ones)
            out.append(self._write(mf.MOTORS_RESPONSE, self._joint_state(stamp)))
        if out:
            self.send(b"".join(out))

    def _write(self, ros_name: str, msg: Any) -> bytes:
        writer, reliable = _PLAN.writers[ros_name]
        return self.client.write(writer, r2.encode(msg), reliable, self._wall())

    @staticmethod
    def _range(stamp: r2.Time, key: str, value: float) -> r2.Range:
        if not mf.RANGE_MIN_M <= value <= mf.RANGE_MAX_M:
            value = math.nan   # ranges.cpp: outside min..max is NaN (no -1, no 8.19 m)
        return r2.Range(r2.Header(stamp, _RANGE_FRAME[key]), r2.Range.INFRARED, mf.RANGE_FOV_RAD,
                        mf.RANGE_MIN_M, mf.RANGE_MAX_M, value)

    def _joint_state(self, stamp: r2.Time) -> r2.JointState:
        d = self.firmware.robot.drive
        left, right = d.left.angle_measured, d.right.angle_measured
        vl, vr = self._wheel_speeds
        by_wheel = {"rr": (right, vr), "rl": (left, vl), "fr": (right, vr), "fl": (left, vl)}
        pos = tuple(by_wheel[k][0] for k in mf.WHEEL_ORDER)
        vel = tuple(by_wheel[k][1] for k in mf.WHEEL_ORDER)
        return r2.JointState(r2.Header(stamp, "wheels_state"), mf.WHEEL_JOINTS, pos, vel, (0.0,) * 4)
