"""An emulated CORE2 board: the firmware's rosserial endpoints over one byte link.

The board announces exactly what the firmware build named by the robot
file's ``firmware`` field announces (:mod:`pmpc.wire.rosbot_firmware`):
names as the firmware spells them (v0.13.1: ``cmd_vel``, ``config``,
``range/fr``, no leading slash; June 2019: ``/pose`` but ``velocity``), in
its registration order, so topic ids, types, md5s and buffer sizes are those
of the real board. Endpoints the emulation never fills (the IMU
``mpu9250``, ``buttons``, the servo subscriber ``cmd_ser``) are announced
all the same. BatteryState is announced with the pre-Noetic md5 (the
firmware's ros_lib) and sent in that layout.

Like the real board, it publishes as soon as the host's topic request has
been answered (rosserial is synced), not only once the host commands: on
connection it sends the current state stamped "now" (in lockstep the world
holds until the host answers, and a host waiting for its first sensor
message must get one). ``may_publish_on_sync`` lets the simulator hold that
first message while its lockstep start rule holds the world at 0 (every
expected host connected first, so that no stack starts its step 0 alone);
it then calls :meth:`publish_now` for every connected board.

The session (:class:`pmpc.wire.rosserial_session.DeviceSession`) is rebuilt
when the host closes the port, as a board sees a fresh host after a reopen:
nothing half-parsed from the old connection survives. Garbage on the line is
skipped by the frame parser; a bad message on ``cmd_vel`` is ignored.
"""

from __future__ import annotations

from typing import Any, Callable

from pmpc.wire import ros_msgs as rm
from pmpc.wire import rosserial_session as rs
from pmpc.wire.ros_names import same_name
from pmpc.wire.rosbot_firmware import DEFAULT_FIRMWARE, PROFILES, FirmwareProfile

from plant_sim.firmware import Firmware

__all__ = ["Board", "BoardHooks", "PUBLISHED_TOPICS", "profile_of", "CMD_VEL", "CONFIG_SERVICE"]

CMD_VEL = "cmd_vel"
CONFIG_SERVICE = "config"
_CLASSES: dict[str, type[rm.RosMessage]] = {
    "battery": rm.BatteryState, "pose": rm.PoseStamped, "velocity": rm.Twist, "joint_states": rm.JointState,
    **{f"range/{k}": rm.Range for k in ("fr", "fl", "rr", "rl")},
}


def profile_of(cfg: Any) -> FirmwareProfile:
    """The firmware profile a robot config selects (``firmware``; 0.13 when absent)."""
    return PROFILES[getattr(cfg, "firmware", DEFAULT_FIRMWARE)]


def published_topics(profile: FirmwareProfile) -> tuple[tuple[str, str, type[rm.RosMessage]], ...]:
    """(firmware key, announced name, message class) of the publishers the emulation fills."""
    return tuple((a.key, a.name, _CLASSES[a.key]) for a in profile.publishers
                 if a.kind == "publisher" and a.key is not None)


#: The default firmware's emulated publishers, in its advertise order.
PUBLISHED_TOPICS = published_topics(PROFILES[DEFAULT_FIRMWARE])


class BoardHooks:
    """What the simulator sets on every emulated board, whatever its firmware's protocol.

    ``on_command(linear_x, angular_z)`` and ``on_connection(bool)`` drive the
    simulator's clock and trace; ``accept_commands=False`` (a leader the
    simulator scripts) still receives commands but does not obey them.
    """

    def __init__(self, name: str, firmware: Firmware, send: Callable[[bytes], None], accept_commands: bool):
        self.name = name
        self.firmware = firmware
        self.send = send
        self.accept_commands = accept_commands
        self.on_command: Callable[[float, float], None] = lambda lin, ang: None
        self.on_connection: Callable[[bool], None] = lambda up: None
        self.on_event: Callable[[str, str], None] = lambda what, detail: None
        #: Whether a fresh connection gets the current state at once (the simulator's start rule).
        self.may_publish_on_sync: Callable[[], bool] = lambda: True
        #: ``(t_ms, due) -> due``: lets :mod:`plant_sim.faults` alter what the board publishes.
        self.message_hook: Callable[[int, list], list] | None = None
        self.t_ms = 0


class Board(BoardHooks):
    """Firmware + rosserial session for one robot; bytes in, bytes out via ``send``.

    ``on_command(linear_x, angular_z)`` and ``on_connection(bool)`` let the
    simulator drive its clock and trace. ``accept_commands=False`` (a leader
    the simulator scripts) still announces cmd_vel but does not obey it.
    """

    def __init__(self, name: str, firmware: Firmware, send: Callable[[bytes], None],
                 accept_commands: bool = True):
        BoardHooks.__init__(self, name, firmware, send, accept_commands)
        self.profile = profile_of(firmware.cfg)
        self.frames_in = 0
        self._name_by_key = {key: name for key, name, _cls in published_topics(self.profile)}
        self._config_name = next((a.name for a in self.profile.subscribers if a.key == "config"), None)
        self.session = self._new_session()
        self._was_connected = False

    def _new_session(self) -> rs.DeviceSession:
        """Endpoints in the firmware's order: services first (main() advertises config before
        anything else), then subscribers, then publishers; announced publishers first."""
        prof = self.profile
        s = rs.DeviceSession(buffer_size=prof.output_size, input_size=prof.input_size)
        if self._config_name is not None:
            s.advertise_service(self._config_name, rm.ConfigurationRequest, rm.ConfigurationResponse)
        for a in prof.subscribers:
            if a.kind == "subscriber":
                cls = rm.Twist if a.key == "cmd_vel" else None
                s.subscribe(a.name, cls, a.md5, a.message_type)
        for a in prof.publishers:
            if a.kind == "publisher":
                s.advertise(a.name, _CLASSES.get(a.key or ""), a.md5, a.message_type)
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

    def reset(self) -> None:
        """The board reboots: the session starts from scratch, the drive stops."""
        self.firmware.cmd_vel(self.t_ms, 0.0, 0.0)
        self.host_closed()

    def poll(self, wall_now: float) -> None:
        """Wall-clock timers: none (rosserial's run on the firmware loop, see :meth:`tick`)."""

    def host_closed(self) -> None:
        """The port was closed: forget the session (a reopen starts from scratch)."""
        self.session = self._new_session()
        self._set_connected(False, "port closed")

    def _drain_events(self) -> None:
        for ev in self.session.events():
            if isinstance(ev, rs.MessageReceived) and same_name(ev.topic_name, CMD_VEL):
                self._cmd_vel(ev.message)
            elif isinstance(ev, rs.ServiceRequest) and same_name(ev.service, CONFIG_SERVICE):
                self._config(ev.request)
            elif isinstance(ev, rs.Connected):
                self._set_connected(True, "")
                if self.may_publish_on_sync():
                    self.publish_now()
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
        out = self.session.respond(self._config_name or CONFIG_SERVICE, resp)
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
            names = self._name_by_key
            data = session.publish_many([(names[key], msg) for key, msg in due])
            out = out + data if out else data
        if out:
            self.send(out)
        if session.has_events:
            self._drain_events()
        return due

    def publish_now(self) -> None:
        """Send the current state at once, as the real board's loop would within 50 ms of a sync."""
        due = self.firmware.snapshot(self.t_ms)
        if due and self.message_hook is not None:
            due = self.message_hook(self.t_ms, due)
        if due and self.session.connected:
            data = self.session.publish_many([(self._name_by_key[key], msg) for key, msg in due])
            if data:
                self.send(data)
