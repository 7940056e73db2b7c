"""What the CORE2 firmware computes, independent of the serial session.

Odometry from encoder ticks (not from the true body motion: the onboard stack
sees exactly what a real board would report), the cmd_vel watchdog, the
configuration commands, and which topic falls due at which firmware tick.
Message objects are built here; framing and the rosserial session live in
:mod:`plant_sim.board`.

Facts carried over from the stock firmware (husarion/rosbot-firmware-new,
``src/main.cpp``): joint names ``front_left_wheel_hinge`` ...; joint_states
carries positions only, frame ``base_link``; pose frame ``odom`` (``rosbot``
in the June 2019 build); velocity is a bare Twist (no header); range frames
``range_fr`` ..., radiation type INFRARED, and all four published in the
order fr, fl, rr, rl with one stamp; the watchdog stops the drive when more
than ``watchdog_s`` has passed since the last cmd_vel (builds before 0.4.0,
like June 2019's, have no watchdog); config commands answer SUCCESS (0),
FAILURE (1) or COMMAND_NOT_FOUND (2). What differs between builds comes from
the robot file's ``firmware`` (:mod:`pmpc.wire.rosbot_firmware`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pmpc.wire import ros_msgs as rm
from pmpc.wire.rosbot_firmware import DEFAULT_FIRMWARE, PROFILES

from plant_sim.world import SimRobot, World

__all__ = ["JOINT_NAMES", "RANGE_ORDER", "PUBLISH_ORDER", "Firmware", "Odometry", "topic_periods_ms"]

JOINT_NAMES = ("front_left_wheel_hinge", "front_right_wheel_hinge",
               "rear_left_wheel_hinge", "rear_right_wheel_hinge")
RANGE_ORDER = ("fr", "fl", "rr", "rl")
#: Publication order within one firmware tick; ``pose`` last closes a lockstep period.
PUBLISH_ORDER = ("velocity", "joint_states", "range", "battery", "pose")
RATE_KEYS = ("velocity", "pose", "joint_states", "range", "battery")
_RANGE_KEYS = {key: f"range/{key}" for key in RANGE_ORDER}
_RANGE_FRAMES = {key: f"range_{key}" for key in RANGE_ORDER}


def topic_periods_ms(rates_hz: dict[str, float], tick_ms: int) -> dict[str, int]:
    """Publication period of each topic in ms, a whole number of firmware ticks."""
    out = {}
    for key in RATE_KEYS:
        hz = float(rates_hz[key])
        if hz <= 0:
            raise ValueError(f"rate of {key} must be positive")
        ticks = max(1, round(1000.0 / hz / tick_ms))
        out[key] = ticks * tick_ms
    return out


_last_stamp: list[Any] = [None, None]
_headers: dict[str, rm.Header] = {}


def _stamp(t_ms: int) -> rm.Time:
    """The stamp for ``t_ms``; every board stamps the same instant, so one object serves all."""
    if _last_stamp[0] != t_ms:
        _last_stamp[0] = t_ms
        _last_stamp[1] = rm.Time(secs=t_ms // 1000, nsecs=(t_ms % 1000) * 1_000_000)
        _headers.clear()
    return _last_stamp[1]


def _header(t_ms: int, frame_id: str) -> rm.Header:
    """The header (seq 0, like the firmware) for ``t_ms`` and ``frame_id``, shared by all boards.

    Messages are built with ``trusted`` (no re-validation): every value here
    is computed by the simulator itself, and the bytes are the same as the
    validated constructor's (``tests/test_wire_rosserial_fastpath.py``).
    """
    stamp = _stamp(t_ms)
    head = _headers.get(frame_id)
    if head is None:
        head = _headers[frame_id] = rm.Header.trusted(stamp=stamp, frame_id=frame_id)
    return head


@dataclass
class Odometry:
    """Dead reckoning from tick counts, as the firmware's updateRosbotOdometry does."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    last_left: float = 0.0
    last_right: float = 0.0
    lin_vel: float = 0.0
    ang_vel: float = 0.0

    def update(self, left_m: float, right_m: float, track_m: float) -> tuple[float, float]:
        """Integrate wheel travel since the last call; returns (distance, yaw change)."""
        dl, dr = left_m - self.last_left, right_m - self.last_right
        self.last_left, self.last_right = left_m, right_m
        ds, dth = 0.5 * (dl + dr), (dr - dl) / track_m
        self.x += ds * math.cos(self.yaw + 0.5 * dth)
        self.y += ds * math.sin(self.yaw + 0.5 * dth)
        self.yaw += dth
        return ds, dth

    def reset(self, left_m: float, right_m: float) -> None:
        self.x = self.y = self.yaw = 0.0
        self.last_left, self.last_right = left_m, right_m


class Firmware:
    """One board's firmware logic over one simulated robot.

    ``tick(t_ms)`` runs once per firmware loop (after the world's PID tick)
    and returns the ``(topic_key, message)`` pairs due at ``t_ms`` in
    publication order; ``range`` expands to the four sensors.
    """

    def __init__(self, robot: SimRobot, world: World, joint_states_on: bool = False):
        self.robot = robot
        self.world = world
        cfg = robot.cfg
        self.cfg = cfg
        self.tick_ms = world.pid_period_ms
        self.periods = topic_periods_ms(cfg.rates_hz, self.tick_ms)
        self._cycle_ms = math.lcm(*self.periods.values())
        self._due_by_phase: dict[int, tuple[str, ...]] = {}
        # The micro-ROS firmware shares 0.13's drive, ramp and watchdog (RosbotDrive).
        self.profile = PROFILES.get(getattr(cfg, "firmware", DEFAULT_FIRMWARE), PROFILES[DEFAULT_FIRMWARE])
        self.joint_states_enabled = bool(joint_states_on or cfg.joint_states_default_on
                                         or self.profile.joint_states_always_on)
        self.watchdog_enabled = self.profile.has_watchdog
        self._pose_frame = self.profile.pose_frame
        self.watchdog_ms = int(round(float(cfg.watchdog_s) * 1000))
        self.last_cmd_ms = 0
        self.watchdog_tripped = False
        self.watchdog_trips = 0
        self.command = (robot.drive.left.target + robot.drive.right.target) / 2.0, 0.0
        self.odom = Odometry()
        # The robots may start rolling: report that speed until the first velocity period.
        self.odom.lin_vel = float(robot.drive.surface_speed)
        self._r = float(cfg.wheel_diameter_m) / 2.0
        self._track = float(cfg.track_width_m)
        self._vel_dist = 0.0
        self._vel_yaw = 0.0
        self._vel_ms = 0
        self.last_ranges: dict[str, float] = {}

    # -- inputs ------------------------------------------------------------
    def cmd_vel(self, t_ms: int, linear_x: float, angular_z: float) -> None:
        """A Twist arrived: set the drive and re-arm the watchdog (firmware velocityCallback)."""
        if not (math.isfinite(linear_x) and math.isfinite(angular_z)):
            return
        self.robot.drive.twist(linear_x, angular_z)
        self.command = (linear_x, angular_z)
        self.last_cmd_ms = t_ms
        self.watchdog_tripped = False

    def configure(self, command: str, data: str) -> rm.ConfigurationResponse:
        """The ``config`` service: the commands the onboard stack may use."""
        ok, fail = rm.ConfigurationResponse.SUCCESS, rm.ConfigurationResponse.FAILURE
        flag = _parse_flag(data)
        if command == "EJSM":
            if flag is None:
                return rm.ConfigurationResponse(result=fail)
            self.joint_states_enabled = flag
            return rm.ConfigurationResponse(result=ok)
        if command == "EWCH":
            if flag is None:
                return rm.ConfigurationResponse(result=fail)
            self.watchdog_enabled = flag
            return rm.ConfigurationResponse(result=ok)
        if command == "RODOM":
            self.odom.reset(self._left_m(), self._right_m())
            return rm.ConfigurationResponse(result=ok)
        if command in ("SLED", "EIMU", "EDSE", "RIMU", "SANI", "ETFM", "SMAD"):
            return rm.ConfigurationResponse(result=ok)
        return rm.ConfigurationResponse(result=rm.ConfigurationResponse.COMMAND_NOT_FOUND)

    # -- the loop ----------------------------------------------------------
    def _left_m(self) -> float:
        return self.robot.drive.left.angle_measured * self._r

    def _right_m(self) -> float:
        return self.robot.drive.right.angle_measured * self._r

    def tick(self, t_ms: int) -> list[tuple[str, Any]]:
        """Watchdog, odometry, then every message due at ``t_ms`` (publication order)."""
        self._watchdog(t_ms)
        ds, dth = self.odom.update(self._left_m(), self._right_m(), self._track)
        self._vel_dist += ds
        self._vel_yaw += dth
        out: list[tuple[str, Any]] = []
        for key in self._due_keys(t_ms):
            out.extend(self._messages(key, t_ms, self._velocity))
        return out

    def snapshot(self, t_ms: int) -> list[tuple[str, Any]]:
        """Every topic's current value stamped ``t_ms``, without advancing anything.

        What the board sends as soon as a host is synced (see
        :mod:`plant_sim.board`): velocity is the last one computed, not a new
        average, so the next regular period is unchanged.
        """
        out: list[tuple[str, Any]] = []
        for key in PUBLISH_ORDER:
            out.extend(self._messages(key, t_ms, self._last_velocity))
        return out

    def _last_velocity(self, t_ms: int) -> Any:  # noqa: ARG002 (the velocity callbacks' signature)
        o = self.odom
        return rm.Twist.trusted(linear=rm.Vector3.trusted(x=o.lin_vel), angular=rm.Vector3.trusted(z=o.ang_vel))

    def _messages(self, key: str, t_ms: int, velocity) -> list[tuple[str, Any]]:
        """The message(s) of publishing group ``key`` at ``t_ms`` (``velocity`` makes that one)."""
        if key == "velocity":
            return [(key, velocity(t_ms))]
        if key == "joint_states":
            return [(key, self._joint_states(t_ms))] if self.joint_states_enabled else []
        if key == "range":
            return list(self._ranges(t_ms))
        if key == "battery":
            return [(key, self._battery(t_ms))]
        return [(key, self._pose(t_ms))]

    def _due_keys(self, t_ms: int) -> tuple[str, ...]:
        """Topics due at ``t_ms`` in publication order (the pattern repeats every LCM of the periods)."""
        phase = t_ms % self._cycle_ms
        keys = self._due_by_phase.get(phase)
        if keys is None:
            keys = tuple(k for k in PUBLISH_ORDER if phase % self.periods[k] == 0)
            self._due_by_phase[phase] = keys
        return keys

    def _watchdog(self, t_ms: int) -> None:
        if not self.watchdog_enabled or self.watchdog_tripped:
            return
        if t_ms - self.last_cmd_ms > self.watchdog_ms:
            self.robot.drive.twist(0.0, 0.0)
            self.command = (0.0, 0.0)
            self.watchdog_tripped = True
            self.watchdog_trips += 1

    def _velocity(self, t_ms: int) -> rm.Twist:
        dt = (t_ms - self._vel_ms) / 1000.0
        if dt > 0:
            self.odom.lin_vel = self._vel_dist / dt
            self.odom.ang_vel = self._vel_yaw / dt
        self._vel_dist = self._vel_yaw = 0.0
        self._vel_ms = t_ms
        return rm.Twist.trusted(linear=rm.Vector3.trusted(x=self.odom.lin_vel),
                                angular=rm.Vector3.trusted(z=self.odom.ang_vel))

    def _joint_states(self, t_ms: int) -> rm.JointState:
        left = self.robot.drive.left.angle_measured
        right = self.robot.drive.right.angle_measured
        return rm.JointState.trusted(header=_header(t_ms, "base_link"),
                                     name=JOINT_NAMES, position=(left, right, left, right))

    def _ranges(self, t_ms: int) -> list[tuple[str, Any]]:
        out = []
        for key in RANGE_ORDER:
            sensor = self.robot.sensors.get(key)
            if sensor is None:
                continue
            value = sensor.read(self.world.space, self.robot.rng)
            self.last_ranges[key] = value
            m = sensor.mount
            out.append((_RANGE_KEYS[key], rm.Range.trusted(
                header=_header(t_ms, _RANGE_FRAMES[key]),
                radiation_type=rm.Range.INFRARED, field_of_view=m.fov_rad,
                min_range=m.min_m, max_range=m.max_m, range=value)))
        return out

    def _battery(self, t_ms: int) -> rm.BatteryState:
        return rm.BatteryState.trusted(
            header=_header(t_ms, ""), voltage=self.robot.drive.battery.voltage,
            power_supply_technology=rm.BatteryState.POWER_SUPPLY_TECHNOLOGY_LION, present=True)

    def _pose(self, t_ms: int) -> rm.PoseStamped:
        o = self.odom
        q = rm.Quaternion.trusted(z=math.sin(o.yaw / 2.0), w=math.cos(o.yaw / 2.0))
        return rm.PoseStamped.trusted(header=_header(t_ms, self._pose_frame),
                                      pose=rm.Pose.trusted(position=rm.Point.trusted(x=o.x, y=o.y),
                                                           orientation=q))


def _parse_flag(data: str) -> bool | None:
    """The firmware's ``sscanf("%d")``: a leading integer, 0 = off."""
    text = data.strip()
    digits = ""
    for i, ch in enumerate(text):
        if ch.isdigit() or (i == 0 and ch in "+-"):
            digits += ch
        else:
            break
    try:
        return int(digits) != 0
    except ValueError:
        return None
