"""DDS-XRCE messages and the submessages the micro-ROS CORE2 firmware uses, sans-IO.

Read from eProsima Micro-XRCE-DDS-Client (commit 0840e720):
``src/c/core/serialization/xrce_header.c`` (message header: session id u8,
stream id u8, sequence number u16 always little-endian, then a 4-byte client
key only when the session id is below 0x80), ``submessage_internal.h`` (ids,
flags), ``xrce_types.c`` (payloads), ``object_id.c`` (an object id is 12 bits
of id and 4 bits of kind in two bytes), ``create_entities_bin.c`` and
``common_create_entities.c`` (binary entity representations), ``util/ping.c``
(a ping is GET_INFO with request id 10 on the agent object, answered by
INFO). Submessages start on 4-byte boundaries of the message; a
submessage's flags bit 0 says little-endian (the CORE2 is little-endian and
so is everything this module writes); CREATE carries the creation mode in
its flags (``UXR_REUSE`` 0x02, ``UXR_REPLACE`` 0x04).

Decoding raises :class:`XrceError` (a ``ValueError``) on malformed input
and nothing else; :func:`decode_message` returns submessages raw, so an
unknown submessage id is the caller's to skip.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from pmpc.wire.cdr import CdrError, CdrReader, CdrWriter

__all__ = [
    "XrceError", "Submessage", "Message", "encode_message", "decode_message", "ObjectId", "Kind", "Sub",
    "CreateClient", "StatusAgent", "Create", "Status", "Delete", "WriteData", "Data", "ReadData",
    "Heartbeat", "AckNack", "Timestamp", "TimestampReply", "GetInfo", "Info",
    "ParticipantBin", "TopicBin", "PubSubBin", "EndpointBin", "decode_payload", "PAYLOADS",
    "SESSION_NO_KEY", "STREAM_NONE", "STREAM_BEST_EFFORT", "STREAM_RELIABLE", "is_reliable_stream",
    "STATUS_OK", "REUSE", "REPLACE", "FLAG_LE", "PING_REQUEST_ID", "OBJECTID_AGENT", "OBJECTID_CLIENT",
]

SESSION_NO_KEY = 0x80        # session ids >= 0x80 carry no client key in the header
STREAM_NONE = 0x00           # built-in stream (session, pings, time, acknacks)
STREAM_BEST_EFFORT = 0x01    # the first best-effort stream (1..127)
STREAM_RELIABLE = 0x80       # the first reliable stream (128..255)
FLAG_LE = 0x01
REUSE, REPLACE = 0x02, 0x04
STATUS_OK = 0x00
PING_REQUEST_ID = 10
XRCE_COOKIE = b"XRCE"
XRCE_VERSION = (1, 0)
VENDOR_EPROSIMA = (0x01, 0x0F)
FORMAT_DATA = 0x00
REPR_BY_REFERENCE, REPR_AS_XML, REPR_IN_BINARY = 1, 2, 3


class XrceError(ValueError):
    """Bytes that are not a well-formed XRCE message or payload."""


class Sub:
    """Submessage ids (``submessage_internal.h``)."""

    CREATE_CLIENT, CREATE, GET_INFO, DELETE, STATUS_AGENT, STATUS, INFO = 0, 1, 2, 3, 4, 5, 6
    WRITE_DATA, READ_DATA, DATA, ACKNACK, HEARTBEAT, RESET, FRAGMENT = 7, 8, 9, 10, 11, 12, 13
    TIMESTAMP, TIMESTAMP_REPLY = 14, 15


class Kind:
    """Object kinds (``xrce_types.h`` DDS_XRCE_OBJK_*)."""

    PARTICIPANT, TOPIC, PUBLISHER, SUBSCRIBER, DATAWRITER, DATAREADER = 1, 2, 3, 4, 5, 6
    REQUESTER, REPLIER, TYPE, QOSPROFILE, APPLICATION, AGENT, CLIENT = 7, 8, 10, 11, 12, 13, 14


def is_reliable_stream(stream_id: int) -> bool:
    return stream_id >= STREAM_RELIABLE


@dataclass(frozen=True, slots=True)
class ObjectId:
    id: int
    kind: int

    def raw(self) -> bytes:
        return bytes(((self.id >> 4) & 0xFF, ((self.id << 4) & 0xF0) | (self.kind & 0x0F)))

    @classmethod
    def from_raw(cls, raw: bytes) -> "ObjectId":
        return cls((raw[0] << 4) | (raw[1] >> 4), raw[1] & 0x0F)


OBJECTID_AGENT = ObjectId.from_raw(b"\xff\xfd")
OBJECTID_CLIENT = ObjectId.from_raw(b"\xff\xfe")


@dataclass(frozen=True, slots=True)
class Submessage:
    id: int
    flags: int
    payload: bytes


@dataclass(frozen=True, slots=True)
class Message:
    session_id: int
    stream_id: int
    seq: int
    submessages: tuple[Submessage, ...]
    client_key: bytes = b""


def encode_message(msg: Message) -> bytes:
    out = bytearray((msg.session_id, msg.stream_id, msg.seq & 0xFF, (msg.seq >> 8) & 0xFF))
    if msg.session_id < SESSION_NO_KEY:
        if len(msg.client_key) != 4:
            raise ValueError("a session id below 0x80 needs a 4-byte client key")
        out += msg.client_key
    for sm in msg.submessages:
        out += b"\x00" * (-len(out) % 4)
        n = len(sm.payload)
        out += bytes((sm.id, sm.flags, n & 0xFF, n >> 8)) + sm.payload
    return bytes(out)


def decode_message(data: bytes) -> Message:
    """Header and raw submessages; a submessage whose length runs past the end is an error."""
    if len(data) < 4:
        raise XrceError(f"message of {len(data)} bytes is shorter than its header")
    session_id, stream_id = data[0], data[1]
    seq = data[2] | data[3] << 8
    pos, key = 4, b""
    if session_id < SESSION_NO_KEY:
        if len(data) < 8:
            raise XrceError("message too short for its client key")
        key, pos = bytes(data[4:8]), 8
    subs = []
    while True:
        pos += -pos % 4
        if pos + 4 > len(data):
            break
        sid, flags, n = data[pos], data[pos + 1], data[pos + 2] | data[pos + 3] << 8
        pos += 4
        if pos + n > len(data):
            raise XrceError(f"submessage {sid} claims {n} bytes, {len(data) - pos} left")
        subs.append(Submessage(sid, flags, bytes(data[pos:pos + n])))
        pos += n
    if not subs:
        raise XrceError("message without a submessage")
    return Message(session_id, stream_id, seq, tuple(subs), key)


# -- payloads -------------------------------------------------------------------------


def _request(w: CdrWriter, request_id: int, obj: ObjectId) -> None:
    w.raw(bytes(((request_id >> 8) & 0xFF, request_id & 0xFF)) + obj.raw())


def _get_request(r: CdrReader) -> tuple[int, ObjectId]:
    raw = r.raw(4)
    return raw[0] << 8 | raw[1], ObjectId.from_raw(raw[2:])


def _opt(w: CdrWriter, kind: str, value: Any) -> None:
    w.put("bool", value is not None)
    if value is not None:
        w.string(value) if kind == "str" else w.put(kind, value)


def _get_opt(r: CdrReader, kind: str) -> Any:
    if not r.get("bool"):
        return None
    return r.string() if kind == "str" else r.get(kind)


class _Payload:
    ID: ClassVar[int]
    FLAGS: ClassVar[int] = FLAG_LE

    def put(self, w: CdrWriter) -> None:  # pragma: no cover - every payload overrides it
        raise NotImplementedError

    def encode(self) -> bytes:
        w = CdrWriter()
        self.put(w)
        return bytes(w)

    def submessage(self, flags: int | None = None) -> Submessage:
        return Submessage(self.ID, self.FLAGS if flags is None else flags, self.encode())


@dataclass(frozen=True, slots=True)
class CreateClient(_Payload):
    ID: ClassVar[int] = Sub.CREATE_CLIENT
    client_key: bytes
    session_id: int
    mtu: int = 512
    properties: tuple[tuple[str, str], ...] = ()
    cookie: bytes = XRCE_COOKIE
    version: tuple[int, int] = XRCE_VERSION
    vendor: tuple[int, int] = VENDOR_EPROSIMA

    def put(self, w: CdrWriter) -> None:
        w.raw(self.cookie + bytes(self.version) + bytes(self.vendor) + self.client_key)
        w.put("u8", self.session_id)
        w.put("bool", bool(self.properties))
        if self.properties:
            w.put("u32", len(self.properties))
            for name, value in self.properties:
                w.string(name)
                w.string(value)
        w.put("u16", self.mtu)

    @classmethod
    def get(cls, r: CdrReader) -> "CreateClient":
        cookie, version, vendor, key = r.raw(4), tuple(r.raw(2)), tuple(r.raw(2)), r.raw(4)
        session_id = r.get("u8")
        props: tuple = ()
        if r.get("bool"):
            props = tuple((r.string(), r.string()) for _ in range(r.count()))
        return cls(key, session_id, r.get("u16"), props, cookie, version, vendor)  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class StatusAgent(_Payload):
    ID: ClassVar[int] = Sub.STATUS_AGENT
    status: int = STATUS_OK
    implementation_status: int = 0
    cookie: bytes = XRCE_COOKIE
    version: tuple[int, int] = XRCE_VERSION
    vendor: tuple[int, int] = VENDOR_EPROSIMA

    def put(self, w: CdrWriter) -> None:
        w.raw(bytes((self.status, self.implementation_status)) + self.cookie + bytes(self.version)
              + bytes(self.vendor))
        w.put("bool", False)

    @classmethod
    def get(cls, r: CdrReader) -> "StatusAgent":
        status, impl = r.get("u8"), r.get("u8")
        cookie, version, vendor = r.raw(4), tuple(r.raw(2)), tuple(r.raw(2))
        r.get("bool")
        return cls(status, impl, cookie, version, vendor)  # type: ignore[arg-type]


# Binary representations of entities (each its own CDR buffer, ``create_entities_bin.c``).

@dataclass(frozen=True, slots=True)
class ParticipantBin:
    name: str | None = None          # the node name, sent as the qos profile reference
    domain_reference: str | None = None

    def encode(self) -> bytes:
        w = CdrWriter()
        _opt(w, "str", self.domain_reference)
        _opt(w, "str", self.name)
        return bytes(w)

    @classmethod
    def decode(cls, data: bytes) -> "ParticipantBin":
        r = CdrReader(data)
        domain = _get_opt(r, "str")
        return cls(_get_opt(r, "str"), domain)


@dataclass(frozen=True, slots=True)
class TopicBin:
    topic_name: str
    type_name: str | None = None
    type_reference: str | None = None

    def encode(self) -> bytes:
        w = CdrWriter()
        w.string(self.topic_name)
        _opt(w, "str", self.type_reference)
        _opt(w, "str", self.type_name)
        return bytes(w)

    @classmethod
    def decode(cls, data: bytes) -> "TopicBin":
        r = CdrReader(data)
        name = r.string()
        ref = _get_opt(r, "str")
        return cls(name, _get_opt(r, "str"), ref)


@dataclass(frozen=True, slots=True)
class PubSubBin:
    """A publisher's or subscriber's binary form (rmw_microxrcedds sends neither name nor qos)."""

    name: str | None = None

    def encode(self) -> bytes:
        w = CdrWriter()
        _opt(w, "str", self.name)
        w.put("bool", False)
        return bytes(w)

    @classmethod
    def decode(cls, data: bytes) -> "PubSubBin":
        r = CdrReader(data)
        name = _get_opt(r, "str")
        if r.get("bool"):   # qos (xrce_types.c): optional partitions, optional group data; not kept
            if r.get("bool"):
                r.strings()
            if r.get("bool"):
                r.octets()
        return cls(name)


QOS_RELIABLE, QOS_KEEP_LAST, QOS_TRANSIENT_LOCAL = 0x01, 0x02, 0x08


@dataclass(frozen=True, slots=True)
class EndpointBin:
    """A datawriter's or datareader's binary form: its topic and QoS (``OBJK_Endpoint_QosBinary``)."""

    topic: ObjectId
    qos_flags: int | None = None      # None: no qos at all
    history_depth: int | None = None
    writer: bool = True

    @property
    def reliable(self) -> bool:
        return bool((self.qos_flags or 0) & QOS_RELIABLE)

    def encode(self) -> bytes:
        w = CdrWriter()
        w.raw(self.topic.raw())
        w.put("bool", self.qos_flags is not None)
        if self.qos_flags is not None:
            w.put("u16", self.qos_flags)
            _opt(w, "u16", self.history_depth)
            for _ in range(3):            # deadline, lifespan, user data
                w.put("bool", False)
            for _ in range(1 if self.writer else 2):  # ownership strength | time filter, content filter
                w.put("bool", False)
        return bytes(w)

    @classmethod
    def decode(cls, data: bytes, writer: bool) -> "EndpointBin":
        r = CdrReader(data)
        topic = ObjectId.from_raw(r.raw(2))
        if not r.get("bool"):
            return cls(topic, None, None, writer)
        flags = r.get("u16")
        depth = _get_opt(r, "u16")
        _get_opt(r, "u32")
        _get_opt(r, "u32")
        if r.get("bool"):
            r.octets()
        if writer:
            _get_opt(r, "u64")
        else:
            _get_opt(r, "u64")
            _get_opt(r, "str")
        return cls(topic, flags, depth, writer)


_PARENT_KINDS = {Kind.TOPIC, Kind.PUBLISHER, Kind.SUBSCRIBER, Kind.DATAWRITER, Kind.DATAREADER}


@dataclass(frozen=True, slots=True)
class Create(_Payload):
    """CREATE: ``representation`` is the binary blob (``fmt`` 3) or a reference/XML string.

    ``parent`` is the participant (topic, publisher, subscriber), the
    publisher (datawriter) or the subscriber (datareader); a participant
    carries ``domain_id`` instead.
    """

    ID: ClassVar[int] = Sub.CREATE
    request_id: int
    object_id: ObjectId
    representation: bytes | str
    parent: ObjectId | None = None
    domain_id: int = 0
    mode: int = REUSE | REPLACE

    @property
    def fmt(self) -> int:
        return REPR_IN_BINARY if isinstance(self.representation, bytes) else REPR_BY_REFERENCE

    def submessage(self, flags: int | None = None) -> Submessage:
        return Submessage(self.ID, FLAG_LE | self.mode if flags is None else flags, self.encode())

    def put(self, w: CdrWriter) -> None:
        _request(w, self.request_id, self.object_id)
        w.put("u8", self.object_id.kind)
        w.put("u8", self.fmt)
        if isinstance(self.representation, bytes):
            w.octets(self.representation)
        else:
            w.string(self.representation)
        if self.object_id.kind == Kind.PARTICIPANT:
            w.put("i16", self.domain_id)
        elif self.object_id.kind in _PARENT_KINDS:
            w.raw((self.parent or ObjectId(0, 0)).raw())

    @classmethod
    def get(cls, r: CdrReader, flags: int = 0) -> "Create":
        request_id, obj = _get_request(r)
        kind, fmt = r.get("u8"), r.get("u8")
        if kind != obj.kind:
            raise XrceError(f"CREATE of kind {kind} for an object id of kind {obj.kind}")
        if fmt == REPR_IN_BINARY:
            rep: bytes | str = r.octets()
        elif fmt in (REPR_BY_REFERENCE, REPR_AS_XML):
            rep = r.string()
        else:
            raise XrceError(f"unknown representation format {fmt}")
        parent, domain = None, 0
        if kind == Kind.PARTICIPANT:
            domain = r.get("i16")
        elif kind in _PARENT_KINDS:
            parent = ObjectId.from_raw(r.raw(2))
        return cls(request_id, obj, rep, parent, domain, flags & (REUSE | REPLACE))


@dataclass(frozen=True, slots=True)
class Status(_Payload):
    ID: ClassVar[int] = Sub.STATUS
    request_id: int
    object_id: ObjectId
    status: int = STATUS_OK
    implementation_status: int = 0

    def put(self, w: CdrWriter) -> None:
        _request(w, self.request_id, self.object_id)
        w.raw(bytes((self.status, self.implementation_status)))

    @classmethod
    def get(cls, r: CdrReader, flags: int = 0) -> "Status":
        request_id, obj = _get_request(r)
        status, impl = r.raw(2)
        return cls(request_id, obj, status, impl)


@dataclass(frozen=True, slots=True)
class Delete(_Payload):
    ID: ClassVar[int] = Sub.DELETE
    request_id: int
    object_id: ObjectId

    def put(self, w: CdrWriter) -> None:
        _request(w, self.request_id, self.object_id)

    @classmethod
    def get(cls, r: CdrReader, flags: int = 0) -> "Delete":
        return cls(*_get_request(r))


@dataclass(frozen=True, slots=True)
class WriteData(_Payload):
    """WRITE_DATA in FORMAT_DATA: one sample, ``data`` its CDR with its own origin."""

    ID: ClassVar[int] = Sub.WRITE_DATA
    request_id: int
    object_id: ObjectId
    data: bytes

    def put(self, w: CdrWriter) -> None:
        _request(w, self.request_id, self.object_id)
        w.raw(self.data)

    @classmethod
    def get(cls, r: CdrReader, flags: int = 0) -> "WriteData":
        if flags & 0x0E != FORMAT_DATA:
            raise XrceError(f"data format {flags & 0x0E:#x} is not FORMAT_DATA")
        request_id, obj = _get_request(r)
        return cls(request_id, obj, r.raw(r.remaining))


@dataclass(frozen=True, slots=True)
class Data(WriteData):
    ID: ClassVar[int] = Sub.DATA


@dataclass(frozen=True, slots=True)
class ReadData(_Payload):
    ID: ClassVar[int] = Sub.READ_DATA
    request_id: int
    object_id: ObjectId
    preferred_stream_id: int
    data_format: int = FORMAT_DATA
    delivery: tuple[int, int, int, int] | None = (0xFFFF, 0, 0, 0)
    content_filter: str | None = None

    def put(self, w: CdrWriter) -> None:
        _request(w, self.request_id, self.object_id)
        w.put("u8", self.preferred_stream_id)
        w.put("u8", self.data_format)
        _opt(w, "str", self.content_filter)
        w.put("bool", self.delivery is not None)
        for v in self.delivery or ():
            w.put("u16", v)

    @classmethod
    def get(cls, r: CdrReader, flags: int = 0) -> "ReadData":
        request_id, obj = _get_request(r)
        stream, fmt = r.get("u8"), r.get("u8")
        content = _get_opt(r, "str")
        delivery = tuple(r.get("u16") for _ in range(4)) if r.get("bool") else None
        return cls(request_id, obj, stream, fmt, delivery, content)  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class Heartbeat(_Payload):
    ID: ClassVar[int] = Sub.HEARTBEAT
    first_unacked: int
    last_unacked: int
    stream_id: int

    def put(self, w: CdrWriter) -> None:
        w.put("u16", self.first_unacked)
        w.put("u16", self.last_unacked)
        w.put("u8", self.stream_id)

    @classmethod
    def get(cls, r: CdrReader, flags: int = 0) -> "Heartbeat":
        return cls(r.get("u16"), r.get("u16"), r.get("u8"))


@dataclass(frozen=True, slots=True)
class AckNack(_Payload):
    """``nack_bitmap`` bit i: sequence number first_unacked + i is missing (sent high byte first)."""

    ID: ClassVar[int] = Sub.ACKNACK
    first_unacked: int
    nack_bitmap: int
    stream_id: int

    def put(self, w: CdrWriter) -> None:
        w.put("u16", self.first_unacked)
        w.raw(bytes(((self.nack_bitmap >> 8) & 0xFF, self.nack_bitmap & 0xFF)))
        w.put("u8", self.stream_id)

    @classmethod
    def get(cls, r: CdrReader, flags: int = 0) -> "AckNack":
        first = r.get("u16")
        hi, lo = r.raw(2)
        return cls(first, hi << 8 | lo, r.get("u8"))


@dataclass(frozen=True, slots=True)
class Timestamp(_Payload):
    ID: ClassVar[int] = Sub.TIMESTAMP
    sec: int
    nanosec: int

    def put(self, w: CdrWriter) -> None:
        w.put("i32", self.sec)
        w.put("u32", self.nanosec)

    @classmethod
    def get(cls, r: CdrReader, flags: int = 0) -> "Timestamp":
        return cls(r.get("i32"), r.get("u32"))


@dataclass(frozen=True, slots=True)
class TimestampReply(_Payload):
    """Times as (sec, nanosec): the agent's transmit and receive, the client's originate."""

    ID: ClassVar[int] = Sub.TIMESTAMP_REPLY
    transmit: tuple[int, int]
    receive: tuple[int, int]
    originate: tuple[int, int]

    def put(self, w: CdrWriter) -> None:
        for sec, nsec in (self.transmit, self.receive, self.originate):
            w.put("i32", sec)
            w.put("u32", nsec)

    @classmethod
    def get(cls, r: CdrReader, flags: int = 0) -> "TimestampReply":
        t = [(r.get("i32"), r.get("u32")) for _ in range(3)]
        return cls(t[0], t[1], t[2])


@dataclass(frozen=True, slots=True)
class GetInfo(_Payload):
    ID: ClassVar[int] = Sub.GET_INFO
    request_id: int = PING_REQUEST_ID
    object_id: ObjectId = OBJECTID_AGENT
    info_mask: int = 1 << 1   # INFO_ACTIVITY

    def put(self, w: CdrWriter) -> None:
        _request(w, self.request_id, self.object_id)
        w.put("u32", self.info_mask)

    @classmethod
    def get(cls, r: CdrReader, flags: int = 0) -> "GetInfo":
        request_id, obj = _get_request(r)
        return cls(request_id, obj, r.get("u32"))


@dataclass(frozen=True, slots=True)
class Info(_Payload):
    """INFO answering a ping: the agent's activity (availability, no locators)."""

    ID: ClassVar[int] = Sub.INFO
    request_id: int = PING_REQUEST_ID
    object_id: ObjectId = OBJECTID_AGENT
    status: int = STATUS_OK
    availability: int = 1

    def put(self, w: CdrWriter) -> None:
        _request(w, self.request_id, self.object_id)
        w.raw(bytes((self.status, 0)))
        w.put("bool", False)          # no config
        w.put("bool", True)           # activity
        w.put("u8", Kind.AGENT)
        w.put("i16", self.availability)
        w.put("u32", 0)               # no transport locators

    @classmethod
    def get(cls, r: CdrReader, flags: int = 0) -> "Info":
        request_id, obj = _get_request(r)
        status, _impl = r.raw(2)
        if r.get("bool"):
            raise XrceError("INFO with a configuration is not used by this client")
        availability = 0
        if r.get("bool") and r.get("u8") == Kind.AGENT:
            availability = r.get("i16")
        return cls(request_id, obj, status, availability)


PAYLOADS: dict[int, Any] = {cls.ID: cls for cls in (CreateClient, StatusAgent, Create, Status, Delete, WriteData,
                                                    Data, ReadData, Heartbeat, AckNack, Timestamp, TimestampReply,
                                                    GetInfo, Info)}


def decode_payload(sm: Submessage) -> Any:
    """The payload object of a known submessage (None for an unknown id); XrceError if malformed."""
    cls = PAYLOADS.get(sm.id)
    if cls is None:
        return None
    if not sm.flags & FLAG_LE:
        raise XrceError(f"submessage {sm.id} is big-endian; this link is little-endian only")
    r = CdrReader(sm.payload)
    try:
        if cls in (CreateClient, StatusAgent):
            return cls.get(r)
        return cls.get(r, sm.flags)
    except CdrError as exc:
        raise XrceError(f"submessage {sm.id}: {exc}") from None

