"""What each ROSbot CORE2 firmware announces over rosserial, and telling them apart.

The firmware registers its endpoints in ``main()`` and rosserial_client's
``negotiateTopics()`` announces them: every publisher in registration order
(a service server's response side is a publisher), then every subscriber (a
service server's request side is a subscriber). Publisher ids start at 125,
subscriber ids at 100. ``buffer_size`` is the node handle's OUTPUT_SIZE for
publishers and INPUT_SIZE for subscribers.

Profiles (read from husarion/rosbot-firmware-new and the rosserial-mbed
revision each one pins; the simulator announces exactly these, the doctor
recognises them):

- ``0.13``: v0.13.1 (b69213f, July 2020). Relative names everywhere; service
  ``config``; subscribers ``cmd_vel``, ``cmd_ser``; IMU on ``mpu9250``;
  buffers 512 (rosserial-mbed's default, not overridden); 500000 baud.
- ``2019-06``: v0.1.0 (556cdd8, 19 June 2019). ``/battery``, ``/pose``,
  ``/range/..``, ``/joint_states`` with a slash, ``velocity`` and ``cmd_vel``
  without; no service, no IMU, no buttons; buffers 768; 230400 baud.

- ``0.16``: 0.16.2 (a37fec6, April 2023), the last ROS 1 release, from
  husarion/rosbot-stm32-firmware (rosbot-firmware-new's successor): 0.13's
  names and order except the IMU, ``imu`` as ``sensor_msgs/Imu`` (frame
  ``imu_link``); its release builds set ``ROS_NOETIC_MSGS=1`` (BatteryState
  announced and sent in the Noetic layout) and ``JOINT_STATES_ENABLE=0``
  (joint_states off until ``EJSM 1``); buffers 512; 525000 baud
  (byq77/rosserial-mbed e300707 ``mbed_lib.json``: the CORE2 override).
- ``0.9``: v0.9.2 (6f8f24f, December 2019), the last build with a leading
  slash on every name (``/cmd_vel``, ``/config``, ``/mpu9250``, ...); like
  0.13 but no ``cmd_ser``; buffers 768; 500000 baud. (Its main loop publishes
  pose every 60 ms, which no 0.1 s lockstep period divides: a robot file
  for it in lockstep must round that rate.)

Pure data and functions (sans-IO): used by :mod:`plant_sim.board` and
``pmpc doctor``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

from pmpc.wire import ros_msgs as rm
from pmpc.wire.microros_firmware import MICRO_ROS
from pmpc.wire.ros_names import resolve_name

__all__ = ["Announced", "FirmwareProfile", "PROFILES", "FIRMWARES", "DEFAULT_FIRMWARE", "identify_firmware",
           "IMU_TYPE", "IMU_MD5", "UINT8_TYPE", "UINT8_MD5", "UINT32_TYPE", "UINT32_MD5", "SENSOR_IMU_TYPE",
           "SENSOR_IMU_MD5"]

#: Types the firmware announces that the host never decodes (type, md5 from the firmware's ros_lib).
IMU_TYPE, IMU_MD5 = "rosbot_ekf/Imu", "3d83bdcabfe2927ed38c36f102a9f646"
UINT8_TYPE, UINT8_MD5 = "std_msgs/UInt8", "7c8164229e7d2c17eb95e9231617fdee"
UINT32_TYPE, UINT32_MD5 = "std_msgs/UInt32", "304a39449588c7f8ce2df6e8001c5fce"
SENSOR_IMU_TYPE, SENSOR_IMU_MD5 = "sensor_msgs/Imu", "6a62c6daae103f4ff57a132d6f95cec2"


@dataclass(frozen=True)
class Announced:
    """One endpoint as the firmware registers it.

    ``key`` is the simulator's name for it (``None``: announced only, never
    published by the emulation); ``kind`` is ``publisher``, ``subscriber`` or
    ``service`` (a service yields two TopicInfos).
    """

    kind: str
    name: str
    key: str | None
    message_type: str
    md5: str


@dataclass(frozen=True)
class FirmwareProfile:
    """The facts of one firmware build that a host can see on the wire, and its behaviour."""

    name: str
    version: str
    commit: str
    #: Registration order of the publishers (service response sides included, in place).
    publishers: tuple[Announced, ...]
    #: Registration order of the subscribers (service request sides included, in place).
    subscribers: tuple[Announced, ...]
    input_size: int
    output_size: int
    baud: int
    has_config_service: bool
    joint_states_always_on: bool
    has_watchdog: bool
    pose_frame: str

    def names(self) -> frozenset[str]:
        """Every announced name, resolved in the root namespace."""
        return frozenset(resolve_name(a.name) for a in (*self.publishers, *self.subscribers))


def _pub(name: str, key: str | None, cls: type[rm.RosMessage] | None = None, mtype: str = "", md5: str = "",
         ) -> Announced:
    if cls is not None:
        mtype, md5 = cls.TYPE, (rm.BatteryState.MD5_ALT if cls is rm.BatteryState else cls.MD5)
    return Announced("publisher", name, key, mtype, md5)


def _service(name: str, side: str) -> Announced:
    cls = rm.ConfigurationResponse if side == "publisher" else rm.ConfigurationRequest
    return Announced(f"service_{side}", name, "config", rm.CONFIGURATION_SERVICE, cls.MD5)


def _ranges(prefix: str) -> tuple[Announced, ...]:
    return tuple(_pub(f"{prefix}range/{k}", f"range/{k}", rm.Range) for k in ("fr", "fl", "rr", "rl"))


# BatteryState: the firmware's ros_lib predates Noetic, so it announces the old md5 (MD5_ALT).
_V0_13 = FirmwareProfile(
    name="0.13", version="0.13.1", commit="b69213f",
    publishers=(
        _service("config", "publisher"),
        _pub("battery", "battery", rm.BatteryState),
        _pub("pose", "pose", rm.PoseStamped),
        _pub("velocity", "velocity", rm.Twist),
        *_ranges(""),
        _pub("joint_states", "joint_states", rm.JointState),
        _pub("mpu9250", None, mtype=IMU_TYPE, md5=IMU_MD5),
        _pub("buttons", None, mtype=UINT8_TYPE, md5=UINT8_MD5),
    ),
    subscribers=(
        _service("config", "subscriber"),
        Announced("subscriber", "cmd_vel", "cmd_vel", rm.Twist.TYPE, rm.Twist.MD5),
        Announced("subscriber", "cmd_ser", None, UINT32_TYPE, UINT32_MD5),
    ),
    input_size=512, output_size=512, baud=500000,
    has_config_service=True, joint_states_always_on=False, has_watchdog=True, pose_frame="odom",
)

_V2019_06 = FirmwareProfile(
    name="2019-06", version="0.1.0", commit="556cdd8",
    publishers=(
        _pub("/battery", "battery", rm.BatteryState),
        _pub("/pose", "pose", rm.PoseStamped),
        _pub("velocity", "velocity", rm.Twist),
        *_ranges("/"),
        _pub("/joint_states", "joint_states", rm.JointState),
    ),
    subscribers=(Announced("subscriber", "cmd_vel", "cmd_vel", rm.Twist.TYPE, rm.Twist.MD5),),
    input_size=768, output_size=768, baud=230400,
    has_config_service=False, joint_states_always_on=True, has_watchdog=False, pose_frame="rosbot",
)

_V0_9 = FirmwareProfile(
    name="0.9", version="0.9.2", commit="6f8f24f",
    publishers=(
        _service("/config", "publisher"),
        _pub("/battery", "battery", rm.BatteryState),
        _pub("/pose", "pose", rm.PoseStamped),
        _pub("/velocity", "velocity", rm.Twist),
        *_ranges("/"),
        _pub("/joint_states", "joint_states", rm.JointState),
        _pub("/mpu9250", None, mtype=IMU_TYPE, md5=IMU_MD5),
        _pub("/buttons", None, mtype=UINT8_TYPE, md5=UINT8_MD5),
    ),
    subscribers=(
        _service("/config", "subscriber"),
        Announced("subscriber", "/cmd_vel", "cmd_vel", rm.Twist.TYPE, rm.Twist.MD5),
    ),
    input_size=768, output_size=768, baud=500000,
    has_config_service=True, joint_states_always_on=False, has_watchdog=True, pose_frame="odom",
)

_V0_16 = FirmwareProfile(
    name="0.16", version="0.16.2", commit="a37fec6",
    publishers=(
        _service("config", "publisher"),
        Announced("publisher", "battery", "battery", rm.BatteryState.TYPE, rm.BatteryState.MD5),
        _pub("pose", "pose", rm.PoseStamped),
        _pub("velocity", "velocity", rm.Twist),
        *_ranges(""),
        _pub("joint_states", "joint_states", rm.JointState),
        _pub("imu", None, mtype=SENSOR_IMU_TYPE, md5=SENSOR_IMU_MD5),
        _pub("buttons", None, mtype=UINT8_TYPE, md5=UINT8_MD5),
    ),
    subscribers=_V0_13.subscribers,
    input_size=512, output_size=512, baud=525000,
    has_config_service=True, joint_states_always_on=False, has_watchdog=True, pose_frame="odom",
)

PROFILES: dict[str, FirmwareProfile] = {p.name: p for p in (_V0_13, _V2019_06, _V0_9, _V0_16)}
#: Every firmware a robot file may name: the rosserial builds and the micro-ROS one.
FIRMWARES = tuple(PROFILES) + (MICRO_ROS,)
DEFAULT_FIRMWARE = "0.13"


def identify_firmware(infos: Iterable[rm.TopicInfo]) -> str:
    """A human label for the firmware that announced ``infos`` (TopicInfos, any order).

    Told from the names' spelling and the endpoints present, which changed
    between releases: v0.1 mixed slashes and had no ``config``; v0.2-v0.3
    slashed everything and published ``/imu``; v0.4-v0.9 ``/mpu9250``;
    v0.10 dropped the slashes; v0.11 added ``cmd_ser``.
    """
    raw = {i.topic_name for i in infos}
    names = {resolve_name(n) for n in raw}
    if not names:
        return "unknown (it announced nothing)"
    relative = {n for n in raw if not n.startswith("/")}
    if "/config" not in names:
        if "velocity" in relative and "/pose" in raw:
            return "0.1.0 (June 2019: mixed names, no config service)"
        return "unknown (no config service; announces " + ", ".join(sorted(raw)) + ")"
    if relative == raw:
        if "/imu" in names:
            return "0.14-0.16 (rosbot-stm32-firmware: imu as sensor_msgs/Imu; 0.16.2 is the last ROS 1 release)"
        return "0.11 or later (0.13.1 is the stock release)" if "/cmd_ser" in names else "0.10"
    if not relative:
        if "/imu" in names:
            return "0.2-0.3 (June 2019, every name with a leading slash)"
        return "0.4-0.9 (2019, every name with a leading slash)"
    return "unknown (mixed names: " + ", ".join(sorted(raw)) + ")"
