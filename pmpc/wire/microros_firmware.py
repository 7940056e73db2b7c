"""What the micro-ROS CORE2 firmware creates over Micro XRCE-DDS, as pure data.

Read from husarion/rosbot_ros2_firmware (commit 2f0351a, firmware 0.x for
ROS 2 Humble): ``include/main.hpp`` (node ``rosbot_ros2_firmware``, topic
names), ``src/microros.cpp`` (``microros_init``: the order entities are
created in and their QoS: ``rclc_*_init_best_effort`` is the sensor-data
profile, best effort, keep last 5; ``rclc_*_init_default`` is reliable, keep
last 10), ``src/main.cpp`` (a 10 ms timer: ``_motors_response`` every 5th
tick, battery every 40th; ranges on a 200 ms timer; the agent is pinged every
2 s with 5 attempts of 200 ms and the board resets itself when none answers;
at boot it pings up to 30 times and then resets), ``include/wheels.hpp`` and
``src/wheels.cpp`` (wheel order RR, RL, FR, FL in both ``_motors_cmd`` and
``_motors_response``; a command of 4 speeds in rad/s; NaN stops; 1 s
watchdog), ``src/ranges.cpp`` (frames ``fr_range``..., field of view 0.26
rad, 0.01-0.90 m, NaN outside), ``mbed_app.json`` (576000 baud).
rmw_microxrcedds (commit 3144202) turns a ROS name into the DDS topic
``rt`` + the fully qualified name and a type into ``pkg::msg::dds_::Type_``.

The parameter server and the ``/get_cpu_id`` service the firmware also
creates are not listed: the stack uses neither (see docs/firmware.md).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["MICRO_ROS", "NODE_NAME", "BAUD", "Endpoint", "ENDPOINTS", "WHEEL_ORDER", "WHEEL_JOINTS",
           "RANGE_NAMES", "RANGE_FRAMES", "dds_topic", "MOTORS_CMD", "MOTORS_RESPONSE", "WATCHDOG_MS",
           "PERIODS_MS", "RANGE_FOV_RAD", "RANGE_MIN_M", "RANGE_MAX_M", "PING_PERIOD_MS", "PING_ATTEMPTS",
           "PING_TIMEOUT_MS", "BOOT_PINGS"]

MICRO_ROS = "micro-ros-0.x"
NODE_NAME = "rosbot_ros2_firmware"
BAUD = 576000
MOTORS_CMD = "/_motors_cmd"
MOTORS_RESPONSE = "/_motors_response"
#: Index i of a wheel array is this wheel (``enum Motors`` in wheels.hpp).
WHEEL_ORDER = ("rr", "rl", "fr", "fl")
WHEEL_JOINTS = ("rr_wheel_joint", "rl_wheel_joint", "fr_wheel_joint", "fl_wheel_joint")
RANGE_NAMES = ("fr", "fl", "rr", "rl")
RANGE_FRAMES = ("fr_range", "fl_range", "rr_range", "rl_range")
RANGE_FOV_RAD, RANGE_MIN_M, RANGE_MAX_M = 0.26, 0.01, 0.90
WATCHDOG_MS = 1000
#: Publication periods (ms) of what the stack reads.
PERIODS_MS = {"motors_response": 50, "range": 200, "battery": 400}
PING_PERIOD_MS, PING_ATTEMPTS, PING_TIMEOUT_MS = 2000, 5, 200
BOOT_PINGS = 30

_SENSOR_DEPTH, _DEFAULT_DEPTH = 5, 10


@dataclass(frozen=True)
class Endpoint:
    """One publisher (``pub``) or subscription (``sub``) in the order ``microros_init`` creates it."""

    kind: str
    ros_name: str
    type_name: str
    reliable: bool

    @property
    def depth(self) -> int:
        return _DEFAULT_DEPTH if self.reliable else _SENSOR_DEPTH


def dds_topic(ros_name: str) -> str:
    """The DDS topic rmw_microxrcedds creates for a ROS name (``rt`` + the absolute name)."""
    return "rt" + (ros_name if ros_name.startswith("/") else "/" + ros_name)


_F32 = "std_msgs::msg::dds_::Float32MultiArray_"
_U32 = "std_msgs::msg::dds_::UInt32MultiArray_"
_BOOL = "std_msgs::msg::dds_::Bool_"
ENDPOINTS: tuple[Endpoint, ...] = (
    Endpoint("sub", MOTORS_CMD, _F32, False),
    Endpoint("pub", MOTORS_RESPONSE, "sensor_msgs::msg::dds_::JointState_", False),
    Endpoint("sub", "/cmd_ser", _U32, False),
    Endpoint("pub", "/_imu/data_raw", "sensor_msgs::msg::dds_::Imu_", False),
    Endpoint("pub", "/battery", "sensor_msgs::msg::dds_::BatteryState_", True),
    *(Endpoint("pub", f"/range/{k}", "sensor_msgs::msg::dds_::Range_", False) for k in RANGE_NAMES),
    Endpoint("pub", "/button/left", _BOOL, True),
    Endpoint("pub", "/button/right", _BOOL, True),
    Endpoint("sub", "/led/left", _BOOL, False),
    Endpoint("sub", "/led/right", _BOOL, False),
)
