"""The robot's link to a CORE2 running the micro-ROS firmware: the XRCE agent, one I/O thread.

The same caller API as :class:`onboard.core2_link.Core2Link` (``start``,
``send_velocity``, ``poll``, ``wait_for_stamp``, ``wait_connected``,
``status``, ``stop``), so the supervisor, fusion, fallback and PMPC client
do not know which firmware the board runs. What differs:

- The board is the XRCE client: it pings, creates its session and its
  entities; the link's :class:`pmpc.wire.xrce_session.XrceAgent` accepts them.
  After a board reset (it resets itself when pings go unanswered) the board
  creates a fresh session and the agent forgets the old entities: nothing to
  do here but keep answering.
- Speeds go to ``/_motors_cmd`` as four wheel speeds in rad/s in the
  firmware's order (RR, RL, FR, FL), from the Twist the caller asks for
  (left/right wheel = (v -/+ w * track / 2) / r). The firmware ramps them
  (RosbotDrive, as 0.13) and stops after 1 s without a command; commands
  older than ``command_hold_s`` are dropped, as Core2Link does.
- ``/_motors_response`` becomes the ``joint_states`` event (wheel angles,
  the fusion's input, and the topic that closes a lockstep period:
  :attr:`period_topic`); its first one also yields a ``velocity`` event
  (mean wheel speed times the radius) that seeds the fusion's speed;
  ``/range/*`` become ``range/*`` events (NaN outside the declared range,
  which the fusion rejects); ``/battery`` becomes ``battery``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any, Callable

from pmpc.wire import microros_firmware as mf
from pmpc.wire import ros2_msgs as r2
from pmpc.wire import ros_msgs as rm
from pmpc.wire import xrce_session as xs

from onboard.core2_link import LinkStatus
from onboard.link_queues import Command, CommandQueue, SensorEvent, SensorQueue
from onboard.serial_io import PORT_ERRORS, SerialPort

__all__ = ["XrceLink", "wheel_speeds"]

_log = logging.getLogger(__name__)
_DECODE = {r2.TYPE_NAMES[c]: c for c in (r2.JointState, r2.Range, r2.BatteryState)}
_CMD_TOPIC = mf.dds_topic(mf.MOTORS_CMD)


def wheel_speeds(linear_x: float, angular_z: float, wheel_radius_m: float, track_m: float) -> tuple[float, ...]:
    """The four wheel speeds (rad/s, firmware order RR, RL, FR, FL) of a body twist."""
    left = (linear_x - angular_z * track_m / 2.0) / wheel_radius_m
    right = (linear_x + angular_z * track_m / 2.0) / wheel_radius_m
    side = {"rr": right, "fr": right, "rl": left, "fl": left}
    return tuple(side[k] for k in mf.WHEEL_ORDER)


class XrceLink:
    """Agent side of the CORE2 micro-ROS link; see the module docstring."""

    period_topic = "joint_states"

    def __init__(self, port: str, baud: int = mf.BAUD, *, wheel_radius_m: float = 0.0425,
                 track_m: float = 0.215, clock: Callable[[], float] = time.monotonic,
                 reopen_backoff_s: tuple[float, float] = (0.1, 2.0), command_hold_s: float = 0.25,
                 read_timeout_s: float = 0.02, write_timeout_s: float = 0.5, stop_grace_s: float = 0.5,
                 **_unused: Any) -> None:
        self.port, self.baud = port, int(baud)
        self.clock = clock
        self._r, self._track = float(wheel_radius_m), float(track_m)
        self._backoff = reopen_backoff_s
        self._command_hold_s = command_hold_s
        self._timeouts = (read_timeout_s, write_timeout_s)
        self._stop_grace_s = stop_grace_s
        self._cond = threading.Condition()
        self._queue = SensorQueue(self._cond)
        self._commands = CommandQueue()
        self._stop_req = threading.Event()
        self._thread: threading.Thread | None = None
        self._port: SerialPort | None = None
        self._connected = False
        self._port_open = False
        self._seeded = False
        self._n = {"sessions": 0, "reopens": 0, "open_failures": 0, "io_errors": 0, "frames": 0,
                   "decode_failures": 0, "commands_sent": 0, "dropped_commands": 0, "events_dropped": 0}
        self._last_error = ""
        self._last_rx: float | None = None
        self._agent: xs.XrceAgent | None = None

    # -- caller API -------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("XrceLink.start() called twice")
        self._thread = threading.Thread(target=self._run, name=f"xrce-link {self.port}", daemon=True)
        self._thread.start()

    def send_velocity(self, linear_x: float, angular_z: float = 0.0) -> None:
        lin, ang = float(linear_x), float(angular_z)
        with self._cond:
            if not (self._port_open and math.isfinite(lin) and math.isfinite(ang)) or self._stop_req.is_set():
                self._n["dropped_commands"] += 1
                return
            self._n["dropped_commands"] += self._commands.append(Command(self.clock(), lin, ang))
            port = self._port
        if port is not None:
            port.wake()

    def poll(self) -> list[SensorEvent]:
        return self._queue.poll()

    def wait_for_stamp(self, topic: str, stamp_s: float, timeout_s: float) -> bool:
        return self._queue.wait_for_stamp(topic.lstrip("/"), stamp_s, timeout_s)

    def wait_connected(self, timeout_s: float, joint_states: bool = False) -> bool:  # noqa: ARG002
        with self._cond:
            return self._cond.wait_for(lambda: self._connected, timeout_s)

    def stop(self, final_speed_zero: bool = True, timeout_s: float = 3.0) -> None:
        with self._cond:
            if final_speed_zero and self._port_open:
                self._commands.append(Command(self.clock(), 0.0, 0.0))
            port = self._port
        self._stop_req.set()
        if port is not None:
            port.wake()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def status(self) -> LinkStatus:
        with self._cond:
            n = self._n
            age = None if self._last_rx is None else max(0.0, self.clock() - self._last_rx)
            agent = self._agent
            c = agent.counters if agent is not None else xs.Counters()
            p = agent.parser.stats if agent is not None else None
            return LinkStatus(
                connected=self._connected, port_open=self._port_open, joint_states_enabled=self._connected,
                reconnects=max(0, n["sessions"] - 1), reopens=n["reopens"], open_failures=n["open_failures"],
                io_errors=n["io_errors"], last_error=self._last_error, frames=n["frames"],
                bad_frames=(p.bad_crc + p.oversize) if p else 0, bad_checksums=p.bad_crc if p else 0,
                garbage_bytes=p.garbage_bytes if p else 0, decode_failures=n["decode_failures"] + c.bad_messages,
                unknown_topics=c.unknown_submessages, topic_requests=n["sessions"], config_calls=0,
                last_message_age_s=age, commands_sent=n["commands_sent"], dropped_commands=n["dropped_commands"],
                events_dropped=n["events_dropped"], md5_warnings=())

    # -- I/O thread -----------------------------------------------------------------
    def _run(self) -> None:
        delay, opened = self._backoff[0], False
        while not self._stop_req.is_set():
            try:
                port = SerialPort(self.port, self.baud, *self._timeouts)
            except PORT_ERRORS as exc:
                self._error("open_failures", f"cannot open {self.port}: {exc}")
                port = None
            if port is not None:
                self._n["reopens"] += opened
                opened = True
                delay = self._backoff[0]
                self._serve_guarded(port)
            if self._stop_req.wait(delay):
                break
            delay = min(2.0 * delay, self._backoff[1])

    def _serve_guarded(self, port: SerialPort) -> None:
        with self._cond:
            self._port, self._port_open = port, True
        try:
            self._serve(port)
        except PORT_ERRORS as exc:
            self._error("io_errors", f"I/O error on {self.port}: {exc}")
        except Exception as exc:  # noqa: BLE001  a bug must not kill the robot's only link
            _log.exception("XRCE link: internal error (port reopened)")
            self._error("io_errors", f"internal error: {exc!r}")
        finally:
            port.close()
            with self._cond:
                self._port, self._port_open, self._connected = None, False, False
                self._cond.notify_all()

    def _serve(self, port: SerialPort) -> None:
        agent = xs.XrceAgent()
        with self._cond:
            self._agent = agent
        _log.info("opened %s at %d baud (micro-ROS agent)", self.port, self.baud)
        stop_at: float | None = None
        while True:
            now = self.clock()
            if self._stop_req.is_set():
                stop_at = now + self._stop_grace_s if stop_at is None else stop_at
                if not self._commands or now >= stop_at:
                    port.write(self._command_bytes(agent, now))
                    port.flush()
                    return
            data = port.read_available()
            now = self.clock()
            out = [agent.receive(data, now) if data else b"", agent.tick(now)]
            if data:
                with self._cond:
                    self._n["frames"] = agent.counters.messages
            self._handle(agent, now)
            out.append(self._command_bytes(agent, now))
            port.write(b"".join(out))

    def _handle(self, agent: xs.XrceAgent, now: float) -> None:
        for ev in agent.events():
            if isinstance(ev, xs.SessionCreated):
                with self._cond:
                    self._n["sessions"] += 1
                    self._connected = False
                _log.info("CORE2 (micro-ROS) created session %s", ev.client_key.hex())
            elif isinstance(ev, xs.SampleReceived):
                self._sample(ev, now)
        up = agent.session_up and agent.can_publish(_CMD_TOPIC)
        if up != self._connected:
            with self._cond:
                self._connected = up
                self._cond.notify_all()
            (_log.info if up else _log.warning)("CORE2 (micro-ROS) %s", "connected" if up else "session lost")

    def _sample(self, ev: xs.SampleReceived, now: float) -> None:
        cls = _DECODE.get(ev.type_name)
        if cls is None:
            return
        try:
            msg = r2.decode(cls, ev.data)
        except ValueError as exc:
            self._error("decode_failures", f"{ev.topic_name}: {exc}")
            return
        topic = ev.topic_name[3:] if ev.topic_name.startswith("rt/") else ev.topic_name
        stamp = msg.header.stamp.to_sec()
        events = []
        if topic == mf.MOTORS_RESPONSE.lstrip("/"):
            topic = "joint_states"
            if not self._seeded and msg.velocity:
                self._seeded = True
                v = sum(msg.velocity) / len(msg.velocity) * self._r
                events.append(SensorEvent("velocity", stamp, rm.Twist(linear=rm.Vector3(x=v)), now))
        events.append(SensorEvent(topic, stamp, msg, now))
        with self._cond:
            self._last_rx = now
            for e in events:
                self._n["events_dropped"] += self._queue.put(e, stamped=e.topic == topic)

    def _command_bytes(self, agent: xs.XrceAgent, now: float) -> bytes:
        out = []
        with self._cond:
            cmds, expired = self._commands.take(now, self._command_hold_s, self._connected)
            self._n["dropped_commands"] += expired
            for cmd in cmds:
                speeds = wheel_speeds(cmd.linear_x, cmd.angular_z, self._r, self._track)
                out.append(agent.publish(_CMD_TOPIC, r2.encode(r2.Float32MultiArray(speeds)), now))
                self._n["commands_sent"] += 1
        return b"".join(out)

    def _error(self, counter: str, text: str) -> None:
        with self._cond:
            self._n[counter] += 1
            repeated, self._last_error = self._last_error == text, text
        if not repeated:
            _log.warning("%s", text)
