"""ROS1 md5sums recomputed from the message definitions.

A board announces each topic with the md5 of its type; a wrong constant in
:mod:`pmpc.wire.ros_msgs` would make a real robot refuse (or us refuse it).
So the constants are checked against md5s recomputed here the way genmsg does
it (``compute_md5_text``): comments and blank lines dropped, constants first
as ``type NAME=value``, then fields as ``type name``, with a nested message
type replaced by its own md5 (array brackets dropped); a service's md5 is the
md5 of the request text followed directly by the response text.

The definitions are the upstream ``.msg``/``.srv`` texts (ros/common_msgs
noetic-devel and the commit before #140 for the pre-Noetic BatteryState,
ros/std_msgs, ros-drivers/rosserial rosserial_msgs, husarion/rosbot_ekf).
"""

from __future__ import annotations

import hashlib

import pytest

from pmpc.wire import ros_msgs as m

BUILTINS = {
    "bool", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64",
    "uint64", "float32", "float64", "string", "time", "duration", "byte", "char",
}

DEFS: dict[str, str] = {
    "std_msgs/Time": "time data\n",
    "std_msgs/Header": """\
# Standard metadata for higher-level stamped data types.
uint32 seq
#Two-integer timestamp that is expressed as:
time stamp
#Frame this data is associated with
string frame_id
""",
    "geometry_msgs/Vector3": """\
# This represents a vector in free space. 
# It is only meant to represent a direction. Therefore, it does not
# make sense to apply a translation to it (e.g., when applying a 
# generic rigid transformation to a Vector3, tf2 will only apply the
# rotation). If you want your data to be translatable too, use the
# geometry_msgs/Point message instead.

float64 x
float64 y
float64 z
""",
    "geometry_msgs/Point": """\
# This contains the position of a point in free space
float64 x
float64 y
float64 z
""",
    "geometry_msgs/Quaternion": """\
# This represents an orientation in free space in quaternion form.

float64 x
float64 y
float64 z
float64 w
""",
    "geometry_msgs/Pose": """\
# A representation of pose in free space, composed of position and orientation. 
Point position
Quaternion orientation
""",
    "geometry_msgs/Twist": """\
# This expresses velocity in free space broken into its linear and angular parts.
Vector3  linear
Vector3  angular
""",
    "geometry_msgs/PoseStamped": """\
# A Pose with reference coordinate frame and timestamp
Header header
Pose pose
""",
    "sensor_msgs/JointState": """\
# This is a message that holds data to describe the state of a set of torque controlled joints. 
#
# The state of each joint (revolute or prismatic) is defined by:
#  * the position of the joint (rad or m),
#  * the velocity of the joint (rad/s or m/s) and 
#  * the effort that is applied in the joint (Nm or N).
#
# Each joint is uniquely identified by its name
# The header specifies the time at which the joint states were recorded. All the joint states
# in one message have to be recorded at the same time.
#
# This message consists of a multiple arrays, one for each part of the joint state. 
# The goal is to make each of the fields optional. When e.g. your joints have no
# effort associated with them, you can leave the effort array empty. 
#
# All arrays in this message should have the same size, or be empty.
# This is the only way to uniquely associate the joint name with the correct
# states.


Header header

string[] name
float64[] position
float64[] velocity
float64[] effort
""",
    "sensor_msgs/Range": """\
# Single range reading from an active ranger that emits energy and reports
# one range reading that is valid along an arc at the distance measured. 
# This message is  not appropriate for laser scanners. See the LaserScan
# message if you are working with a laser scanner.

# This message also can represent a fixed-distance (binary) ranger.  This
# sensor will have min_range===max_range===distance of detection.
# These sensors follow REP 117 and will output -Inf if the object is detected
# and +Inf if the object is outside of the detection range.

Header header           # timestamp in the header is the time the ranger
                        # returned the distance reading

# Radiation type enums
# If you want a value added to this list, send an email to the ros-users list
uint8 ULTRASOUND=0
uint8 INFRARED=1

uint8 radiation_type    # the type of radiation used by the sensor
                        # (sound, IR, etc) [enum]

float32 field_of_view   # the size of the arc that the distance reading is
                        # valid for [rad]
                        # the object causing the range reading may have
                        # been anywhere within -field_of_view/2 and
                        # field_of_view/2 at the measured range. 
                        # 0 angle corresponds to the x-axis of the sensor.

float32 min_range       # minimum range value [m]
float32 max_range       # maximum range value [m]
                        # Fixed distance rangers require min_range==max_range

float32 range           # range data [m]
                        # (Note: values < range_min or > range_max
                        # should be discarded)
                        # Fixed distance rangers only output -Inf or +Inf.
                        # -Inf represents a detection within fixed distance.
                        # (Detection too close to the sensor to quantify)
                        # +Inf represents no detection within the fixed distance.
                        # (Object out of range)
""",
    "sensor_msgs/BatteryState": """\

# Constants are chosen to match the enums in the linux kernel
# defined in include/linux/power_supply.h as of version 3.7
# The one difference is for style reasons the constants are
# all uppercase not mixed case.

# Power supply status constants
uint8 POWER_SUPPLY_STATUS_UNKNOWN = 0
uint8 POWER_SUPPLY_STATUS_CHARGING = 1
uint8 POWER_SUPPLY_STATUS_DISCHARGING = 2
uint8 POWER_SUPPLY_STATUS_NOT_CHARGING = 3
uint8 POWER_SUPPLY_STATUS_FULL = 4

# Power supply health constants
uint8 POWER_SUPPLY_HEALTH_UNKNOWN = 0
uint8 POWER_SUPPLY_HEALTH_GOOD = 1
uint8 POWER_SUPPLY_HEALTH_OVERHEAT = 2
uint8 POWER_SUPPLY_HEALTH_DEAD = 3
uint8 POWER_SUPPLY_HEALTH_OVERVOLTAGE = 4
uint8 POWER_SUPPLY_HEALTH_UNSPEC_FAILURE = 5
uint8 POWER_SUPPLY_HEALTH_COLD = 6
uint8 POWER_SUPPLY_HEALTH_WATCHDOG_TIMER_EXPIRE = 7
uint8 POWER_SUPPLY_HEALTH_SAFETY_TIMER_EXPIRE = 8

# Power supply technology (chemistry) constants
uint8 POWER_SUPPLY_TECHNOLOGY_UNKNOWN = 0
uint8 POWER_SUPPLY_TECHNOLOGY_NIMH = 1
uint8 POWER_SUPPLY_TECHNOLOGY_LION = 2
uint8 POWER_SUPPLY_TECHNOLOGY_LIPO = 3
uint8 POWER_SUPPLY_TECHNOLOGY_LIFE = 4
uint8 POWER_SUPPLY_TECHNOLOGY_NICD = 5
uint8 POWER_SUPPLY_TECHNOLOGY_LIMN = 6

Header  header
float32 voltage          # Voltage in Volts (Mandatory)
float32 temperature      # Temperature in Degrees Celsius (If unmeasured NaN)
float32 current          # Negative when discharging (A)  (If unmeasured NaN)
float32 charge           # Current charge in Ah  (If unmeasured NaN)
float32 capacity         # Capacity in Ah (last full capacity)  (If unmeasured NaN)
float32 design_capacity  # Capacity in Ah (design capacity)  (If unmeasured NaN)
float32 percentage       # Charge percentage on 0 to 1 range  (If unmeasured NaN)
uint8   power_supply_status     # The charging status as reported. Values defined above
uint8   power_supply_health     # The battery health metric. Values defined above
uint8   power_supply_technology # The battery chemistry. Values defined above
bool    present          # True if the battery is present

float32[] cell_voltage   # An array of individual cell voltages for each cell in the pack
                         # If individual voltages unknown but number of cells known set each to NaN
float32[] cell_temperature  # An array of individual cell temperatures for each cell in the pack
                            # If individual temperatures unknown but number of cells known set each to NaN
string location          # The location into which the battery is inserted. (slot number or plug)
string serial_number     # The best approximation of the battery serial number
""",
    "sensor_msgs/BatteryState@legacy": """\

# Constants are chosen to match the enums in the linux kernel
# defined in include/linux/power_supply.h as of version 3.7
# The one difference is for style reasons the constants are
# all uppercase not mixed case.

# Power supply status constants
uint8 POWER_SUPPLY_STATUS_UNKNOWN = 0
uint8 POWER_SUPPLY_STATUS_CHARGING = 1
uint8 POWER_SUPPLY_STATUS_DISCHARGING = 2
uint8 POWER_SUPPLY_STATUS_NOT_CHARGING = 3
uint8 POWER_SUPPLY_STATUS_FULL = 4

# Power supply health constants
uint8 POWER_SUPPLY_HEALTH_UNKNOWN = 0
uint8 POWER_SUPPLY_HEALTH_GOOD = 1
uint8 POWER_SUPPLY_HEALTH_OVERHEAT = 2
uint8 POWER_SUPPLY_HEALTH_DEAD = 3
uint8 POWER_SUPPLY_HEALTH_OVERVOLTAGE = 4
uint8 POWER_SUPPLY_HEALTH_UNSPEC_FAILURE = 5
uint8 POWER_SUPPLY_HEALTH_COLD = 6
uint8 POWER_SUPPLY_HEALTH_WATCHDOG_TIMER_EXPIRE = 7
uint8 POWER_SUPPLY_HEALTH_SAFETY_TIMER_EXPIRE = 8

# Power supply technology (chemistry) constants
uint8 POWER_SUPPLY_TECHNOLOGY_UNKNOWN = 0
uint8 POWER_SUPPLY_TECHNOLOGY_NIMH = 1
uint8 POWER_SUPPLY_TECHNOLOGY_LION = 2
uint8 POWER_SUPPLY_TECHNOLOGY_LIPO = 3
uint8 POWER_SUPPLY_TECHNOLOGY_LIFE = 4
uint8 POWER_SUPPLY_TECHNOLOGY_NICD = 5
uint8 POWER_SUPPLY_TECHNOLOGY_LIMN = 6

Header  header
float32 voltage          # Voltage in Volts (Mandatory)
float32 current          # Negative when discharging (A)  (If unmeasured NaN)
float32 charge           # Current charge in Ah  (If unmeasured NaN)
float32 capacity         # Capacity in Ah (last full capacity)  (If unmeasured NaN)
float32 design_capacity  # Capacity in Ah (design capacity)  (If unmeasured NaN)
float32 percentage       # Charge percentage on 0 to 1 range  (If unmeasured NaN)
uint8   power_supply_status     # The charging status as reported. Values defined above
uint8   power_supply_health     # The battery health metric. Values defined above
uint8   power_supply_technology # The battery chemistry. Values defined above
bool    present          # True if the battery is present

float32[] cell_voltage   # An array of individual cell voltages for each cell in the pack
                         # If individual voltages unknown but number of cells known set each to NaN
string location          # The location into which the battery is inserted. (slot number or plug)
string serial_number     # The best approximation of the battery serial number
""",
    "rosserial_msgs/TopicInfo": """\
# special topic_ids
uint16 ID_PUBLISHER=0
uint16 ID_SUBSCRIBER=1
uint16 ID_SERVICE_SERVER=2
uint16 ID_SERVICE_CLIENT=4
uint16 ID_PARAMETER_REQUEST=6
uint16 ID_LOG=7
uint16 ID_TIME=10
uint16 ID_TX_STOP=11

# The endpoint ID for this topic
uint16 topic_id

string topic_name
string message_type

# MD5 checksum for this message type
string md5sum

# size of the buffer message must fit in
int32 buffer_size
""",
    "rosserial_msgs/Log": """\

#ROS Logging Levels
uint8 ROSDEBUG=0
uint8 INFO=1
uint8 WARN=2
uint8 ERROR=3
uint8 FATAL=4

uint8 level
string msg
""",
}

CONFIGURATION_SRV = """\
string command
string data
---
string data
uint8 result
uint8 SUCCESS=0
uint8 FAILURE=1
uint8 COMMAND_NOT_FOUND=2
"""


def _resolve(type_name: str, package: str) -> str:
    if type_name == "Header":
        return "std_msgs/Header"
    return type_name if "/" in type_name else f"{package}/{type_name}"


def md5_text(definition: str, package: str, defs: dict[str, str] = DEFS) -> str:
    """genmsg's canonical text of one message definition."""
    constants: list[str] = []
    fields: list[str] = []
    for raw in definition.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        type_name, rest = line.split(None, 1)
        if "=" in rest:
            name, value = rest.split("=", 1)
            constants.append(f"{type_name} {name.strip()}={value.strip()}")
            continue
        base = type_name.split("[", 1)[0]
        if base in BUILTINS:
            fields.append(f"{type_name} {rest.strip()}")
        else:
            full = _resolve(base, package)
            fields.append(f"{ros_md5(full, defs)} {rest.strip()}")
    return "\n".join(constants + fields)


def ros_md5(type_name: str, defs: dict[str, str] = DEFS) -> str:
    """The md5sum ROS gives ``type_name`` (``pkg/Name`` key in ``defs``)."""
    package = type_name.split("/", 1)[0]
    text = md5_text(defs[type_name], package, defs)
    return hashlib.md5(text.encode()).hexdigest()


def srv_md5s(definition: str, package: str) -> tuple[str, str, str]:
    """(request md5, response md5, service md5) of a .srv text."""
    request, response = definition.split("\n---\n", 1)
    req_text, resp_text = md5_text(request, package), md5_text(response, package)
    digest = lambda t: hashlib.md5(t.encode()).hexdigest()  # noqa: E731
    return digest(req_text), digest(resp_text), digest(req_text + resp_text)


# --- the helper itself, against md5s published independently of this code ---

def test_helper_reproduces_known_upstream_md5s() -> None:
    # std_msgs/Bool is "bool data"; its md5 is famous (and equals
    # std_srvs/SetBoolRequest's), as is std_msgs/String's.
    assert ros_md5("x/Bool", {"x/Bool": "bool data"}) == "8b94c1b53db61fb6aed406028ad6332a"
    assert ros_md5("x/S", {"x/S": "string data"}) == "992ce8a1687cec8c8bd883ec73ca41d1"


def test_helper_puts_constants_first_and_strips_comments() -> None:
    text = md5_text("int32 a  # c\n# only a comment\nuint8 K = 3\n", "p")
    assert text == "uint8 K=3\nint32 a"


@pytest.mark.parametrize(
    "cls, key",
    [
        (m.Time, "std_msgs/Time"),
        (m.Header, "std_msgs/Header"),
        (m.Vector3, "geometry_msgs/Vector3"),
        (m.Point, "geometry_msgs/Point"),
        (m.Quaternion, "geometry_msgs/Quaternion"),
        (m.Pose, "geometry_msgs/Pose"),
        (m.Twist, "geometry_msgs/Twist"),
        (m.PoseStamped, "geometry_msgs/PoseStamped"),
        (m.JointState, "sensor_msgs/JointState"),
        (m.Range, "sensor_msgs/Range"),
        (m.BatteryState, "sensor_msgs/BatteryState"),
        (m.TopicInfo, "rosserial_msgs/TopicInfo"),
        (m.Log, "rosserial_msgs/Log"),
    ],
)
def test_md5_constant_matches_definition(cls: type[m.RosMessage], key: str) -> None:
    assert cls.MD5 == ros_md5(key)
    assert cls.TYPE == key


def test_battery_state_alt_md5_is_the_pre_noetic_definition() -> None:
    assert m.BatteryState.MD5_ALT == ros_md5("sensor_msgs/BatteryState@legacy")
    assert m.BatteryState.MD5_ALT != m.BatteryState.MD5


def test_md5s_stated_by_the_brief_and_firmware_headers() -> None:
    # Independent statements: the task brief and husarion's generated headers.
    assert m.Twist.MD5 == "9f195f881246fdfa2798d1d3eebca84a"
    assert m.PoseStamped.MD5 == "d3812c3cbc69362b77dc0b19b345f8f5"
    assert m.JointState.MD5 == "3066dcd76a6cfaef579bd0f34173e9fd"
    assert m.Range.MD5 == "c005c34273dc426c67a020a87bc24148"
    assert m.BatteryState.MD5_ALT == "476f837fa6771f6e16e3bf4ef96f8770"
    assert m.ConfigurationRequest.MD5 == "b116973260063b7b02b501a288810d3d"
    assert m.ConfigurationResponse.MD5 == "d26ad64e1f52355ee24245b602a171ba"


def test_configuration_service_md5s() -> None:
    req, resp, srv = srv_md5s(CONFIGURATION_SRV, "rosbot_ekf")
    assert m.ConfigurationRequest.MD5 == req
    assert m.ConfigurationResponse.MD5 == resp
    assert m.CONFIGURATION_SERVICE_MD5 == srv
    assert m.ConfigurationRequest.SERVICE == m.CONFIGURATION_SERVICE == "rosbot_ekf/Configuration"
