"""ROS1 message serialisation: known bytes, round trips, and hostile input."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pmpc.wire import ros_msgs as m
from tests.conftest import fuzz_examples

U32 = lambda n: struct.pack("<I", n)  # noqa: E731
S = lambda s: U32(len(s)) + s  # noqa: E731  (ROS1 string)
F64 = lambda x: struct.pack("<d", x)  # noqa: E731
F32 = lambda x: struct.pack("<f", x)  # noqa: E731

HEADER = m.Header(7, m.Time(1, 500), "odom")
HEADER_BYTES = U32(7) + U32(1) + U32(500) + S(b"odom")

KNOWN: list[tuple[m.RosMessage, bytes]] = [
    (m.Time(0x01020304, 5), bytes.fromhex("04030201") + bytes.fromhex("05000000")),
    (HEADER, HEADER_BYTES),
    (m.Twist(m.Vector3(0.5, 0, 0), m.Vector3(0, 0, 1.0)), F64(0.5) + F64(0) * 4 + F64(1.0)),
    (
        m.PoseStamped(HEADER, m.Pose(m.Point(1.0, 2.0, 0.0), m.Quaternion(0, 0, 0, 1))),
        HEADER_BYTES + F64(1) + F64(2) + F64(0) + F64(0) * 3 + F64(1),
    ),
    (
        m.JointState(HEADER, ("fl", "fr"), (1.5, -2.0), (), (0.25,)),
        HEADER_BYTES + U32(2) + S(b"fl") + S(b"fr") + U32(2) + F64(1.5) + F64(-2.0) + U32(0) + U32(1) + F64(0.25),
    ),
    (
        m.Range(HEADER, m.Range.INFRARED, 0.5, 0.03125, 0.875, 0.25),
        HEADER_BYTES + b"\x01" + F32(0.5) + F32(0.03125) + F32(0.875) + F32(0.25),
    ),
    (
        m.TopicInfo(125, "battery", "sensor_msgs/BatteryState", "x" * 32, 512),
        b"\x7d\x00" + S(b"battery") + S(b"sensor_msgs/BatteryState") + S(b"x" * 32) + b"\x00\x02\x00\x00",
    ),
    (m.Log(m.Log.WARN, "hi"), b"\x02" + S(b"hi")),
    (m.ConfigurationRequest("EJSM", "1"), S(b"EJSM") + S(b"1")),
    (m.ConfigurationResponse("ok", 2), S(b"ok") + b"\x02"),
]

BATTERY = m.BatteryState(
    HEADER, voltage=11.5, temperature=25.0, current=-0.5, charge=1.0, capacity=2.0,
    design_capacity=2.5, percentage=0.75, power_supply_status=2, power_supply_health=1,
    power_supply_technology=2, present=True, cell_voltage=(3.75, 4.0), cell_temperature=(20.0,),
    location="slot", serial_number="sn",
)
_BAT_HEAD = HEADER_BYTES + F32(11.5)
_BAT_MID = (
    F32(-0.5) + F32(1.0) + F32(2.0) + F32(2.5) + F32(0.75) + b"\x02\x01\x02\x01"
    + U32(2) + F32(3.75) + F32(4.0)
)
_BAT_TAIL = S(b"slot") + S(b"sn")
BATTERY_NOETIC = _BAT_HEAD + F32(25.0) + _BAT_MID + U32(1) + F32(20.0) + _BAT_TAIL
BATTERY_LEGACY = _BAT_HEAD + _BAT_MID + _BAT_TAIL


@pytest.mark.parametrize("msg, data", KNOWN, ids=lambda x: type(x).__name__)
def test_known_bytes(msg: m.RosMessage, data: bytes) -> None:
    assert msg.serialize() == data
    assert type(msg).deserialize(data) == msg


@pytest.mark.parametrize("msg, data", KNOWN, ids=lambda x: type(x).__name__)
def test_truncated_and_trailing_rejected(msg: m.RosMessage, data: bytes) -> None:
    cls = type(msg)
    for cut in range(len(data)):
        with pytest.raises(m.DecodeError):
            cls.deserialize(data[:cut])
    with pytest.raises(m.DecodeError):
        cls.deserialize(data + b"\x00")


def test_battery_state_noetic_layout() -> None:
    assert BATTERY.serialize() == BATTERY_NOETIC
    assert BATTERY.serialize(m.BatteryState.MD5) == BATTERY_NOETIC
    assert m.BatteryState.deserialize(BATTERY_NOETIC, m.BatteryState.MD5) == BATTERY
    assert m.BatteryState.deserialize(BATTERY_NOETIC) == BATTERY


def test_battery_state_legacy_layout() -> None:
    assert BATTERY.serialize(m.BatteryState.MD5_ALT) == BATTERY_LEGACY
    for md5 in (m.BatteryState.MD5_ALT, None):
        got = m.BatteryState.deserialize(BATTERY_LEGACY, md5)
        assert math.isnan(got.temperature) and got.cell_temperature == ()
        assert got.voltage == 11.5 and got.cell_voltage == (3.75, 4.0) and got.serial_number == "sn"
    with pytest.raises(m.DecodeError):
        m.BatteryState.deserialize(BATTERY_LEGACY, m.BatteryState.MD5)
    with pytest.raises(ValueError):
        BATTERY.serialize("0" * 32)


def test_hostile_lengths_rejected_cheaply() -> None:
    # A string array claiming 2**32-1 entries, and a string claiming 4 GB.
    with pytest.raises(m.DecodeError):
        m.JointState.deserialize(HEADER_BYTES + U32(0xFFFFFFFF) + bytes(16))
    with pytest.raises(m.DecodeError):
        m.Log.deserialize(b"\x01" + U32(0xFFFFFFFF) + b"abc")
    with pytest.raises(m.DecodeError):
        m.JointState.deserialize(HEADER_BYTES + U32(0) + U32(3) + F64(1) + F64(2))


def test_non_bytes_rejected() -> None:
    with pytest.raises(m.DecodeError):
        m.Time.deserialize("12345678")  # type: ignore[arg-type]


def test_constructor_validates() -> None:
    with pytest.raises(ValueError):
        m.Time(-1, 0)
    with pytest.raises(ValueError):
        m.Log(256, "x")
    with pytest.raises(ValueError):
        m.Range(radiation_type=1, range=1e39)  # does not fit float32
    with pytest.raises(ValueError):
        m.Twist(linear=(1, 2, 3))  # type: ignore[arg-type]
    assert m.JointState(name=["a"]).name == ("a",)


def test_float32_fields_are_rounded_to_wire_precision() -> None:
    r = m.Range(range=0.1)
    assert r.range == struct.unpack("<f", struct.pack("<f", 0.1))[0]
    assert m.Range.deserialize(r.serialize()) == r


def test_time_conversions() -> None:
    assert m.Time.from_sec(12.25) == m.Time(12, 250_000_000)
    assert m.Time.from_sec(1.9999999999) == m.Time(2, 0)
    assert m.Time(3, 500_000_000).to_sec() == 3.5
    with pytest.raises(ValueError):
        m.Time.from_sec(float("nan"))


def test_by_type_registry() -> None:
    assert m.BY_TYPE["geometry_msgs/Twist"] is m.Twist
    assert m.BY_TYPE["sensor_msgs/BatteryState"] is m.BatteryState
    assert all(cls.TYPE == name for name, cls in m.BY_TYPE.items())
    assert m.accepted_md5s(m.BatteryState) == (m.BatteryState.MD5, m.BatteryState.MD5_ALT)
    assert m.accepted_md5s(m.Twist) == (m.Twist.MD5,)


def test_non_utf8_string_round_trips() -> None:
    data = b"\x03" + S(b"\xff\x00ok")
    log = m.Log.deserialize(data)
    assert log.serialize() == data


_f64 = st.floats(allow_nan=False, width=64)
_f32 = st.floats(allow_nan=False, width=32)
_text = st.text(max_size=8)
_header = st.builds(m.Header, st.integers(0, 2**32 - 1), st.builds(m.Time, st.integers(0, 2**32 - 1),
                    st.integers(0, 2**32 - 1)), _text)
_messages = st.one_of(
    st.builds(m.Twist, st.builds(m.Vector3, _f64, _f64, _f64), st.builds(m.Vector3, _f64, _f64, _f64)),
    st.builds(m.PoseStamped, _header, st.builds(m.Pose, st.builds(m.Point, _f64, _f64, _f64),
                                                  st.builds(m.Quaternion, _f64, _f64, _f64, _f64))),
    st.builds(m.JointState, _header, st.lists(_text, max_size=4), st.lists(_f64, max_size=4),
              st.lists(_f64, max_size=4), st.lists(_f64, max_size=4)),
    st.builds(m.Range, _header, st.integers(0, 255), _f32, _f32, _f32, _f32),
    st.builds(m.BatteryState, _header, _f32, _f32, cell_voltage=st.lists(_f32, max_size=4),
              cell_temperature=st.lists(_f32, max_size=3), location=_text, present=st.booleans()),
    st.builds(m.TopicInfo, st.integers(0, 0xFFFF), _text, _text, _text, st.integers(-(2**31), 2**31 - 1)),
    st.builds(m.Log, st.integers(0, 255), _text),
    st.builds(m.ConfigurationRequest, _text, _text),
    st.builds(m.ConfigurationResponse, _text, st.integers(0, 255)),
)


@settings(max_examples=fuzz_examples(1_000), database=None)
@given(msg=_messages)
def test_round_trip(msg: m.RosMessage) -> None:
    assert type(msg).deserialize(msg.serialize()) == msg


@pytest.mark.slow
@settings(max_examples=fuzz_examples(5_000), database=None)
@given(cls=st.sampled_from(sorted(m.BY_TYPE.values(), key=lambda c: c.TYPE)), data=st.binary(max_size=80))
def test_fuzz_deserialize_only_raises_decode_error(cls: type[m.RosMessage], data: bytes) -> None:
    try:
        msg = cls.deserialize(data)
    except m.DecodeError:
        return
    assert msg.serialize() == data or cls is m.BatteryState
