"""What real ROSbot CORE2 firmware builds announce, written down from their sources.

An independent expectation for the tests: typed in from the firmware's
``src/main.cpp`` and the ros_lib headers of the rosserial-mbed revision it
pins, NOT derived from plant_sim's or pmpc.wire's tables (a mistake copied
into both would otherwise pass).

Sources read (github.com/husarion/rosbot-firmware-new):

- v0.13.1: commit b69213f ("v0.13.1 release - fixes", 2020-07-07),
  ``src/main.cpp`` main(): ``config_srv("config")`` advertised first, then
  subscribers ``cmd_vel``, ``cmd_ser``, then initBattery/Pose/Velocity/Range/
  JointState/Imu/ButtonPublisher. ``mbed_app.json`` sets baud 500000 and no
  rosserial buffer sizes, so rosserial-mbed's defaults apply:
  byq77/rosserial-mbed 29bc00c ``mbed_lib.json`` in/out_buffer_size 512.
- June 2019: commit 556cdd8 ("v0.1 fw release", 2019-06-19), ``src/main.cpp``
  main(): subscriber ``cmd_vel``, then ``/battery``, ``/pose``, ``velocity``,
  ``/range/fr`` ``/range/fl`` ``/range/rr`` ``/range/rl``, ``/joint_states``; no
  service. ``mbed_app.json``: baud 230400, in/out_buffer_size 768
  (rosserial-mbed 700a871).

Sources read (github.com/husarion/rosbot-stm32-firmware, the ROS 1 line's successor):

- 0.16.2: commit a37fec6 (tag 0.16.2, 2023), ``src/main.cpp`` main(): ``config_srv("config")``
  advertised first, subscribers ``cmd_vel``, ``cmd_ser``, then initBattery/Pose/Velocity/
  Range/JointState/Imu/ButtonPublisher; initImuPublisher: ``ros::Publisher("imu", &imu_msg)``
  with ``sensor_msgs::Imu`` (frame ``imu_link``); ``platformio.ini`` builds with
  ``-D ROS_NOETIC_MSGS=1`` (``include/sensor_msgs_noetic/BatteryState.h``: the Noetic md5)
  and ``-D JOINT_STATES_ENABLE=0``; buffers are rosserial-mbed's defaults (512), baud its
  CORE2 override: byq77/rosserial-mbed e300707 ``mbed_lib.json`` ``"baudrate": 525000``.
  sensor_msgs/Imu's md5 is ROS 1's generated one (common_msgs).

rosserial_client ``node_handle.h`` (rosserial-mbed 29bc00c): subscriber ids
``i + 100``, publisher ids ``i + 100 + MAX_SUBSCRIBERS`` (25); negotiateTopics
announces publishers (frame id = endpoint type: 0, or 2 for a service's
response side) with OUTPUT_SIZE, then subscribers (1, or 3 for a service's
request side) with INPUT_SIZE. ``ServiceServer``'s TopicInfo type is the
srv's ``getType()`` ("rosbot_ekf/Configuration" for both sides), md5 the
response's (pub side) and the request's (sub side).
"""

from __future__ import annotations

TWIST = ("geometry_msgs/Twist", "9f195f881246fdfa2798d1d3eebca84a")
POSE = ("geometry_msgs/PoseStamped", "d3812c3cbc69362b77dc0b19b345f8f5")
RANGE = ("sensor_msgs/Range", "c005c34273dc426c67a020a87bc24148")
JOINTS = ("sensor_msgs/JointState", "3066dcd76a6cfaef579bd0f34173e9fd")
BATTERY_PRE_NOETIC = ("sensor_msgs/BatteryState", "476f837fa6771f6e16e3bf4ef96f8770")
IMU = ("rosbot_ekf/Imu", "3d83bdcabfe2927ed38c36f102a9f646")      # include/rosbot_ekf/Imu.h
UINT8 = ("std_msgs/UInt8", "7c8164229e7d2c17eb95e9231617fdee")
BATTERY_NOETIC = ("sensor_msgs/BatteryState", "4ddae7f048e32fda22cac764685e3974")
SENSOR_IMU = ("sensor_msgs/Imu", "6a62c6daae103f4ff57a132d6f95cec2")
UINT32 = ("std_msgs/UInt32", "304a39449588c7f8ce2df6e8001c5fce")
CONFIG_RESP = ("rosbot_ekf/Configuration", "d26ad64e1f52355ee24245b602a171ba")  # include/rosbot_ekf/Configuration.h
CONFIG_REQ = ("rosbot_ekf/Configuration", "b116973260063b7b02b501a288810d3d")

# (TopicInfo frame id, topic_id, topic_name, message_type, md5sum, buffer_size), in announcement order.
V0_13_1 = [
    (2, 125, "config", *CONFIG_RESP, 512),
    (0, 126, "battery", *BATTERY_PRE_NOETIC, 512),
    (0, 127, "pose", *POSE, 512),
    (0, 128, "velocity", *TWIST, 512),
    (0, 129, "range/fr", *RANGE, 512),
    (0, 130, "range/fl", *RANGE, 512),
    (0, 131, "range/rr", *RANGE, 512),
    (0, 132, "range/rl", *RANGE, 512),
    (0, 133, "joint_states", *JOINTS, 512),
    (0, 134, "mpu9250", *IMU, 512),
    (0, 135, "buttons", *UINT8, 512),
    (3, 100, "config", *CONFIG_REQ, 512),
    (1, 101, "cmd_vel", *TWIST, 512),
    (1, 102, "cmd_ser", *UINT32, 512),
]

JUNE_2019 = [
    (0, 125, "/battery", *BATTERY_PRE_NOETIC, 768),
    (0, 126, "/pose", *POSE, 768),
    (0, 127, "velocity", *TWIST, 768),
    (0, 128, "/range/fr", *RANGE, 768),
    (0, 129, "/range/fl", *RANGE, 768),
    (0, 130, "/range/rr", *RANGE, 768),
    (0, 131, "/range/rl", *RANGE, 768),
    (0, 132, "/joint_states", *JOINTS, 768),
    (1, 100, "cmd_vel", *TWIST, 768),
]

#: v0.9.2 (6f8f24f, 2019-12-10): every name with a leading slash, buffers 768 (its mbed_app.json).
ALL_SLASHED = [
    (2, 125, "/config", *CONFIG_RESP, 768),
    (0, 126, "/battery", *BATTERY_PRE_NOETIC, 768),
    (0, 127, "/pose", *POSE, 768),
    (0, 128, "/velocity", *TWIST, 768),
    (0, 129, "/range/fr", *RANGE, 768),
    (0, 130, "/range/fl", *RANGE, 768),
    (0, 131, "/range/rr", *RANGE, 768),
    (0, 132, "/range/rl", *RANGE, 768),
    (0, 133, "/joint_states", *JOINTS, 768),
    (0, 134, "/mpu9250", *IMU, 768),
    (0, 135, "/buttons", *UINT8, 768),
    (3, 100, "/config", *CONFIG_REQ, 768),
    (1, 101, "/cmd_vel", *TWIST, 768),
]

#: 0.16.2 (a37fec6): 0.13.1's names, the IMU as ``imu`` (sensor_msgs/Imu), the Noetic BatteryState.
V0_16_2 = [
    (2, 125, "config", *CONFIG_RESP, 512),
    (0, 126, "battery", *BATTERY_NOETIC, 512),
    (0, 127, "pose", *POSE, 512),
    (0, 128, "velocity", *TWIST, 512),
    (0, 129, "range/fr", *RANGE, 512),
    (0, 130, "range/fl", *RANGE, 512),
    (0, 131, "range/rr", *RANGE, 512),
    (0, 132, "range/rl", *RANGE, 512),
    (0, 133, "joint_states", *JOINTS, 512),
    (0, 134, "imu", *SENSOR_IMU, 512),
    (0, 135, "buttons", *UINT8, 512),
    (3, 100, "config", *CONFIG_REQ, 512),
    (1, 101, "cmd_vel", *TWIST, 512),
    (1, 102, "cmd_ser", *UINT32, 512),
]
V0_16_2_BAUD = 525000

FIRMWARES = {"0.13.1": V0_13_1, "0.16.2": V0_16_2, "June 2019": JUNE_2019, "all slashed (0.9.2)": ALL_SLASHED}
