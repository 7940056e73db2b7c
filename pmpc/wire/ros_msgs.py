"""The ROS1 messages the ROSbot's CORE2 link carries, with ROS1 serialisation.

ROS1 serialisation is little-endian and unpadded: fixed-size fields in
declaration order, a ``string`` as uint32 length + bytes, a variable array as
uint32 count + elements, nested messages inline. ``time`` is uint32 secs +
uint32 nsecs. Each class declares its layout once (``_FIELDS``), and one
generic reader/writer pair walks it, so encode and decode cannot drift apart.

``TYPE`` and ``MD5`` are what a rosserial board announces in TopicInfo; the
md5s are ROS's (md5 of the canonical definition text, nested types replaced by
their md5s) and are re-derived from the ``.msg`` texts in the tests.

Everything from outside is validated: :meth:`RosMessage.deserialize` raises
:class:`DecodeError` on truncated input, trailing bytes, or an array/string
length that the remaining bytes cannot hold (so a hostile length can never
make us allocate much).

Serialising is compiled: each layout is flattened once into runs of fixed
fields (one ``struct.Struct`` and one ``operator.attrgetter`` per run),
strings (short ones cached encoded) and arrays, so ``serialize()`` costs a few
C calls. The generic walker is kept as :meth:`RosMessage._serialize_reference`
and the tests hold the two byte-identical. :meth:`RosMessage.trusted` builds a
message *without* validation, for values this process computed itself (the
plant simulator's boards publish ~1000 messages per simulated second);
anything decoded from bytes still goes through the validating constructor.
"""

from __future__ import annotations

import math
import struct
from dataclasses import MISSING, dataclass, field, fields
from operator import attrgetter
from typing import Any, Callable, ClassVar, Sequence

__all__ = [
    "DecodeError",
    "RosMessage",
    "Time",
    "Header",
    "Vector3",
    "Twist",
    "Point",
    "Quaternion",
    "Pose",
    "PoseStamped",
    "JointState",
    "Range",
    "BatteryState",
    "TopicInfo",
    "Log",
    "ConfigurationRequest",
    "ConfigurationResponse",
    "CONFIGURATION_SERVICE",
    "CONFIGURATION_SERVICE_MD5",
    "BY_TYPE",
    "accepted_md5s",
]


class DecodeError(ValueError):
    """Bytes that are not a valid serialisation of the expected message."""


# --------------------------------------------------------------------------
# Primitive codecs
# --------------------------------------------------------------------------


class _Reader:
    """Cursor over untrusted bytes; every read checks what is left first."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0

    def remaining(self) -> int:
        return len(self.data) - self.pos

    def take(self, n: int) -> bytes:
        if n > self.remaining():
            raise DecodeError(f"truncated: need {n} bytes at offset {self.pos}, have {self.remaining()}")
        chunk = self.data[self.pos : self.pos + n]
        self.pos += n
        return chunk

    def unpack(self, st: struct.Struct) -> Any:
        return st.unpack(self.take(st.size))[0]

    def count(self, min_item_size: int) -> int:
        """An array/string length, refused if the remaining bytes cannot hold it."""
        n = self.unpack(_U32)
        if n * min_item_size > self.remaining():
            raise DecodeError(f"length {n} at offset {self.pos - 4} exceeds the {self.remaining()} bytes left")
        return n

    def finish(self) -> None:
        if self.remaining():
            raise DecodeError(f"{self.remaining()} trailing bytes after offset {self.pos}")


_U8 = struct.Struct("<B")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")


class _Scalar:
    """A fixed-size field; ``check`` normalises a Python value (or raises ValueError)."""

    def __init__(self, st: struct.Struct, kind: str) -> None:
        self.st, self.kind, self.size = st, kind, st.size

    def check(self, value: Any) -> Any:
        if self.kind == "float":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"expected a number, got {value!r}")
            try:  # round to the wire precision so a round trip compares equal
                return self.st.unpack(self.st.pack(float(value)))[0]
            except (OverflowError, struct.error) as exc:
                raise ValueError(f"{value!r} does not fit {self.st.format}") from exc
        if self.kind == "bool":
            return bool(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"expected an int, got {value!r}")
        try:
            self.st.pack(value)
        except struct.error as exc:
            raise ValueError(f"{value!r} does not fit {self.st.format}") from exc
        return value

    def write(self, out: bytearray, value: Any) -> None:
        out += self.st.pack(value)

    def read(self, r: _Reader) -> Any:
        value = r.unpack(self.st)
        return bool(value) if self.kind == "bool" else value


class _String:
    """ROS1 ``string``: uint32 length + bytes (kept lossless via surrogateescape)."""

    size = 4

    def check(self, value: Any) -> str:
        if not isinstance(value, str):
            raise ValueError(f"expected a str, got {value!r}")
        if len(value.encode("utf-8", "surrogateescape")) > 0xFFFFFFFF:
            raise ValueError("string too long")
        return value

    def write(self, out: bytearray, value: str) -> None:
        raw = value.encode("utf-8", "surrogateescape")
        out += _U32.pack(len(raw))
        out += raw

    def read(self, r: _Reader) -> str:
        return r.take(r.count(1)).decode("utf-8", "surrogateescape")


class _Array:
    """ROS1 variable-length array ``T[]``: uint32 count + items (stored as a tuple)."""

    def __init__(self, item: Any) -> None:
        self.item = item
        self.size = 4

    def check(self, value: Any) -> tuple[Any, ...]:
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            raise ValueError(f"expected a sequence, got {value!r}")
        return tuple(self.item.check(v) for v in value)

    def write(self, out: bytearray, value: tuple[Any, ...]) -> None:
        out += _U32.pack(len(value))
        for v in value:
            self.item.write(out, v)

    def read(self, r: _Reader) -> tuple[Any, ...]:
        n = r.count(self.item.size)
        return tuple(self.item.read(r) for _ in range(n))


class _Nested:
    """A field holding another message, serialised inline."""

    def __init__(self, cls: type[RosMessage]) -> None:
        self.cls = cls
        self.size = cls._min_size()

    def check(self, value: Any) -> Any:
        if not isinstance(value, self.cls):
            raise ValueError(f"expected {self.cls.__name__}, got {value!r}")
        return value

    def write(self, out: bytearray, value: RosMessage) -> None:
        value._write(out, value._FIELDS)

    def read(self, r: _Reader) -> Any:
        return self.cls._read(r, self.cls._FIELDS)


U8 = _Scalar(_U8, "int")
U16 = _Scalar(_U16, "int")
U32 = _Scalar(_U32, "int")
I32 = _Scalar(_I32, "int")
BOOL = _Scalar(_U8, "bool")
F32 = _Scalar(_F32, "float")
F64 = _Scalar(_F64, "float")
STRING = _String()

_Layout = tuple[tuple[str, Any], ...]

# --------------------------------------------------------------------------
# Compiled serialisation (one definition: it is derived from ``_FIELDS``)
# --------------------------------------------------------------------------

_Serializer = Callable[[Any], bytes]
#: Encoded strings (length prefix + bytes) and string tuples, bounded so a
#: process that serialises many distinct strings cannot grow them without end.
_CACHE_MAX = 512
_CACHED_STRING_MAX = 64
_STRING_CACHE: dict[str, bytes] = {}
_STRINGS_CACHE: dict[tuple[str, ...], bytes] = {}


def _encoded_string(value: str) -> bytes:
    """ROS1 string bytes; frame ids, joint names and topic names hit the cache."""
    out = _STRING_CACHE.get(value)
    if out is None:
        raw = value.encode("utf-8", "surrogateescape")
        out = _U32.pack(len(raw)) + raw
        if len(raw) <= _CACHED_STRING_MAX and len(_STRING_CACHE) < _CACHE_MAX:
            _STRING_CACHE[value] = out
    return out


def _encoded_strings(value: Sequence[str]) -> bytes:
    """ROS1 ``string[]`` bytes (a constant tuple such as the joint names is cached)."""
    cacheable = type(value) is tuple and len(value) <= 16
    if cacheable:
        out = _STRINGS_CACHE.get(value)  # type: ignore[arg-type]
        if out is not None:
            return out
    out = _U32.pack(len(value)) + b"".join([_encoded_string(v) for v in value])
    if cacheable and len(_STRINGS_CACHE) < _CACHE_MAX:
        _STRINGS_CACHE[value] = out  # type: ignore[index]
    return out


def _flatten(layout: _Layout, prefix: str, out: list[tuple[str, Any]]) -> None:
    """Nested messages inlined: (dotted attribute path, leaf codec) in wire order."""
    for name, codec in layout:
        if isinstance(codec, _Nested):
            _flatten(codec.cls._FIELDS, f"{prefix}{name}.", out)
        else:
            out.append((prefix + name, codec))


def _struct_char(codec: _Scalar) -> str:
    # '?' packs any value by truth, exactly what the validated path's bool() gives.
    return "?" if codec.kind == "bool" else codec.st.format[-1]


def _fixed_part(chars: str, paths: list[str]) -> _Serializer:
    pack = struct.Struct("<" + chars).pack
    get = attrgetter(*paths)
    if len(paths) == 1:
        return lambda msg: pack(get(msg))
    return lambda msg: pack(*get(msg))


def _scalar_array_part(get: Callable[[Any], Any], char: str) -> _Serializer:
    structs: dict[int, struct.Struct] = {}

    def part(msg: Any) -> bytes:
        values = get(msg)
        n = len(values)
        st = structs.get(n)
        if st is None:
            st = struct.Struct(f"<I{n}{char}")
            if n <= 64:
                structs[n] = st
        return st.pack(n, *values)

    return part


def _generic_part(get: Callable[[Any], Any], codec: Any) -> _Serializer:
    def part(msg: Any) -> bytes:
        out = bytearray()
        codec.write(out, get(msg))
        return bytes(out)

    return part


def _variable_part(path: str, codec: Any) -> _Serializer:
    get = attrgetter(path)
    if isinstance(codec, _String):
        return lambda msg: _encoded_string(get(msg))
    if isinstance(codec, _Array) and isinstance(codec.item, _String):
        return lambda msg: _encoded_strings(get(msg))
    if isinstance(codec, _Array) and isinstance(codec.item, _Scalar):
        return _scalar_array_part(get, _struct_char(codec.item))
    return _generic_part(get, codec)


def _compile(layout: _Layout) -> _Serializer:
    """A serialiser for ``layout`` producing exactly what ``RosMessage._write`` does."""
    flat: list[tuple[str, Any]] = []
    _flatten(layout, "", flat)
    parts: list[_Serializer] = []
    chars, paths = "", []
    for path, codec in flat:
        if isinstance(codec, _Scalar):
            chars += _struct_char(codec)
            paths.append(path)
            continue
        if paths:
            parts.append(_fixed_part(chars, paths))
            chars, paths = "", []
        parts.append(_variable_part(path, codec))
    if paths:
        parts.append(_fixed_part(chars, paths))
    if not parts:
        return lambda msg: b""
    if len(parts) == 1:
        return parts[0]
    frozen = tuple(parts)
    return lambda msg: b"".join([part(msg) for part in frozen])


_SERIALIZERS: dict[tuple[type, str | None], _Serializer] = {}
_TRUSTED: dict[type, Callable[..., Any]] = {}


def _make_trusted(cls: type) -> Callable[..., Any]:
    """Generate ``cls``'s unvalidated constructor (as ``dataclasses`` generates ``__init__``).

    Each field is stored through its slot descriptor, which a frozen class's
    ``__setattr__`` does not guard; generated code keeps it one call per field.
    """
    env: dict[str, Any] = {"_new": object.__new__, "_cls": cls}
    params, body = [], []
    for i, f in enumerate(fields(cls)):  # type: ignore[arg-type]
        env[f"_s{i}"] = getattr(cls, f.name).__set__
        body.append(f"    _s{i}(o, {f.name})")
        if f.default is not MISSING:
            env[f"_d{i}"] = f.default
        elif f.default_factory is not MISSING:
            env[f"_d{i}"] = f.default_factory()
        else:  # a required field: no default
            params.append(f.name)
            continue
        params.append(f"{f.name}=_d{i}")
    src = f"def trusted(*, {', '.join(params)}):\n    o = _new(_cls)\n" + "\n".join(body) + "\n    return o\n"
    exec(src, env)  # noqa: S102  (source built only from the class's own field names)
    _TRUSTED[cls] = env["trusted"]
    return env["trusted"]


# --------------------------------------------------------------------------
# Message base
# --------------------------------------------------------------------------


class RosMessage:
    """Base of every message: validation, serialise and deserialise from ``_FIELDS``."""

    __slots__ = ()
    TYPE: ClassVar[str] = ""
    MD5: ClassVar[str] = ""
    _FIELDS: ClassVar[_Layout] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        # A subclass must not inherit its parent's generated ``trusted`` (that
        # would build the parent class): give it the dispatching classmethod.
        super().__init_subclass__(**kwargs)
        cls.trusted = RosMessage.__dict__["trusted"]  # type: ignore[method-assign]

    def __post_init__(self) -> None:
        for name, codec in self._FIELDS:
            try:
                object.__setattr__(self, name, codec.check(getattr(self, name)))
            except ValueError as exc:
                raise ValueError(f"{type(self).__name__}.{name}: {exc}") from None

    @classmethod
    def _min_size(cls) -> int:
        return sum(codec.size for _, codec in cls._FIELDS)

    @classmethod
    def _layout(cls, md5: str | None) -> _Layout:
        if md5 is not None and md5 != cls.MD5:
            raise ValueError(f"{cls.TYPE} has no layout for md5 {md5!r}")
        return cls._FIELDS

    def _write(self, out: bytearray, layout: _Layout) -> None:
        for name, codec in layout:
            codec.write(out, getattr(self, name))

    @classmethod
    def _read(cls, r: _Reader, layout: _Layout) -> Any:
        return cls(**{name: codec.read(r) for name, codec in layout})

    def serialize(self, md5: str | None = None) -> bytes:
        """ROS1 bytes; ``md5`` picks a layout for types that have two (BatteryState)."""
        fn = _SERIALIZERS.get((type(self), md5))
        if fn is None:
            fn = type(self)._serializer(md5)
        return fn(self)

    @classmethod
    def _serializer(cls, md5: str | None) -> _Serializer:
        """The compiled serialiser of ``cls`` under ``md5`` (ValueError for an unknown md5)."""
        fn = _SERIALIZERS.get((cls, md5))
        if fn is None:
            fn = _compile(cls._layout(md5))  # raises before caching an unknown md5
            _SERIALIZERS[(cls, md5)] = fn
        return fn

    def _serialize_reference(self, md5: str | None = None) -> bytes:
        """The generic walker over ``_FIELDS``: the reference the compiled path must match."""
        out = bytearray()
        self._write(out, self._layout(md5))
        return bytes(out)

    @classmethod
    def trusted(cls, **values: Any) -> Any:
        """A message built WITHOUT validation, for values this process computed itself.

        Why: validating every field of every message a simulated board
        publishes costs more than the physics. The caller vouches for the
        types (numbers for float fields, ints in range for int fields, str,
        sequences for arrays, message objects for nested fields); floats are
        not rounded to float32 in the object, but the serialised bytes are
        the same as the validated constructor's. Never use it for data from
        outside the process: decode those with :meth:`deserialize`.
        Keyword arguments only; omitted fields take the dataclass defaults
        (one shared instance each: they are immutable).
        """
        make = _TRUSTED.get(cls) or _make_trusted(cls)
        return make(**values)

    @classmethod
    def deserialize(cls, data: bytes, md5: str | None = None) -> Any:
        """Parse exactly ``data`` (raises DecodeError on any malformation)."""
        return cls._deserialize_layout(data, cls._layout(md5))

    @classmethod
    def _deserialize_layout(cls, data: bytes, layout: _Layout) -> Any:
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise DecodeError(f"expected bytes, got {type(data).__name__}")
        r = _Reader(bytes(data))
        try:
            msg = cls._read(r, layout)
        except (ValueError, struct.error) as exc:  # DecodeError is a ValueError
            if isinstance(exc, DecodeError):
                raise
            raise DecodeError(f"{cls.TYPE}: {exc}") from None
        r.finish()
        return msg


def accepted_md5s(cls: type[RosMessage]) -> tuple[str, ...]:
    """Every md5 under which ``cls`` may legitimately be announced."""
    alt = getattr(cls, "MD5_ALT", None)
    return (cls.MD5, alt) if alt else (cls.MD5,)


# --------------------------------------------------------------------------
# std_msgs / geometry_msgs
# --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Time(RosMessage):
    """std_msgs/Time (also the layout of the builtin ``time`` in headers)."""

    secs: int = 0
    nsecs: int = 0
    TYPE: ClassVar[str] = "std_msgs/Time"
    MD5: ClassVar[str] = "cd7166c74c552c311fbcc2fe5a7bc289"
    _FIELDS: ClassVar[_Layout] = (("secs", U32), ("nsecs", U32))

    @classmethod
    def from_sec(cls, t: float) -> Time:
        """Non-negative seconds to (secs, nsecs), nsecs rounded and normalised."""
        if not math.isfinite(t) or t < 0:
            raise ValueError(f"time must be finite and >= 0, got {t!r}")
        total = round(t * 1e9)
        return cls(total // 1_000_000_000 & 0xFFFFFFFF, total % 1_000_000_000)

    def to_sec(self) -> float:
        return self.secs + self.nsecs * 1e-9


TIME = _Nested(Time)


@dataclass(frozen=True, slots=True)
class Header(RosMessage):
    """std_msgs/Header: sequence number, time stamp, frame id."""

    seq: int = 0
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""
    TYPE: ClassVar[str] = "std_msgs/Header"
    MD5: ClassVar[str] = "2176decaecbce78abc3b96ef049fabed"
    _FIELDS: ClassVar[_Layout] = (("seq", U32), ("stamp", TIME), ("frame_id", STRING))


@dataclass(frozen=True, slots=True)
class Vector3(RosMessage):
    """geometry_msgs/Vector3."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    TYPE: ClassVar[str] = "geometry_msgs/Vector3"
    MD5: ClassVar[str] = "4a842b65f413084dc2b10fb484ea7f17"
    _FIELDS: ClassVar[_Layout] = (("x", F64), ("y", F64), ("z", F64))


@dataclass(frozen=True, slots=True)
class Twist(RosMessage):
    """geometry_msgs/Twist; the ROSbot uses linear.x (m/s) and angular.z (rad/s)."""

    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)
    TYPE: ClassVar[str] = "geometry_msgs/Twist"
    MD5: ClassVar[str] = "9f195f881246fdfa2798d1d3eebca84a"
    _FIELDS: ClassVar[_Layout] = (("linear", _Nested(Vector3)), ("angular", _Nested(Vector3)))


@dataclass(frozen=True, slots=True)
class Point(RosMessage):
    """geometry_msgs/Point (same layout and md5 as Vector3)."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    TYPE: ClassVar[str] = "geometry_msgs/Point"
    MD5: ClassVar[str] = "4a842b65f413084dc2b10fb484ea7f17"
    _FIELDS: ClassVar[_Layout] = (("x", F64), ("y", F64), ("z", F64))


@dataclass(frozen=True, slots=True)
class Quaternion(RosMessage):
    """geometry_msgs/Quaternion; defaults to the identity (ROS defaults w to 0)."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 1.0
    TYPE: ClassVar[str] = "geometry_msgs/Quaternion"
    MD5: ClassVar[str] = "a779879fadf0160734f906b8c19c7004"
    _FIELDS: ClassVar[_Layout] = (("x", F64), ("y", F64), ("z", F64), ("w", F64))


@dataclass(frozen=True, slots=True)
class Pose(RosMessage):
    """geometry_msgs/Pose."""

    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)
    TYPE: ClassVar[str] = "geometry_msgs/Pose"
    MD5: ClassVar[str] = "e45d45a5a1ce597b249e23fb30fc871f"
    _FIELDS: ClassVar[_Layout] = (("position", _Nested(Point)), ("orientation", _Nested(Quaternion)))


@dataclass(frozen=True, slots=True)
class PoseStamped(RosMessage):
    """geometry_msgs/PoseStamped: the board's odometry pose (frame ``odom``)."""

    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)
    TYPE: ClassVar[str] = "geometry_msgs/PoseStamped"
    MD5: ClassVar[str] = "d3812c3cbc69362b77dc0b19b345f8f5"
    _FIELDS: ClassVar[_Layout] = (("header", _Nested(Header)), ("pose", _Nested(Pose)))


# --------------------------------------------------------------------------
# sensor_msgs
# --------------------------------------------------------------------------

_HEADER_FIELD = ("header", _Nested(Header))


@dataclass(frozen=True, slots=True)
class JointState(RosMessage):
    """sensor_msgs/JointState; the board fills name and position (wheel angles, rad)."""

    header: Header = field(default_factory=Header)
    name: tuple[str, ...] = ()
    position: tuple[float, ...] = ()
    velocity: tuple[float, ...] = ()
    effort: tuple[float, ...] = ()
    TYPE: ClassVar[str] = "sensor_msgs/JointState"
    MD5: ClassVar[str] = "3066dcd76a6cfaef579bd0f34173e9fd"
    _FIELDS: ClassVar[_Layout] = (
        _HEADER_FIELD,
        ("name", _Array(STRING)),
        ("position", _Array(F64)),
        ("velocity", _Array(F64)),
        ("effort", _Array(F64)),
    )


@dataclass(frozen=True, slots=True)
class Range(RosMessage):
    """sensor_msgs/Range (the ROSbot's four VL53L0X time-of-flight sensors)."""

    header: Header = field(default_factory=Header)
    radiation_type: int = 0
    field_of_view: float = 0.0
    min_range: float = 0.0
    max_range: float = 0.0
    range: float = 0.0
    ULTRASOUND: ClassVar[int] = 0
    INFRARED: ClassVar[int] = 1
    TYPE: ClassVar[str] = "sensor_msgs/Range"
    MD5: ClassVar[str] = "c005c34273dc426c67a020a87bc24148"
    _FIELDS: ClassVar[_Layout] = (
        _HEADER_FIELD,
        ("radiation_type", U8),
        ("field_of_view", F32),
        ("min_range", F32),
        ("max_range", F32),
        ("range", F32),
    )


_BATTERY_HEAD: _Layout = (_HEADER_FIELD, ("voltage", F32))
_BATTERY_MID: _Layout = (
    ("current", F32),
    ("charge", F32),
    ("capacity", F32),
    ("design_capacity", F32),
    ("percentage", F32),
    ("power_supply_status", U8),
    ("power_supply_health", U8),
    ("power_supply_technology", U8),
    ("present", BOOL),
    ("cell_voltage", _Array(F32)),
)
_BATTERY_TAIL: _Layout = (("location", STRING), ("serial_number", STRING))


@dataclass(frozen=True, slots=True)
class BatteryState(RosMessage):
    """sensor_msgs/BatteryState in the Noetic layout, which adds ``temperature``
    and ``cell_temperature`` to the older one.

    The stock ROSbot firmware (rosserial-mbed messages) announces the older
    md5 (``MD5_ALT``) and sends the older layout; pass the announced md5 to
    ``serialize``/``deserialize`` to pick the layout. Without an md5,
    ``deserialize`` tries Noetic, then the older layout. Decoding the older
    layout gives ``temperature`` NaN ("unmeasured") and no cell temperatures.
    """

    header: Header = field(default_factory=Header)
    voltage: float = 0.0
    temperature: float = 0.0
    current: float = 0.0
    charge: float = 0.0
    capacity: float = 0.0
    design_capacity: float = 0.0
    percentage: float = 0.0
    power_supply_status: int = 0
    power_supply_health: int = 0
    power_supply_technology: int = 0
    present: bool = False
    cell_voltage: tuple[float, ...] = ()
    cell_temperature: tuple[float, ...] = ()
    location: str = ""
    serial_number: str = ""
    POWER_SUPPLY_STATUS_UNKNOWN: ClassVar[int] = 0
    POWER_SUPPLY_STATUS_CHARGING: ClassVar[int] = 1
    POWER_SUPPLY_STATUS_DISCHARGING: ClassVar[int] = 2
    POWER_SUPPLY_STATUS_NOT_CHARGING: ClassVar[int] = 3
    POWER_SUPPLY_STATUS_FULL: ClassVar[int] = 4
    POWER_SUPPLY_HEALTH_UNKNOWN: ClassVar[int] = 0
    POWER_SUPPLY_HEALTH_GOOD: ClassVar[int] = 1
    POWER_SUPPLY_TECHNOLOGY_UNKNOWN: ClassVar[int] = 0
    POWER_SUPPLY_TECHNOLOGY_LION: ClassVar[int] = 2
    TYPE: ClassVar[str] = "sensor_msgs/BatteryState"
    MD5: ClassVar[str] = "4ddae7f048e32fda22cac764685e3974"
    MD5_ALT: ClassVar[str] = "476f837fa6771f6e16e3bf4ef96f8770"
    _FIELDS: ClassVar[_Layout] = (
        _BATTERY_HEAD
        + (("temperature", F32),)
        + _BATTERY_MID
        + (("cell_temperature", _Array(F32)),)
        + _BATTERY_TAIL
    )
    _FIELDS_ALT: ClassVar[_Layout] = _BATTERY_HEAD + _BATTERY_MID + _BATTERY_TAIL

    @classmethod
    def _layout(cls, md5: str | None) -> _Layout:
        if md5 == cls.MD5_ALT:
            return cls._FIELDS_ALT
        return super(BatteryState, cls)._layout(md5)

    @classmethod
    def _read(cls, r: _Reader, layout: _Layout) -> Any:
        values = {name: codec.read(r) for name, codec in layout}
        if layout is cls._FIELDS_ALT:
            values["temperature"] = math.nan
        return cls(**values)

    @classmethod
    def deserialize(cls, data: bytes, md5: str | None = None) -> Any:
        if md5 is not None:
            return cls._deserialize_layout(data, cls._layout(md5))
        try:
            return cls._deserialize_layout(data, cls._FIELDS)
        except DecodeError:
            return cls._deserialize_layout(data, cls._FIELDS_ALT)


# --------------------------------------------------------------------------
# rosserial_msgs
# --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TopicInfo(RosMessage):
    """rosserial_msgs/TopicInfo: how a board announces one endpoint."""

    topic_id: int = 0
    topic_name: str = ""
    message_type: str = ""
    md5sum: str = ""
    buffer_size: int = 0
    ID_PUBLISHER: ClassVar[int] = 0
    ID_SUBSCRIBER: ClassVar[int] = 1
    ID_SERVICE_SERVER: ClassVar[int] = 2
    ID_SERVICE_CLIENT: ClassVar[int] = 4
    ID_PARAMETER_REQUEST: ClassVar[int] = 6
    ID_LOG: ClassVar[int] = 7
    ID_TIME: ClassVar[int] = 10
    ID_TX_STOP: ClassVar[int] = 11
    TYPE: ClassVar[str] = "rosserial_msgs/TopicInfo"
    MD5: ClassVar[str] = "0ad51f88fc44892f8c10684077646005"
    _FIELDS: ClassVar[_Layout] = (
        ("topic_id", U16),
        ("topic_name", STRING),
        ("message_type", STRING),
        ("md5sum", STRING),
        ("buffer_size", I32),
    )


@dataclass(frozen=True, slots=True)
class Log(RosMessage):
    """rosserial_msgs/Log: a board's log line (sent on topic id 7)."""

    level: int = 1
    msg: str = ""
    ROSDEBUG: ClassVar[int] = 0
    INFO: ClassVar[int] = 1
    WARN: ClassVar[int] = 2
    ERROR: ClassVar[int] = 3
    FATAL: ClassVar[int] = 4
    TYPE: ClassVar[str] = "rosserial_msgs/Log"
    MD5: ClassVar[str] = "11abd731c25933261cd6183bd12d6295"
    _FIELDS: ClassVar[_Layout] = (("level", U8), ("msg", STRING))


# --------------------------------------------------------------------------
# rosbot_ekf/Configuration service
# --------------------------------------------------------------------------

CONFIGURATION_SERVICE = "rosbot_ekf/Configuration"
#: md5 of the whole service (request text + response text). rosserial does not
#: put this in TopicInfo: the request side carries the request md5 and the
#: response side the response md5 (SerialClient.setupServiceServer*).
CONFIGURATION_SERVICE_MD5 = "b942000b3d255d27335aa543bc4443e3"


@dataclass(frozen=True, slots=True)
class ConfigurationRequest(RosMessage):
    """rosbot_ekf/Configuration request, e.g. ``("EJSM", "1")`` to enable joint_states."""

    command: str = ""
    data: str = ""
    SERVICE: ClassVar[str] = CONFIGURATION_SERVICE
    TYPE: ClassVar[str] = "rosbot_ekf/ConfigurationRequest"
    MD5: ClassVar[str] = "b116973260063b7b02b501a288810d3d"
    _FIELDS: ClassVar[_Layout] = (("command", STRING), ("data", STRING))


@dataclass(frozen=True, slots=True)
class ConfigurationResponse(RosMessage):
    """rosbot_ekf/Configuration response: text and a result code."""

    data: str = ""
    result: int = 0
    SUCCESS: ClassVar[int] = 0
    FAILURE: ClassVar[int] = 1
    COMMAND_NOT_FOUND: ClassVar[int] = 2
    SERVICE: ClassVar[str] = CONFIGURATION_SERVICE
    TYPE: ClassVar[str] = "rosbot_ekf/ConfigurationResponse"
    MD5: ClassVar[str] = "d26ad64e1f52355ee24245b602a171ba"
    _FIELDS: ClassVar[_Layout] = (("data", STRING), ("result", U8))


#: Message classes by ROS type name.
BY_TYPE: dict[str, type[RosMessage]] = {
    cls.TYPE: cls
    for cls in (
        Time, Header, Vector3, Twist, Point, Quaternion, Pose, PoseStamped,
        JointState, Range, BatteryState, TopicInfo, Log,
        ConfigurationRequest, ConfigurationResponse,
    )
}


# Each concrete class gets its generated constructor as ``trusted`` itself
# (saves the dispatch through RosMessage.trusted on the simulator's hot path).
for _cls in BY_TYPE.values():
    _fn = _make_trusted(_cls)
    _fn.__doc__ = RosMessage.trusted.__doc__
    _fn.__qualname__ = f"{_cls.__name__}.trusted"
    _cls.trusted = staticmethod(_fn)  # type: ignore[method-assign, assignment]
del _cls, _fn
