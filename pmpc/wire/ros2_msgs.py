"""The ROS 2 messages the micro-ROS CORE2 firmware exchanges, in CDR (XCDR1, little-endian).

Field order and types are those of the ROS 2 Humble interface definitions
(``builtin_interfaces/Time``: int32 sec, uint32 nanosec; ``std_msgs/Header``:
stamp, string frame_id; ``sensor_msgs/JointState``, ``Range``,
``BatteryState``, ``Imu``; ``std_msgs/Float32MultiArray``, ``Bool``).
``TYPE_NAMES`` gives the DDS type name rmw_microxrcedds generates from the
type support (``utils.c`` ``generate_type_name``: ``pkg::msg::dds_::Type_``).

``encode(msg) -> bytes`` and ``decode(cls, data) -> msg`` are pure; decode
raises :class:`pmpc.wire.cdr.CdrError` on malformed data and on trailing
bytes beyond the alignment padding of the last field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pmpc.wire.cdr import CdrError, CdrReader, CdrWriter

__all__ = ["Time", "Header", "JointState", "Range", "BatteryState", "Imu", "Float32MultiArray",
           "Bool", "TYPE_NAMES", "encode", "decode"]


@dataclass(frozen=True, slots=True)
class Time:
    sec: int = 0
    nanosec: int = 0

    def to_sec(self) -> float:
        return self.sec + self.nanosec * 1e-9

    @classmethod
    def from_ms(cls, t_ms: int) -> "Time":
        return cls(t_ms // 1000, (t_ms % 1000) * 1_000_000)


@dataclass(frozen=True, slots=True)
class Header:
    stamp: Time = Time()
    frame_id: str = ""


def _put_header(w: CdrWriter, h: Header) -> None:
    w.put("i32", h.stamp.sec)
    w.put("u32", h.stamp.nanosec)
    w.string(h.frame_id)


def _get_header(r: CdrReader) -> Header:
    sec, nsec = r.get("i32"), r.get("u32")
    return Header(Time(sec, nsec), r.string())


@dataclass(frozen=True, slots=True)
class JointState:
    header: Header = Header()
    name: tuple[str, ...] = ()
    position: tuple[float, ...] = ()
    velocity: tuple[float, ...] = ()
    effort: tuple[float, ...] = ()

    def _put(self, w: CdrWriter) -> None:
        _put_header(w, self.header)
        w.strings(self.name)
        for values in (self.position, self.velocity, self.effort):
            w.seq("f64", values)

    @classmethod
    def _get(cls, r: CdrReader) -> "JointState":
        return cls(_get_header(r), r.strings(), r.seq("f64"), r.seq("f64"), r.seq("f64"))


@dataclass(frozen=True, slots=True)
class Range:
    ULTRASOUND = 0
    INFRARED = 1
    header: Header = Header()
    radiation_type: int = 1
    field_of_view: float = 0.0
    min_range: float = 0.0
    max_range: float = 0.0
    range: float = math.nan

    def _put(self, w: CdrWriter) -> None:
        _put_header(w, self.header)
        w.put("u8", self.radiation_type)
        for v in (self.field_of_view, self.min_range, self.max_range, self.range):
            w.put("f32", v)

    @classmethod
    def _get(cls, r: CdrReader) -> "Range":
        h, kind = _get_header(r), r.get("u8")
        return cls(h, kind, *(r.get("f32") for _ in range(4)))


@dataclass(frozen=True, slots=True)
class BatteryState:
    POWER_SUPPLY_TECHNOLOGY_LION = 2
    header: Header = Header()
    voltage: float = math.nan
    temperature: float = math.nan
    current: float = math.nan
    charge: float = math.nan
    capacity: float = math.nan
    design_capacity: float = math.nan
    percentage: float = math.nan
    power_supply_status: int = 0
    power_supply_health: int = 0
    power_supply_technology: int = 0
    present: bool = False
    cell_voltage: tuple[float, ...] = ()
    cell_temperature: tuple[float, ...] = ()
    location: str = ""
    serial_number: str = ""

    def _put(self, w: CdrWriter) -> None:
        _put_header(w, self.header)
        for v in (self.voltage, self.temperature, self.current, self.charge, self.capacity,
                  self.design_capacity, self.percentage):
            w.put("f32", v)
        for v in (self.power_supply_status, self.power_supply_health, self.power_supply_technology):
            w.put("u8", v)
        w.put("bool", self.present)
        w.seq("f32", self.cell_voltage)
        w.seq("f32", self.cell_temperature)
        w.string(self.location)
        w.string(self.serial_number)

    @classmethod
    def _get(cls, r: CdrReader) -> "BatteryState":
        h = _get_header(r)
        floats = [r.get("f32") for _ in range(7)]
        ints = [r.get("u8") for _ in range(3)]
        return cls(h, *floats, *ints, r.get("bool"), r.seq("f32"), r.seq("f32"), r.string(), r.string())


@dataclass(frozen=True, slots=True)
class Imu:
    header: Header = Header()
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    orientation_covariance: tuple[float, ...] = (0.0,) * 9
    angular_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular_velocity_covariance: tuple[float, ...] = (0.0,) * 9
    linear_acceleration: tuple[float, float, float] = (0.0, 0.0, 0.0)
    linear_acceleration_covariance: tuple[float, ...] = (0.0,) * 9

    def _put(self, w: CdrWriter) -> None:
        _put_header(w, self.header)
        for values, n in ((self.orientation, 4), (self.orientation_covariance, 9), (self.angular_velocity, 3),
                          (self.angular_velocity_covariance, 9), (self.linear_acceleration, 3),
                          (self.linear_acceleration_covariance, 9)):
            if len(values) != n:
                raise ValueError(f"Imu field needs {n} values, got {len(values)}")
            w.array("f64", values)

    @classmethod
    def _get(cls, r: CdrReader) -> "Imu":
        h = _get_header(r)
        return cls(h, *(r.array("f64", n) for n in (4, 9, 3, 9, 3, 9)))


@dataclass(frozen=True, slots=True)
class Float32MultiArray:
    """std_msgs/Float32MultiArray; ``dims`` are the layout's (label, size, stride) triples."""

    data: tuple[float, ...] = ()
    dims: tuple[tuple[str, int, int], ...] = ()
    data_offset: int = 0

    def _put(self, w: CdrWriter) -> None:
        w.put("u32", len(self.dims))
        for label, size, stride in self.dims:
            w.string(label)
            w.put("u32", size)
            w.put("u32", stride)
        w.put("u32", self.data_offset)
        w.seq("f32", self.data)

    @classmethod
    def _get(cls, r: CdrReader) -> "Float32MultiArray":
        dims = tuple((r.string(), r.get("u32"), r.get("u32")) for _ in range(r.count()))
        offset = r.get("u32")
        return cls(r.seq("f32"), dims, offset)


@dataclass(frozen=True, slots=True)
class Bool:
    data: bool = False

    def _put(self, w: CdrWriter) -> None:
        w.put("bool", self.data)

    @classmethod
    def _get(cls, r: CdrReader) -> "Bool":
        return cls(r.get("bool"))


TYPE_NAMES: dict[type, str] = {
    JointState: "sensor_msgs::msg::dds_::JointState_",
    Range: "sensor_msgs::msg::dds_::Range_",
    BatteryState: "sensor_msgs::msg::dds_::BatteryState_",
    Imu: "sensor_msgs::msg::dds_::Imu_",
    Float32MultiArray: "std_msgs::msg::dds_::Float32MultiArray_",
    Bool: "std_msgs::msg::dds_::Bool_",
}
CLASS_BY_TYPE_NAME: dict[str, type] = {v: k for k, v in TYPE_NAMES.items()}


def encode(msg: Any) -> bytes:
    w = CdrWriter()
    msg._put(w)
    return bytes(w)


def decode(cls: type, data: bytes) -> Any:
    """``cls`` decoded from ``data``; trailing bytes beyond 7 of padding are an error."""
    r = CdrReader(bytes(data))
    msg = cls._get(r)
    if r.remaining > 7:
        raise CdrError(f"{r.remaining} bytes after a {cls.__name__}")
    return msg

