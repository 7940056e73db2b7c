"""Probing a CORE2 board the way ROSbot users get stuck, with a diagnosis and the fix for each.

What the Husarion forum sees most, and how each shows on the wire:

- another process holds ``/dev/ttyS1`` (husarnet-configurator is the known
  one): two readers split the bytes and rosserial never syncs. Found by
  looking for the device in ``/proc/<pid>/fd``.
- the board answers at another baud (500000 for 0.9-0.13, 525000 in some
  later builds, 230400 for the June 2019 firmware): nothing readable comes
  back at the configured one. Each candidate is tried.
- "Unable to sync with device": the board talks (valid frames) but the topic
  negotiation never completes (no ``cmd_vel`` subscriber is announced).
- which firmware it is, told from what it announces
  (:func:`pmpc.wire.rosbot_firmware.identify_firmware`), or, for the ROS 2
  micro-ROS firmware, from its Micro XRCE-DDS traffic: that board is the
  client and pings an agent until one answers (0x7E frames with a CRC-16);
  the probe answers as an agent, and the participant the board then creates
  names its node (``rosbot_ros2_firmware``).
- BatteryState announced with the pre-Noetic md5: pmpc accepts it, a ROS
  Noetic host's rosserial_python refuses the topic ("Creation of publisher
  failed: Checksum does not match"), as the field layout changed in Noetic.

``probe`` does the I/O (one pyserial port, a few seconds); ``diagnose``
turns probe results into one-line findings. Both are used by ``pmpc doctor``.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from pmpc.wire import microros_firmware as mf
from pmpc.wire import ros_msgs as rm
from pmpc.wire import rosserial_session as rs
from pmpc.wire import xrce_messages as xm
from pmpc.wire import xrce_session as xs
from pmpc.wire.ros_names import resolve_name
from pmpc.wire.rosbot_firmware import identify_firmware

__all__ = ["Finding", "ProbeResult", "port_holders", "probe", "diagnose", "CANDIDATE_BAUDS"]

#: Bauds ROSbot firmware builds use, tried in this order after the configured one
#: (rosserial 0.9-0.13, later rosserial builds, June 2019, micro-ROS).
CANDIDATE_BAUDS = (500000, 525000, 230400, 576000)
_KNOWN_HOLDERS = {"husarnet-configurator": "sudo systemctl disable --now husarnet-configurator"}


@dataclass(frozen=True)
class Finding:
    """One line of the doctor's report: ``status`` is ok, WARN or FAIL."""

    name: str
    status: str
    detail: str


@dataclass
class ProbeResult:
    """What one attempt at one baud saw."""

    baud: int
    frames: int = 0
    synced: bool = False
    infos: list[rm.TopicInfo] = field(default_factory=list)
    error: str = ""
    xrce_messages: int = 0      # valid Micro XRCE-DDS messages (a micro-ROS board)
    xrce_node: str = ""         # the node its participant names
    xrce_endpoints: int = 0     # datawriters and datareaders it created

    @property
    def answered(self) -> bool:
        return self.frames > 0 or self.xrce_messages > 0

    @property
    def xrce(self) -> bool:
        return self.xrce_messages > 0


def port_holders(port: str, proc: Path = Path("/proc"), own_pid: int | None = None) -> list[tuple[int, str]]:
    """(pid, program name) of every other process with ``port`` open, from ``/proc/*/fd``."""
    try:
        target = os.path.realpath(port)
    except OSError:
        return []
    own = os.getpid() if own_pid is None else own_pid
    out = []
    for pid_dir in proc.iterdir():
        if not pid_dir.name.isdigit() or int(pid_dir.name) == own:
            continue
        try:
            fds = list((pid_dir / "fd").iterdir())
        except OSError:  # gone, or not ours to look at
            continue
        for fd in fds:
            try:
                if os.path.realpath(fd) == target:
                    out.append((int(pid_dir.name), _program(pid_dir)))
                    break
            except OSError:
                continue
    return sorted(out)


def _program(pid_dir: Path) -> str:
    """The program's name: argv[0]'s base name (comm is cut at 15 characters)."""
    try:
        argv0 = (pid_dir / "cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
        if argv0:
            return os.path.basename(argv0)
        return (pid_dir / "comm").read_text().strip()
    except OSError:
        return "?"


def _session() -> rs.HostSession:
    """A host that needs what the onboard link needs: the board's cmd_vel subscriber."""
    s = rs.HostSession()
    s.advertise("/cmd_vel", rm.Twist, required=True)
    return s


def probe(port: str, baud: int, timeout_s: float = 3.0,
          open_port: Callable[[str, int], object] | None = None) -> ProbeResult:
    """Send a topic request at ``baud`` and listen up to ``timeout_s`` for the negotiation."""
    import serial

    res = ProbeResult(baud)
    session = _session()
    try:
        ser = (open_port or (lambda p, b: serial.Serial(p, b, timeout=0.05)))(port, baud)
    except (OSError, serial.SerialException, ValueError) as exc:
        res.error = str(exc)
        return res
    agent = xs.XrceAgent()
    try:
        ser.write(session.connect(0.0))  # type: ignore[attr-defined]
        t0 = time.monotonic()
        quiet_since = t0
        while time.monotonic() - t0 < timeout_s:
            # The first byte, then what is buffered: a micro-ROS board waits only 100 ms for each answer.
            data = ser.read(1)  # type: ignore[attr-defined]
            waiting = getattr(ser, "in_waiting", 0) if data else 0
            if waiting:
                data += ser.read(waiting)  # type: ignore[attr-defined]
            now = time.monotonic()
            if data:
                quiet_since = now
                reply = session.receive(data, now - t0) + agent.receive(data, now - t0)
                if reply:
                    ser.write(reply)  # type: ignore[attr-defined]
            for ev in session.events():
                if isinstance(ev, rs.TopicAnnounced):
                    res.infos.append(ev.info)
                elif isinstance(ev, rs.Connected):
                    res.synced = True
            _xrce_progress(res, agent)
            if res.synced and now - quiet_since > 0.3:  # the announcement is one burst: it is over
                break
        res.frames = session.parser.stats.as_dict()["frames"]
        ser.write(session.stop())  # type: ignore[attr-defined]
    except (OSError, serial.SerialException) as exc:
        res.error = str(exc)
    finally:
        ser.close()  # type: ignore[attr-defined]
    return res


def _xrce_progress(res: ProbeResult, agent: xs.XrceAgent) -> None:
    """What the XRCE side saw so far: synced once the board has its session and its endpoints."""
    agent.events()
    res.xrce_messages = agent.counters.messages
    for e in agent.entities.values():
        if e.object_id.kind == xm.Kind.PARTICIPANT and e.name:
            res.xrce_node = e.name
    res.xrce_endpoints = len(agent.writers()) + len(agent.readers())
    if agent.can_publish(mf.dds_topic(mf.MOTORS_CMD)):
        res.synced = True


def diagnose(port: str, baud: int, timeout_s: float = 3.0,
             probe_fn: Callable[[str, int, float], ProbeResult] = probe,
             holders_fn: Callable[[str], list[tuple[int, str]]] = port_holders) -> list[Finding]:
    """Findings for the board on ``port``, configured at ``baud`` (see the module docstring)."""
    holders = holders_fn(port)
    if holders:
        who = ", ".join(f"{name} (pid {pid})" for pid, name in holders)
        fixes = [_KNOWN_HOLDERS[n] for _p, n in holders if n in _KNOWN_HOLDERS]
        fix = fixes[0] if fixes else f"stop it (kill {holders[0][0]})"
        return [Finding("CORE2 board", "FAIL", f"{port} is held by {who}: it takes the board's bytes and "
                                               f"rosserial cannot sync; fix: {fix}, then retry")]
    tried = [probe_fn(port, baud, timeout_s)]
    if tried[0].error:
        return [Finding("CORE2 board", "FAIL", f"cannot open {port} at {baud} baud: {tried[0].error}")]
    if not tried[0].answered:
        for other in CANDIDATE_BAUDS:
            if other != baud:
                tried.append(probe_fn(port, other, timeout_s))
                if tried[-1].answered:
                    break
    good = tried[-1]
    if not good.answered:
        bauds = ", ".join(str(r.baud) for r in tried)
        return [Finding("CORE2 board", "FAIL", f"no rosserial or Micro XRCE-DDS answer at {bauds} baud ({timeout_s:g} s each); fix: "
                                               "check the CORE2 is powered and flashed with the ROSbot firmware "
                                               "(reset it), and that the cable is on the Tinker Board's UART")]
    out = []
    if good.baud != baud:
        out.append(Finding("CORE2 board", "FAIL", f"no answer at {baud} baud, but the board answers at {good.baud}; "
                                                  f"fix: serial_baud: {good.baud} in the robot file "
                                                  f"(or --baud {good.baud})"))
    if not good.synced and good.xrce:
        out.append(Finding("XRCE session", "FAIL",
                           f"a micro-ROS board pings at {good.baud} baud ({good.xrce_messages} messages) but did not "
                           f"create its entities within the probe; fix: reset the CORE2 and probe again (it resets "
                           f"itself after 30 unanswered pings), or a longer --probe-timeout"))
        return out
    if not good.synced:
        out.append(Finding("rosserial sync", "FAIL",
                           f"Unable to sync: the board answers at {good.baud} baud ({good.frames} frames) but never "
                           f"completes the topic negotiation (no cmd_vel subscriber in {len(good.infos)} "
                           "announcements); fix: stop anything else using the port, reset the CORE2, reflash "
                           "the stock firmware if it persists"))
        return out
    if good.xrce:
        return out + _xrce_findings(good, baud)
    if good.baud == baud:
        out.append(Finding("CORE2 board", "ok", f"synced at {baud} baud, {len(good.infos)} endpoints announced"))
    out.append(Finding("firmware", "ok", identify_firmware(good.infos)))
    out += _battery_findings(good.infos)
    return out


def _xrce_findings(good: ProbeResult, baud: int) -> list[Finding]:
    """A micro-ROS board: its session, and the robot file setting the stack needs for it."""
    out = []
    if good.baud == baud:
        out.append(Finding("CORE2 board", "ok", f"Micro XRCE-DDS session at {baud} baud, "
                                                f"{good.xrce_endpoints} endpoints created"))
    node = good.xrce_node or "unnamed node"
    out.append(Finding("firmware", "ok", f"micro-ROS (ROS 2) firmware, node {node} (husarion/rosbot_ros2_firmware "
                                         f"0.x); the robot file needs firmware: \"{mf.MICRO_ROS}\""))
    return out


def _battery_findings(infos: list[rm.TopicInfo]) -> list[Finding]:
    for info in infos:
        if info.message_type == rm.BatteryState.TYPE and info.md5sum != rm.BatteryState.MD5:
            old = info.md5sum == rm.BatteryState.MD5_ALT
            what = "the pre-Noetic BatteryState" if old else "an unknown BatteryState"
            return [Finding("battery md5", "WARN",
                            f"{resolve_name(info.topic_name)} is announced as {what} (md5 {info.md5sum}); pmpc "
                            f"accepts it, but a ROS Noetic host's rosserial_python refuses the topic (\"Creation of "
                            f"publisher failed: Checksum does not match\"); fix for "
                            f"Noetic: rebuild the firmware with Noetic's sensor_msgs (md5 {rm.BatteryState.MD5})")]
    return []
