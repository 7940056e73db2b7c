"""An emulated CORE2 board: the firmware's rosserial endpoints over one byte link.

The board registers its endpoints in the firmware's order (service
``/config``, subscriber ``/cmd_vel``, then publishers ``/battery``, ``/pose``,
``/velocity``, ``/range/fr``, ``/range/fl``, ``/range/rr``, ``/range/rl``,
``/joint_states``), so topic ids are those of the real board (its ``/mpu9250`` and
``/buttons`` publishers come last there and are not emulated). Names carry the
leading ``/`` exactly as the stock firmware announces them
(``TOPIC_PREFIX``). BatteryState is announced with the pre-Noetic md5
(rosserial-mbed's messages) and sent in that layout.

The session (:class:`pmpc.wire.rosserial_session.DeviceSession`) is rebuilt
when the host closes the port, as a board sees a fresh host after a reopen:
nothing half-parsed from the old connection survives. Garbage on the line is
skipped by the frame parser; a bad message on ``cmd_vel`` is ignored.
"""

from __future__ import annotations

from typing import Any, Callable

from pmpc.wire import ros_msgs as rm
from pmpc.wire import rosserial_session as rs

from plant_sim.firmware import RANGE_ORDER, Firmware

__all__ = ["Board", "TOPIC_PREFIX", "PUBLISHED_TOPICS", "CMD_VEL", "CONFIG_SERVICE"]

TOPIC_PREFIX = "/"
CMD_VEL = TOPIC_PREFIX + "cmd_vel"
CONFIG_SERVICE = TOPIC_PREFIX + "config"
#: (firmware key, announced name, message class) in the firmware's advertise order.
PUBLISHED_TOPICS: tuple[tuple[str, str, type[rm.RosMessage]], ...] = (
    ("battery", TOPIC_PREFIX + "battery", rm.BatteryState),
    ("pose", TOPIC_PREFIX + "pose", rm.PoseStamped),
    ("velocity", TOPIC_PREFIX + "velocity", rm.Twist),
    *((f"range/{k}", f"{TOPIC_PREFIX}range/{k}", rm.Range) for k in RANGE_ORDER),
    ("joint_states", TOPIC_PREFIX + "joint_states", rm.JointState),
)
_NAME_BY_KEY = {key: name for key, name, _ in PUBLISHED_TOPICS}


class Board:
    """Firmware + rosserial session for one robot; bytes in, bytes out via ``send``.

    ``on_command(linear_x, angular_z)`` and ``on_connection(bool)`` let the
    simulator drive its clock and trace. ``accept_commands=False`` (a leader
    the simulator scripts) still announces cmd_vel but does not obey it.
    """

    def __init__(self, name: str, firmware: Firmware, send: Callable[[bytes], None],
                 accept_commands: bool = True):
        self.name = name
        self.firmware = firmware
        self.send = send
        self.accept_commands = accept_commands
        self.on_command: Callable[[float, float], None] = lambda lin, ang: None
        self.on_connection: Callable[[bool], None] = lambda up: None
        self.on_event: Callable[[str, str], None] = lambda what, detail: None
        #: ``(t_ms, due) -> due``: lets :mod:`plant_sim.faults` alter what the board publishes.
        self.message_hook: Callable[[int, list], list] | None = None
        self.t_ms = 0
        self.frames_in = 0
        self.session = self._new_session()
        self._was_connected = False

    @staticmethod
    def _new_session() -> rs.DeviceSession:
        s = rs.DeviceSession()
        s.advertise_service(CONFIG_SERVICE, rm.ConfigurationRequest, rm.ConfigurationResponse)
        s.subscribe(CMD_VEL, rm.Twist)
        for _key, name, cls in PUBLISHED_TOPICS:
            md5 = rm.BatteryState.MD5_ALT if cls is rm.BatteryState else None
            s.advertise(name, cls, md5)
        return s

    @property
    def connected(self) -> bool:
        return self.session.connected

    # -- host side -----------------------------------------------------------
    def receive(self, data: bytes) -> None:
        """Bytes from the host: handshake, time, cmd_vel, config calls; garbage skipped."""
        reply = self.session.receive(data, self.t_ms / 1000.0)
        if reply:
            self.send(reply)
        if self.session.has_events:
            self._drain_events()

    def host_closed(self) -> None:
        """The port was closed: forget the session (a reopen starts from scratch)."""
        self.session = self._new_session()
        self._set_connected(False, "port closed")

    def _drain_events(self) -> None:
        for ev in self.session.events():
            if isinstance(ev, rs.MessageReceived) and ev.topic_name == CMD_VEL:
                self._cmd_vel(ev.message)
            elif isinstance(ev, rs.ServiceRequest) and ev.service == CONFIG_SERVICE:
                self._config(ev.request)
            elif isinstance(ev, rs.Connected):
                self._set_connected(True, "")
            elif isinstance(ev, rs.Disconnected):
                self._set_connected(False, ev.reason)
            elif isinstance(ev, rs.DecodeFailed):
                self.on_event("decode_failed", f"{ev.topic_name}: {ev.reason}")

    def _set_connected(self, up: bool, reason: str) -> None:
        if up != self._was_connected:
            self._was_connected = up
            self.on_connection(up)
            self.on_event("connected" if up else "disconnected", reason)

    def _cmd_vel(self, msg: Any) -> None:
        if not isinstance(msg, rm.Twist):
            return
        if self.accept_commands:
            self.firmware.cmd_vel(self.t_ms, msg.linear.x, msg.angular.z)
        self.on_command(msg.linear.x, msg.angular.z)

    def _config(self, req: Any) -> None:
        if not isinstance(req, rm.ConfigurationRequest):
            return
        resp = self.firmware.configure(req.command, req.data)
        self.on_event("config", f"{req.command} {req.data} -> {resp.result}")
        out = self.session.respond(CONFIG_SERVICE, resp)
        if out:
            self.send(out)

    # -- simulator side ----------------------------------------------------------
    def tick(self, t_ms: int) -> list[tuple[str, Any]]:
        """One firmware loop at ``t_ms``: session timers, then publish what is due.

        Returns the firmware's ``(key, message)`` list (also when no host is
        connected: the trace records sensor readings regardless).
        """
        self.t_ms = t_ms
        session = self.session
        out = session.tick(t_ms / 1000.0)
        due = self.firmware.tick(t_ms)
        if due and self.message_hook is not None:
            due = self.message_hook(t_ms, due)
        if due and session.connected:
            data = session.publish_many([(_NAME_BY_KEY[key], msg) for key, msg in due])
            out = out + data if out else data
        if out:
            self.send(out)
        if session.has_events:
            self._drain_events()
        return due
