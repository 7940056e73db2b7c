"""What the micro-ROS CORE2 firmware creates and publishes, typed in from its sources.

Independent of plant_sim and of pmpc.wire.microros_firmware: the tests compare the
emulated board's XRCE traffic with these, field by field.

Sources (read at these commits):
- husarion/rosbot_ros2_firmware 2f0351a: include/main.hpp (NODE_NAME "rosbot_ros2_firmware";
  IMU_TOPIC_NAME "_imu/data_raw", WHEELS_STATE_TOPIC_NAME "_motors_response",
  WHEELS_COMMAND_TOPIC_NAME "_motors_cmd", BATTERY_TOPIC_NAME "battery",
  SERVOS_COMMAND_TOPIC_NAME "cmd_ser"); src/microros.cpp (microros_init creates: the
  wheels command subscriber (best effort, Float32MultiArray), the wheels state publisher
  (best effort, JointState), the servo command subscriber (best effort, UInt32MultiArray),
  the IMU publisher (best effort), the battery publisher (default QoS = reliable), the
  range publishers "range/fr", "range/fl", "range/rr", "range/rl" (best effort), the
  buttons "button/left", "button/right" (default QoS, Bool), the LED subscribers
  "led/left", "led/right" (best effort, Bool)); src/main.cpp (a 10 ms timer:
  wheels state when spin_count % 5 == 0, battery when % 40 == 0; the range timer
  200 ms; reset after 30 failed boot pings); include/wheels.hpp (enum Motors:
  rr, rl, fr, fl; joint names "fl_wheel_joint"... stored by that index;
  speed_watchdog_interval 1000 ms); src/wheels.cpp (frame "wheels_state");
  include/ranges.hpp (frames "fr_range", "fl_range", "rr_range", "rl_range");
  src/ranges.cpp (INFRARED, field_of_view 0.26, min 0.01, max 0.90).
- micro-ROS/rmw_microxrcedds 3144202: utils.c (topic prefix "rt", type name
  namespace::dds_::Name_); rmw_publisher.c / rmw_subscription.c (bin creation,
  UXR_REPLACE | UXR_REUSE, READ_DATA on the best-effort input stream for best-effort
  subscriptions); rclc's best-effort profile is rmw_qos_profile_sensor_data (depth 5),
  the default one rmw_qos_profile_default (depth 10), both KEEP_LAST.
"""

NODE = "rosbot_ros2_firmware"
REPLACE_REUSE = 0x06

# (kind, DDS topic, DDS type, reliable, depth) in creation order
ENDPOINTS = (
    ("sub", "rt/_motors_cmd", "std_msgs::msg::dds_::Float32MultiArray_", False, 5),
    ("pub", "rt/_motors_response", "sensor_msgs::msg::dds_::JointState_", False, 5),
    ("sub", "rt/cmd_ser", "std_msgs::msg::dds_::UInt32MultiArray_", False, 5),
    ("pub", "rt/_imu/data_raw", "sensor_msgs::msg::dds_::Imu_", False, 5),
    ("pub", "rt/battery", "sensor_msgs::msg::dds_::BatteryState_", True, 10),
    ("pub", "rt/range/fr", "sensor_msgs::msg::dds_::Range_", False, 5),
    ("pub", "rt/range/fl", "sensor_msgs::msg::dds_::Range_", False, 5),
    ("pub", "rt/range/rr", "sensor_msgs::msg::dds_::Range_", False, 5),
    ("pub", "rt/range/rl", "sensor_msgs::msg::dds_::Range_", False, 5),
    ("pub", "rt/button/left", "std_msgs::msg::dds_::Bool_", True, 10),
    ("pub", "rt/button/right", "std_msgs::msg::dds_::Bool_", True, 10),
    ("sub", "rt/led/left", "std_msgs::msg::dds_::Bool_", False, 5),
    ("sub", "rt/led/right", "std_msgs::msg::dds_::Bool_", False, 5),
)
# messages per simulated second
RATES_HZ = {"rt/_motors_response": 20, "rt/range/fr": 5, "rt/range/fl": 5, "rt/range/rr": 5,
            "rt/range/rl": 5, "rt/battery": 2.5}
JOINT_NAMES = ("rr_wheel_joint", "rl_wheel_joint", "fr_wheel_joint", "fl_wheel_joint")
JOINT_FRAME = "wheels_state"
RANGE_FRAMES = {"rt/range/fr": "fr_range", "rt/range/fl": "fl_range", "rt/range/rr": "rr_range",
                "rt/range/rl": "rl_range"}
RANGE_FOV, RANGE_MIN, RANGE_MAX = 0.26, 0.01, 0.90
WATCHDOG_S = 1.0
BOOT_PINGS = 30
