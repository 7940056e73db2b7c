"""The robot's link to its CORE2 board: rosserial host side, one I/O thread.

The control loop must never wait on the serial line, and the line must
survive everything a robot does to it (a board reset, a loose cable, noise,
a pty whose simulator went away). So all I/O happens in one background
thread that owns the port and a sans-IO :class:`HostSession`; the caller only
touches thread-safe queues:

- ``send_velocity`` queues a Twist and wakes the thread (``cancel_read``);
  it returns at once. A command that cannot go out within ``command_hold_s``
  (port closed, board re-handshaking) is dropped and counted: an old speed
  set-point is worse than none, and the firmware's watchdog stops the motors
  1 s after the last command anyway.
- ``poll`` drains the board's messages as :class:`SensorEvent`;
  ``wait_for_stamp`` blocks on a Condition until a topic's stamp reaches a
  time (the plant simulator's lockstep clock: the ``pose`` stamped at a
  period boundary is the last message of that period).
- ``status`` snapshots counters and health for the supervisor and the log.

Protocol facts of the stock firmware (docs/design.md, the CORE2 link) that shape it:
topic names are matched as rosserial_python resolves them in the root
namespace (:mod:`pmpc.wire.ros_names`), so v0.13.1's ``cmd_vel``/``config``,
the June 2019 build's ``/pose`` next to ``velocity`` and an all-slashed build
all work; ``joint_states`` is off until the host
calls the ``config`` service (``rosbot_ekf/Configuration``) with ``EJSM 1``,
which the link does after every (re)connection, retrying on timeout (a board
without that service, like June 2019's, publishes joint_states anyway: the
first one counts as enabled); time
requests are answered with ``clock()``, so on a real board header stamps are
in the link's clock (plant_sim stamps simulated time whatever we answer).

Keep-alive: the session re-requests topics after ``silence_timeout_s``
without a frame; an I/O error closes the port and reopens it with
exponential backoff (``reopen_backoff_s`` = first and largest delay, reset
after a connection), and a reopen starts a fresh session (the board may have
rebooted with new topic ids). Garbage and bad checksums are skipped by the
frame parser and counted. Nothing raises into the caller; errors go to
``status()`` and the ``onboard.core2_link`` logger.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field, fields
from typing import Any, Callable

from pmpc.wire import ros_msgs as rm
from pmpc.wire import rosserial_session as rs
from pmpc.wire.ros_names import resolve_name, same_name

from onboard.link_queues import Command, CommandQueue, SensorEvent, SensorQueue
from onboard.serial_io import PORT_ERRORS, SerialPort, hung_up

__all__ = ["Core2Link", "SensorEvent", "LinkStatus", "CMD_VEL", "CONFIG_SERVICE", "SUBSCRIPTIONS"]

_log = logging.getLogger(__name__)

#: The host's names (root namespace); any board spelling that resolves the same matches.
CMD_VEL = "/cmd_vel"
CONFIG_SERVICE = "/config"
#: Board publishers we check (type and md5); none is required for "connected",
#: so an odd optional topic never takes the link down (a bad md5 is a warning).
SUBSCRIPTIONS: tuple[tuple[str, type[rm.RosMessage]], ...] = (
    ("/joint_states", rm.JointState),
    ("/range/fl", rm.Range),
    ("/range/fr", rm.Range),
    ("/range/rl", rm.Range),
    ("/range/rr", rm.Range),
    ("/velocity", rm.Twist),
    ("/pose", rm.PoseStamped),
    ("/battery", rm.BatteryState),
)
_CONFIG_ATTEMPTS = 3    # answers other than SUCCESS before giving up (timeouts retry forever)
_CONFIG_RETRY_S = 0.5
#: After the robot file's baud: 0.14-0.16 (rosserial-mbed's CORE2 override), 0.9-0.13, June 2019.
HUNT_BAUDS = (525000, 500000, 230400)


@dataclass(frozen=True, slots=True)
class LinkStatus:
    """A snapshot of the link's health (all counters since ``start``)."""

    connected: bool
    port_open: bool
    joint_states_enabled: bool
    reconnects: int
    reopens: int
    open_failures: int
    io_errors: int
    last_error: str
    frames: int
    bad_frames: int
    bad_checksums: int
    garbage_bytes: int
    decode_failures: int
    unknown_topics: int
    topic_requests: int
    config_calls: int
    last_message_age_s: float | None
    commands_sent: int
    dropped_commands: int
    events_dropped: int
    md5_warnings: tuple[str, ...]


@dataclass
class _Counters:
    reconnects: int = 0
    reopens: int = 0
    open_failures: int = 0
    io_errors: int = 0
    frames: int = 0
    bad_frames: int = 0
    bad_checksums: int = 0
    garbage_bytes: int = 0
    decode_failures: int = 0
    unknown_topics: int = 0
    topic_requests: int = 0
    config_calls: int = 0
    commands_sent: int = 0
    dropped_commands: int = 0
    events_dropped: int = 0


@dataclass(slots=True)
class _ConfigCall:
    """When to (re)send ``EJSM 1``: after each connection, until the board says SUCCESS."""

    wanted: bool = False
    pending: bool = False
    done: bool = False
    failures: int = 0
    not_before: float = -math.inf

    def reset(self, wanted: bool) -> None:
        self.wanted, self.pending, self.done, self.failures, self.not_before = wanted, False, False, 0, -math.inf

    def due(self, now: float) -> bool:
        return self.wanted and not self.pending and not self.done and now >= self.not_before


@dataclass
class _Shared:
    """State the I/O thread writes and callers read, always under the link's lock."""

    counters: _Counters = field(default_factory=_Counters)
    connected: bool = False
    port_open: bool = False
    joint_states_enabled: bool = False
    last_error: str = ""
    last_rx: float | None = None
    md5_warnings: list[str] = field(default_factory=list)


class Core2Link:
    """Host side of the CORE2 rosserial link; see the module docstring.

    The constructor does no I/O; ``start()`` starts the I/O thread and
    ``stop()`` ends it (zero speed first). Extra keyword arguments tune the
    timers (tests shorten them; the defaults suit the stock firmware).
    """

    #: The topic whose stamp closes a lockstep period (the board publishes it last).
    period_topic = "pose"

    def __init__(
        self,
        port: str,
        baud: int = 500000,
        *,
        enable_joint_states: bool = True,
        reopen_backoff_s: tuple[float, float] = (0.1, 2.0),
        clock: Callable[[], float] = time.monotonic,
        silence_timeout_s: float = 1.0,
        service_timeout_s: float = 1.0,
        command_hold_s: float = 0.25,
        read_timeout_s: float = 0.05,
        write_timeout_s: float = 0.5,
        stop_grace_s: float = 0.5,
        baud_wait_s: float = 3.0,
    ) -> None:
        lo, hi = (float(v) for v in reopen_backoff_s)
        if not 0 < lo <= hi:
            raise ValueError(f"reopen_backoff_s must be (first, max) with 0 < first <= max, got {reopen_backoff_s!r}")
        self.port = port
        self.baud = int(baud)
        #: Bauds tried until the board answers: the robot file's, then the ROSbot builds' ones.
        self._bauds = tuple(dict.fromkeys((self.baud, *HUNT_BAUDS)))
        #: The baud the port is opened at (``baud`` stays the robot file's, for messages).
        self.port_baud = self.baud
        self._baud_wait_s = baud_wait_s
        self._baud_found = False
        self.enable_joint_states = enable_joint_states
        self.clock = clock
        self._backoff = (lo, hi)
        self._silence_timeout_s = silence_timeout_s
        self._service_timeout_s = service_timeout_s
        self._command_hold_s = command_hold_s
        self._read_timeout_s = read_timeout_s
        self._write_timeout_s = write_timeout_s
        self._stop_grace_s = stop_grace_s
        self._cond = threading.Condition()
        self._shared = _Shared()
        self._queue = SensorQueue(self._cond)
        self._commands = CommandQueue()
        self._stop_req = threading.Event()
        self._accepting = True
        self._thread: threading.Thread | None = None
        self._port: SerialPort | None = None
        self._config = _ConfigCall()
        self._last_stamp = math.nan
        self._ever_connected = False
        self._connected_this_open = False
        self._seen_stats: dict[str, int] = {}

    # -- caller API ------------------------------------------------------------

    def start(self) -> None:
        """Start the I/O thread (once)."""
        if self._thread is not None:
            raise RuntimeError("Core2Link.start() called twice")
        self._thread = threading.Thread(target=self._run, name=f"core2-link {self.port}", daemon=True)
        self._thread.start()

    def send_velocity(self, linear_x: float, angular_z: float = 0.0) -> None:
        """Queue a cmd_vel for the I/O thread; never blocks, never raises on I/O."""
        lin, ang = float(linear_x), float(angular_z)
        with self._cond:
            if not (self._accepting and self._shared.port_open and math.isfinite(lin) and math.isfinite(ang)):
                self._shared.counters.dropped_commands += 1
                if not (math.isfinite(lin) and math.isfinite(ang)):
                    _log.warning("cmd_vel (%r, %r) is not finite: dropped", linear_x, angular_z)
                return
            self._shared.counters.dropped_commands += self._commands.append(Command(self.clock(), lin, ang))
            port = self._port
        if port is not None:
            port.wake()

    def poll(self) -> list[SensorEvent]:
        """Every message received since the last poll, oldest first (never blocks)."""
        return self._queue.poll()

    def wait_for_stamp(self, topic: str, stamp_s: float, timeout_s: float) -> bool:
        """Block until ``topic``'s latest stamp is >= ``stamp_s`` (events stay queued)."""
        return self._queue.wait_for_stamp(resolve_name(topic).lstrip("/"), stamp_s, timeout_s)

    def wait_connected(self, timeout_s: float, joint_states: bool = False) -> bool:
        """Block until the session is connected (and, if asked, EJSM 1 was acknowledged)."""
        def ready() -> bool:
            sh = self._shared
            return sh.connected and (sh.joint_states_enabled or not joint_states)
        with self._cond:
            return self._cond.wait_for(ready, timeout_s)

    def stop(self, final_speed_zero: bool = True, timeout_s: float = 3.0) -> None:
        """Send zero speed (flushed) and TX_STOP, close the port, join the thread."""
        with self._cond:
            if final_speed_zero and self._accepting and self._shared.port_open:
                self._commands.append(Command(self.clock(), 0.0, 0.0))
            self._accepting = False
            port = self._port
        self._stop_req.set()
        if port is not None:
            port.wake()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                _log.error("CORE2 link thread did not stop within %.1f s", timeout_s)

    def status(self) -> LinkStatus:
        """A consistent snapshot of the counters and health."""
        with self._cond:
            sh = self._shared
            c = {f.name: getattr(sh.counters, f.name) for f in fields(sh.counters)}
            age = None if sh.last_rx is None else max(0.0, self.clock() - sh.last_rx)
            return LinkStatus(connected=sh.connected, port_open=sh.port_open,
                              joint_states_enabled=sh.joint_states_enabled, last_error=sh.last_error,
                              last_message_age_s=age, md5_warnings=tuple(sh.md5_warnings), **c)

    # -- I/O thread: ports and backoff -------------------------------------------

    def _run(self) -> None:
        delay = self._backoff[0]
        opened = hunting = False
        while not self._stop_req.is_set():
            port = self._open()
            if port is not None:
                if opened and not hunting:
                    self._bump("reopens")
                opened, hunting = True, False
                if self._serve_guarded(port):
                    delay = self._backoff[0]
                if self._next_baud():
                    hunting = True   # a baud change is not a reopen
                    continue
            elif self.port_baud != self.baud and self._next_baud():
                continue             # that baud cannot be set here (qemu-user: no custom bauds): the next
            if self._stop_req.wait(delay):
                break
            delay = min(2.0 * delay, self._backoff[1])
        with self._cond:
            self._accepting = False
            self._commands.clear()

    def _next_baud(self) -> bool:
        """No frame yet at this baud: move to the next candidate (True: retry at once)."""
        if self._baud_found or self._stop_req.is_set() or len(self._bauds) < 2:
            return False
        i = self._bauds.index(self.port_baud)
        self.port_baud = self._bauds[(i + 1) % len(self._bauds)]
        _log.info("no answer from the board yet: trying %d baud", self.port_baud)
        return True

    def _open(self) -> SerialPort | None:
        try:
            port = SerialPort(self.port, self.port_baud, self._read_timeout_s, self._write_timeout_s)
        except PORT_ERRORS as exc:
            if self.port_baud != self.baud:   # a baud being tried, not the robot file's: not an error
                _log.info("cannot open %s at %d baud: %s", self.port, self.port_baud, exc)
                return None
            self._error("open_failures", f"cannot open {self.port}: {exc}", quiet=True)
            return None
        with self._cond:
            self._port = port
            self._shared.port_open = True
        _log.info("opened %s at %d baud", self.port, self.port_baud)
        return port

    def _serve_guarded(self, port: SerialPort) -> bool:
        """Serve until stop or a port error; True if a connection was made meanwhile."""
        self._connected_this_open = False
        try:
            self._serve(port)
        except PORT_ERRORS as exc:
            if hung_up(exc):
                # The board end closed (a simulator at the end of its run, a board reset): said
                # calmly. If it stays away, the reopen's failure is the warning.
                self._error("io_errors", f"port closed by the other end: {self.port}", level=logging.INFO)
            else:
                self._error("io_errors", f"I/O error on {self.port}: {exc}")
        except Exception as exc:  # noqa: BLE001  a bug must not kill the robot's only link
            _log.exception("CORE2 link: internal error (port reopened)")
            self._error("io_errors", f"internal error: {exc!r}")
        finally:
            self._closed(port)
        return self._connected_this_open

    def _closed(self, port: SerialPort) -> None:
        port.close()
        with self._cond:
            self._port = None
            sh = self._shared
            sh.port_open = sh.connected = sh.joint_states_enabled = False
            self._cond.notify_all()

    # -- I/O thread: one open port ---------------------------------------------

    def _new_session(self) -> rs.HostSession:
        s = rs.HostSession(silence_timeout_s=self._silence_timeout_s, service_timeout_s=self._service_timeout_s)
        s.advertise(CMD_VEL, rm.Twist, required=True)
        for name, cls in SUBSCRIPTIONS:
            s.subscribe(name, cls, required=False)
        s.use_service(CONFIG_SERVICE, rm.ConfigurationRequest, rm.ConfigurationResponse, required=False)
        return s

    def _serve(self, port: SerialPort) -> None:
        session = self._new_session()
        self._config.reset(False)
        self._seen_stats = session.parser.stats.as_dict()
        self._bump("topic_requests")
        port.write(session.connect(self.clock()))
        stop_deadline: float | None = None
        opened_at = self.clock()
        while True:
            now = self.clock()
            if not self._baud_found and session.parser.stats.as_dict()["frames"]:
                self._baud_found = True
                found = self.port_baud
                (_log.info if found == self.baud else _log.warning)(
                    "the board answers at %d baud%s", found, "" if found == self.baud else
                    f", not the robot file's {self.baud}: set serial_baud: {found}")
            elif not self._baud_found and now - opened_at > self._baud_wait_s and not self._stop_req.is_set():
                return   # nothing readable at this baud: _run tries the next one
            if self._stop_req.is_set():
                stop_deadline = now + self._stop_grace_s if stop_deadline is None else stop_deadline
                if self._finish_if_done(port, session, now, stop_deadline):
                    return
            data = port.read_available()
            now = self.clock()
            out = [session.receive(data, now) if data else b"", session.tick(now)]
            out.append(self._handle_events(session, now))
            out.append(self._config_bytes(session, now))
            out.append(self._command_bytes(session, now))
            self._account(session, bool(data), now)
            port.write(b"".join(out))

    def _finish_if_done(self, port: SerialPort, session: rs.HostSession, now: float, deadline: float) -> bool:
        """Stopping: once every queued command (the final zero last) is out, TX_STOP and flush."""
        with self._cond:
            pending = len(self._commands)
            if pending and now < deadline:
                return False
            if pending:
                self._shared.counters.dropped_commands += pending
                self._commands.clear()
                _log.warning("stopping: %d command(s) (the final zero) not sent: board not connected", pending)
        port.write(session.stop())
        port.flush()
        return True

    def _account(self, session: rs.HostSession, got_data: bool, now: float) -> None:
        stats = session.parser.stats.as_dict()
        seen, self._seen_stats = self._seen_stats, stats
        delta = {k: stats[k] - seen[k] for k in stats}
        with self._cond:
            c = self._shared.counters
            c.frames += delta["frames"]
            c.bad_checksums += delta["bad_checksum"]
            c.bad_frames += delta["bad_checksum"] + delta["bad_length_checksum"] + delta["oversize"]
            c.garbage_bytes += delta["garbage_bytes"]
            if delta["frames"]:
                self._shared.last_rx = now

    # -- I/O thread: session events ----------------------------------------------

    def _handle_events(self, session: rs.HostSession, now: float) -> bytes:
        out = b""
        for ev in session.events():
            if isinstance(ev, rs.MessageReceived):
                self._on_message(ev, now)
            elif isinstance(ev, (rs.Connected, rs.Disconnected)):
                out += self._on_connection(session, isinstance(ev, rs.Connected), getattr(ev, "reason", ""))
            elif isinstance(ev, rs.ServiceResponse) and same_name(ev.service, CONFIG_SERVICE):
                self._on_config_response(ev.response, now)
            elif isinstance(ev, rs.ServiceTimeout) and same_name(ev.service, CONFIG_SERVICE):
                _log.warning("config EJSM 1: no answer within %.1f s, retrying", self._service_timeout_s)
                self._config.pending = False
            else:
                self._on_other(ev)
        return out

    def _on_message(self, ev: rs.MessageReceived, now: float) -> None:
        msg = ev.message
        if msg is None:
            return  # a board topic of a type we do not decode (e.g. the IMU)
        header = getattr(msg, "header", None)
        if header is not None:
            self._last_stamp = header.stamp.to_sec()
        topic = resolve_name(ev.topic_name).lstrip("/")
        with self._cond:
            if topic == "joint_states" and not self._shared.joint_states_enabled:
                # It flows: EJSM was acknowledged, or the board has no config service (June 2019).
                self._shared.joint_states_enabled = True
            if self._queue.put(SensorEvent(topic, self._last_stamp, msg, now), header is not None):
                self._shared.counters.events_dropped += 1

    def _on_connection(self, session: rs.HostSession, up: bool, reason: str) -> bytes:
        with self._cond:
            self._shared.connected = up
            if up:
                if self._ever_connected:
                    self._shared.counters.reconnects += 1
                self._ever_connected = self._connected_this_open = True
            else:
                self._shared.joint_states_enabled = False
            self._cond.notify_all()
        if up:
            _log.info("CORE2 connected on %s", self.port)
            self._config.reset(self.enable_joint_states)
        else:
            _log.warning("CORE2 disconnected (%s)", reason)
            self._config.reset(False)
            if reason == "silent":  # the session re-requests topics in the same tick
                self._bump("topic_requests")
        return b""

    def _on_config_response(self, resp: Any, now: float) -> None:
        cfg = self._config
        cfg.pending = False
        if isinstance(resp, rm.ConfigurationResponse) and resp.result == rm.ConfigurationResponse.SUCCESS:
            cfg.done = True
            with self._cond:
                self._shared.joint_states_enabled = True
                self._cond.notify_all()
            return
        cfg.failures += 1
        result = getattr(resp, "result", None)
        if cfg.failures >= _CONFIG_ATTEMPTS:
            cfg.wanted = False
            self._error(None, f"config EJSM 1 refused (result {result}); joint_states may stay off")
        else:
            cfg.not_before = now + _CONFIG_RETRY_S

    def _on_other(self, ev: Any) -> None:
        if isinstance(ev, rs.Md5Mismatch):
            text = (f"{ev.info.topic_name}: board announces {ev.info.message_type} {ev.info.md5sum}, "
                    f"expected {ev.expected_type} {'/'.join(ev.expected_md5s)}")
            (_log.error if ev.required else _log.warning)("md5 mismatch: %s", text)
            with self._cond:
                if text not in self._shared.md5_warnings:
                    self._shared.md5_warnings.append(text)
        elif isinstance(ev, rs.DecodeFailed):
            self._bump("decode_failures")
            _log.debug("undecodable %s: %s", ev.topic_name, ev.reason)
        elif isinstance(ev, rs.UnknownTopic):
            self._bump("unknown_topics")
        elif isinstance(ev, rs.LogReceived):
            _log.log(_ROS_LOG_LEVELS.get(ev.level, logging.INFO), "CORE2: %s", ev.msg)

    # -- I/O thread: outgoing --------------------------------------------------------

    def _config_bytes(self, session: rs.HostSession, now: float) -> bytes:
        cfg = self._config
        if not cfg.due(now) or not session.service_ready(CONFIG_SERVICE):
            return b""
        cfg.pending = True
        self._bump("config_calls")
        return session.call_service(CONFIG_SERVICE, rm.ConfigurationRequest("EJSM", "1"))

    def _command_bytes(self, session: rs.HostSession, now: float) -> bytes:
        out: list[bytes] = []
        with self._cond:
            c = self._shared.counters
            cmds, c_expired = self._commands.take(now, self._command_hold_s, session.can_publish(CMD_VEL))
            c.dropped_commands += c_expired
            for cmd in cmds:
                twist = rm.Twist(linear=rm.Vector3(x=cmd.linear_x), angular=rm.Vector3(z=cmd.angular_z))
                out.append(session.publish(CMD_VEL, twist))
                c.commands_sent += 1
        return b"".join(out)

    # -- helpers -----------------------------------------------------------------------

    def _bump(self, counter: str) -> None:
        with self._cond:
            c = self._shared.counters
            setattr(c, counter, getattr(c, counter) + 1)

    def _error(self, counter: str | None, text: str, quiet: bool = False, level: int = logging.WARNING) -> None:
        with self._cond:
            if counter is not None:
                c = self._shared.counters
                setattr(c, counter, getattr(c, counter) + 1)
            repeated = self._shared.last_error == text
            self._shared.last_error = text
        if not (quiet and repeated):
            _log.log(level, "%s", text)


_ROS_LOG_LEVELS = {rm.Log.ROSDEBUG: logging.DEBUG, rm.Log.INFO: logging.INFO, rm.Log.WARN: logging.WARNING,
                   rm.Log.ERROR: logging.ERROR, rm.Log.FATAL: logging.CRITICAL}
