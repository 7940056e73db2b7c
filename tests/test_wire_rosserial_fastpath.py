"""The fast serialisation path is byte-identical to the validated one.

Three independent views of the same bytes are compared: the compiled
``serialize()``, the generic layout walker ``_serialize_reference()`` (the
original code path) and, for the messages a simulated board publishes,
``trusted()`` objects built from raw (unrounded) values. Decoding stays fully
validating, and the caches behind the fast path are bounded.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pmpc.wire import ros_msgs as m
from pmpc.wire import rosserial_session as rs
from pmpc.wire.rosserial import FrameParser, encode_frame, topic_request
from tests.conftest import fuzz_examples

#: What a CORE2 board (and the plant simulator's emulation of it) sends.
BOARD_TYPES = [m.Twist, m.JointState, m.Range, m.BatteryState, m.PoseStamped,
               m.ConfigurationResponse, m.TopicInfo, m.Log, m.Time]
ALL_TYPES = list(m.BY_TYPE.values())

_F32_MAX = 3.4e38  # below FLT_MAX, so any double up to it packs as float32


def _ints(fmt: str) -> st.SearchStrategy[int]:
    bits = struct.calcsize(fmt) * 8
    if fmt.islower():
        return st.integers(-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
    return st.integers(0, 2**bits - 1)


_TEXT = st.one_of(
    st.text(max_size=12),
    st.sampled_from(["odom", "base_link", "range_fr", ""]),  # cached constants
    st.binary(max_size=12).map(lambda b: b.decode("utf-8", "surrogateescape")),
)


def _raw(codec: Any) -> st.SearchStrategy[Any]:
    """Raw field values as a simulator computes them (floats not yet rounded to f32)."""
    if isinstance(codec, m._Nested):
        return _fields(codec.cls)
    if isinstance(codec, m._Array):
        return st.lists(_raw(codec.item), max_size=5).map(tuple)
    if codec is m.STRING:
        return _TEXT
    if codec.kind == "bool":
        return st.booleans()
    if codec.kind == "float":
        if codec.st.format.endswith("f"):
            return st.floats(-_F32_MAX, _F32_MAX) | st.sampled_from([math.inf, -math.inf, math.nan])
        return st.floats(allow_nan=True, allow_infinity=True)
    return _ints(codec.st.format[-1])


def _fields(cls: type[m.RosMessage]) -> st.SearchStrategy[dict[str, Any]]:
    return st.fixed_dictionaries({name: _raw(codec) for name, codec in cls._FIELDS})


def _build(cls: type[m.RosMessage], raw: dict[str, Any], trusted: bool) -> Any:
    """``cls`` from nested raw dicts, through the validating or the trusted constructor."""
    kw = {}
    for name, codec in cls._FIELDS:
        value = raw[name]
        kw[name] = _build(codec.cls, value, trusted) if isinstance(codec, m._Nested) else value
    return cls.trusted(**kw) if trusted else cls(**kw)


def _md5s(cls: type[m.RosMessage]) -> list[str | None]:
    return [None, *m.accepted_md5s(cls)]


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.__name__)
def test_compiled_serialize_matches_reference_walker(cls: type[m.RosMessage]) -> None:
    @settings(max_examples=fuzz_examples(200))
    @given(_fields(cls))
    def check(raw: dict[str, Any]) -> None:
        msg = _build(cls, raw, trusted=False)
        for md5 in _md5s(cls):
            assert msg.serialize(md5) == msg._serialize_reference(md5)

    check()


@pytest.mark.parametrize("cls", BOARD_TYPES, ids=lambda c: c.__name__)
def test_trusted_bytes_equal_validated_bytes(cls: type[m.RosMessage]) -> None:
    @settings(max_examples=fuzz_examples(200))
    @given(_fields(cls))
    def check(raw: dict[str, Any]) -> None:
        validated = _build(cls, raw, trusted=False)
        fast = _build(cls, raw, trusted=True)
        for md5 in _md5s(cls):
            data = validated._serialize_reference(md5)
            assert fast.serialize(md5) == data
            # and the bytes decode back to the validated object (NaN aside)
            decoded = cls.deserialize(data, md5)
            assert decoded.serialize(md5) == data

    check()


def test_range_bytes_against_independent_packing() -> None:
    """A board-style Range (trusted, float64 inputs) against struct by hand."""
    stamp = m.Time(12, 340_000_000)
    msg = m.Range.trusted(header=m.Header.trusted(stamp=stamp, frame_id="range_fr"),
                          radiation_type=m.Range.INFRARED, field_of_view=math.radians(25),
                          min_range=0.03, max_range=0.9, range=0.123456789)
    expected = (struct.pack("<III", 0, 12, 340_000_000) + struct.pack("<I", 8) + b"range_fr"
                + struct.pack("<Bffff", 1, math.radians(25), 0.03, 0.9, 0.123456789))
    assert msg.serialize() == expected


def test_joint_state_bytes_against_independent_packing() -> None:
    names = ("front_left_wheel_hinge", "rear_right_wheel_hinge")
    msg = m.JointState.trusted(header=m.Header.trusted(frame_id="base_link"), name=names,
                               position=(1.5, -0.25))
    expected = (struct.pack("<III", 0, 0, 0) + struct.pack("<I", 9) + b"base_link"
                + struct.pack("<I", 2) + b"".join(struct.pack("<I", len(n)) + n.encode() for n in names)
                + struct.pack("<Idd", 2, 1.5, -0.25) + struct.pack("<I", 0) * 2)
    assert msg.serialize() == expected
    assert msg.serialize() == expected  # second time from the cached encodings


def test_battery_legacy_layout_is_picked_by_md5_on_the_fast_path() -> None:
    msg = m.BatteryState.trusted(voltage=12.25, present=True, cell_temperature=(20.0,))
    legacy = msg.serialize(m.BatteryState.MD5_ALT)
    noetic = msg.serialize(m.BatteryState.MD5)
    assert len(noetic) - len(legacy) == 4 + 8  # temperature + cell_temperature[1]
    assert legacy == m.BatteryState(voltage=12.25, present=True)._serialize_reference(m.BatteryState.MD5_ALT)
    with pytest.raises(ValueError):
        msg.serialize("0" * 32)
    assert (m.BatteryState, "0" * 32) not in m._SERIALIZERS


def test_trusted_rejects_unknown_fields_and_positionals() -> None:
    with pytest.raises(TypeError):
        m.Range.trusted(rang=1.0)
    with pytest.raises(TypeError):
        m.Time.trusted(1, 2)  # type: ignore[misc]
    t = m.Time.trusted(secs=3)
    assert (t.secs, t.nsecs) == (3, 0)
    with pytest.raises(AttributeError):  # still frozen
        t.secs = 4  # type: ignore[misc]


def test_trusted_defaults_match_dataclass_defaults() -> None:
    for cls in ALL_TYPES:
        assert cls.trusted().serialize() == cls().serialize(), cls.__name__


def test_deserialize_still_validates() -> None:
    """Bytes from outside go through the validating constructor, not ``trusted``."""
    good = m.Range(radiation_type=1, range=0.1).serialize()
    decoded = m.Range.deserialize(good)
    assert decoded.range == struct.unpack("<f", struct.pack("<f", 0.1))[0]
    with pytest.raises(m.DecodeError):
        m.Range.deserialize(good[:-1])
    with pytest.raises(m.DecodeError):
        m.JointState.deserialize(m.Header().serialize() + struct.pack("<I", 10**6))
    with pytest.raises(ValueError):  # the validating constructor is unchanged
        m.Range(radiation_type=256)


def test_string_caches_are_bounded_and_exact() -> None:
    for i in range(3 * m._CACHE_MAX):
        text = f"frame-{i}"
        msg = m.Header.trusted(frame_id=text)
        assert msg.serialize() == msg._serialize_reference()
    long = "x" * (m._CACHED_STRING_MAX + 1)
    assert m.Log.trusted(msg=long).serialize() == b"\x01" + struct.pack("<I", len(long)) + long.encode()
    assert len(m._STRING_CACHE) <= m._CACHE_MAX
    assert long not in m._STRING_CACHE
    for i in range(3 * m._CACHE_MAX):
        msg = m.JointState.trusted(name=(str(i),))
        assert msg.serialize() == msg._serialize_reference()
    assert len(m._STRINGS_CACHE) <= m._CACHE_MAX


def test_encode_frame_accepts_any_bytes_like_identically() -> None:
    payload = bytes(range(40))
    ref = encode_frame(130, payload)
    assert encode_frame(130, bytearray(payload)) == ref
    assert encode_frame(130, memoryview(payload)) == ref
    parser = FrameParser()
    parser.feed(ref)
    frame = parser.next_frame()
    assert frame is not None and (frame.topic_id, frame.payload) == (130, payload)


def _connected_board() -> rs.DeviceSession:
    board = rs.DeviceSession()
    board.advertise("/battery", m.BatteryState, m.BatteryState.MD5_ALT)
    board.advertise("/pose", m.PoseStamped)
    board.advertise("/range/fr", m.Range)
    board.receive(topic_request())
    board.events()
    assert board.connected
    return board


def test_publish_many_equals_joined_publish() -> None:
    board = _connected_board()
    items = [("/pose", m.PoseStamped.trusted()),
             ("/range/fr", m.Range.trusted(range=0.5)),
             ("/battery", m.BatteryState.trusted(voltage=12.0, present=True))]
    assert board.publish_many(items) == b"".join(board.publish(t, msg) for t, msg in items)
    assert board.publish_many([]) == b""
    with pytest.raises(rs.SessionError):
        board.publish_many([("/nope", m.Time())])
    assert not board.has_events


def test_publish_many_sends_nothing_while_disconnected() -> None:
    board = rs.DeviceSession()
    board.advertise("/pose", m.PoseStamped)
    assert board.publish_many([("/pose", m.PoseStamped())]) == b""
    with pytest.raises(rs.SessionError):
        board.publish_many([("/nope", m.Time())])


def _validated_copy(msg: Any) -> Any:
    """The same message rebuilt through the validating constructors."""
    kw = {}
    for name, _codec in msg._FIELDS:
        value = getattr(msg, name)
        kw[name] = _validated_copy(value) if isinstance(value, m.RosMessage) else value
    return type(msg)(**kw)


def test_simulated_board_messages_match_validated_bytes() -> None:
    """Every message the plant simulator's firmware publishes, over 2 s of simulated time."""
    from hw_config import bundled, load_robot
    from plant_sim.board import PUBLISHED_TOPICS
    from plant_sim.runner import SimOptions, Simulator

    cfg = load_robot(bundled("robots/rosbot2.yaml"))
    sim = Simulator(cfg, ["a", "b"], [0.5], [0.3, 0.2], 2.0,
                    options=SimOptions(use_ptys=False, joint_states_on=True, stall_timeout_s=None))
    md5 = {key: (m.BatteryState.MD5_ALT if cls is m.BatteryState else None) for key, _n, cls in PUBLISHED_TOPICS}
    seen: set[str] = set()
    for _ in range(200):
        sim.world.pid_tick()
        for fw in sim.firmwares:
            for key, msg in fw.tick(sim.world.time_ms):
                seen.add(key)
                ref = _validated_copy(msg)._serialize_reference(md5[key])
                assert msg.serialize(md5[key]) == ref, key
    assert seen == set(md5)


def test_trusted_of_a_subclass_builds_the_subclass() -> None:
    class StampedTime(m.Time):
        __slots__ = ()

    t = StampedTime.trusted(secs=5)
    assert type(t) is StampedTime and t.serialize() == m.Time(5).serialize()
    assert type(m.Time.trusted()) is m.Time
