"""rosserial protocol v2 framing, sans-IO.

The ROSbot's CORE2 board speaks rosserial (the Hydro+ "v2" protocol) over its
UART. A frame on the wire is::

    0xFF  0xFE  len_lo len_hi  len_chk  topic_lo topic_hi  payload...  chk

with ``len_chk = 255 - ((len_lo + len_hi) % 256)`` and
``chk = 255 - ((topic_lo + topic_hi + sum(payload)) % 256)``; all integers are
little-endian (rosserial_client ``ros/node_handle.h``, ``publish()`` and
``spinOnce()``). The payload is a ROS1-serialised message (see
:mod:`pmpc.wire.ros_msgs`).

This module only turns frames into bytes and bytes into frames. It never
touches a port or a clock: :class:`FrameParser` is fed whatever bytes arrived
and hands out complete, checksum-verified frames, so the same code serves the
emulated boards of the plant simulator and the robot's real link.
"""

from __future__ import annotations

import struct
from collections import deque
from dataclasses import dataclass, fields
from typing import Iterator

__all__ = [
    "SYNC_BYTE",
    "PROTOCOL_VER2",
    "HEADER",
    "HEADER_SIZE",
    "FRAME_OVERHEAD",
    "MAX_TOPIC_ID",
    "TOPIC_PUBLISHER",
    "TOPIC_SUBSCRIBER",
    "TOPIC_SERVICE_SERVER",
    "TOPIC_SERVICE_CLIENT",
    "TOPIC_PARAMETER_REQUEST",
    "TOPIC_LOG",
    "TOPIC_TIME",
    "TOPIC_TX_STOP",
    "FIRST_USER_TOPIC",
    "Frame",
    "FrameParser",
    "ParserStats",
    "encode_frame",
    "topic_request",
    "tx_stop",
]

SYNC_BYTE = 0xFF
#: Second header byte: the protocol version (0xFF up to Groovy, 0xFE since Hydro).
PROTOCOL_VER2 = 0xFE
_SYNC = bytes((SYNC_BYTE, PROTOCOL_VER2))

#: The one definition of the frame header: sync, version, length, length
#: checksum, topic id. Both :func:`encode_frame` and :class:`FrameParser` use it.
HEADER = struct.Struct("<BBHBH")
HEADER_SIZE = HEADER.size  # 7
#: Header plus the trailing checksum byte.
FRAME_OVERHEAD = HEADER_SIZE + 1
MAX_TOPIC_ID = 0xFFFF
_MAX_LENGTH = 0xFFFF

# Reserved topic ids (rosserial_msgs/TopicInfo.msg). A service server is
# announced twice: on TOPIC_SERVICE_SERVER + TOPIC_PUBLISHER (2, its response
# side) and TOPIC_SERVICE_SERVER + TOPIC_SUBSCRIBER (3, its request side).
TOPIC_PUBLISHER = 0
TOPIC_SUBSCRIBER = 1
TOPIC_SERVICE_SERVER = 2
TOPIC_SERVICE_CLIENT = 4
TOPIC_PARAMETER_REQUEST = 6
TOPIC_LOG = 7
TOPIC_TIME = 10
TOPIC_TX_STOP = 11
#: rosserial_client numbers user topics from 100 (subscribers first).
FIRST_USER_TOPIC = 100


_pack_header = HEADER.pack
#: ``bytes((i,))`` for every byte value, so a checksum byte costs no allocation.
_BYTE = tuple(bytes((i,)) for i in range(256))


def _length_checksum(length: int) -> int:
    return 255 - (((length & 0xFF) + (length >> 8)) % 256)


def _body_checksum(topic_id: int, payload: bytes | bytearray | memoryview) -> int:
    return 255 - (((topic_id & 0xFF) + (topic_id >> 8) + sum(payload)) % 256)


@dataclass(frozen=True, slots=True)
class Frame:
    """One verified rosserial frame: the topic id and the raw payload bytes."""

    topic_id: int
    payload: bytes = b""

    def __post_init__(self) -> None:
        if not isinstance(self.topic_id, int) or not 0 <= self.topic_id <= MAX_TOPIC_ID:
            raise ValueError(f"topic id must be an int in 0..65535, got {self.topic_id!r}")
        if not isinstance(self.payload, (bytes, bytearray, memoryview)):
            raise TypeError(f"payload must be bytes, got {type(self.payload).__name__}")
        if len(self.payload) > _MAX_LENGTH:
            raise ValueError(f"payload of {len(self.payload)} bytes exceeds 65535")
        if not isinstance(self.payload, bytes):
            object.__setattr__(self, "payload", bytes(self.payload))

    def encode(self) -> bytes:
        """The frame's bytes on the wire."""
        return encode_frame(self.topic_id, self.payload)


def encode_frame(topic_id: int, payload: bytes = b"") -> bytes:
    """Frame ``payload`` for ``topic_id`` (raises ValueError if it cannot be framed)."""
    if not isinstance(topic_id, int) or not 0 <= topic_id <= MAX_TOPIC_ID:
        raise ValueError(f"topic id must be an int in 0..65535, got {topic_id!r}")
    if type(payload) is not bytes:
        payload = bytes(payload)
    length = len(payload)
    if length > _MAX_LENGTH:
        raise ValueError(f"payload of {length} bytes exceeds 65535")
    head = _pack_header(SYNC_BYTE, PROTOCOL_VER2, length, _length_checksum(length), topic_id)
    return b"".join((head, payload, _BYTE[_body_checksum(topic_id, payload)]))


def topic_request() -> bytes:
    """The host's "announce your topics" request: an empty frame on id 0."""
    return encode_frame(TOPIC_PUBLISHER, b"")


def tx_stop() -> bytes:
    """The host's "I am going away" frame (id 11); the board then disconnects."""
    return encode_frame(TOPIC_TX_STOP, b"")


@dataclass(slots=True)
class ParserStats:
    """Counters of what a :class:`FrameParser` accepted and threw away.

    ``garbage_bytes`` counts every discarded byte (noise before a sync and the
    first byte of each rejected header); the ``bad_*``/``oversize`` counters
    count rejected frame candidates. Readable as attributes or ``stats["name"]``.
    """

    frames: int = 0
    bad_length_checksum: int = 0
    bad_checksum: int = 0
    garbage_bytes: int = 0
    oversize: int = 0

    def __getitem__(self, name: str) -> int:
        if name not in self.as_dict():
            raise KeyError(name)
        return int(getattr(self, name))

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict (for logs and diagnostics)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


class FrameParser:
    """Incremental rosserial frame decoder: bytes in, verified frames out.

    ``feed()`` may be given any slice of the stream (a byte, a burst, noise).
    Candidates are rejected on a bad length checksum, a length above
    ``max_payload`` or a bad body checksum; after a rejection the parser
    drops only the candidate's first byte and searches again, so a good frame
    that started inside a corrupt one is still found. Memory is bounded: the
    partial-frame buffer never holds more than ``HEADER_SIZE + max_payload + 1``
    bytes, however much is fed at once. Completed frames queue until drained.
    """

    def __init__(self, max_payload: int = 4096) -> None:
        if not isinstance(max_payload, int) or not 0 <= max_payload <= _MAX_LENGTH:
            raise ValueError(f"max_payload must be an int in 0..65535, got {max_payload!r}")
        self.max_payload = max_payload
        self.stats = ParserStats()
        self._buf = bytearray()
        self._limit = FRAME_OVERHEAD + max_payload
        self._frames: deque[Frame] = deque()

    @property
    def buffered(self) -> int:
        """Bytes of an incomplete frame currently held (never above the limit)."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> None:
        """Take the next bytes of the stream; complete frames become available."""
        view = memoryview(bytes(data))
        pos = 0
        while pos < len(view):
            room = self._limit - len(self._buf)
            self._buf += view[pos : pos + room]
            pos += room
            self._scan()

    def next_frame(self) -> Frame | None:
        """The oldest complete frame, or None if more bytes are needed."""
        return self._frames.popleft() if self._frames else None

    def frames(self) -> Iterator[Frame]:
        """Drain every complete frame, oldest first."""
        while self._frames:
            yield self._frames.popleft()

    def reset(self) -> None:
        """Drop a partial frame (e.g. after an inter-byte timeout), keep queued frames."""
        self.stats.garbage_bytes += len(self._buf)
        self._buf.clear()

    def _discard(self, count: int) -> None:
        self.stats.garbage_bytes += count
        del self._buf[:count]

    def _scan(self) -> None:
        """Extract every complete frame from the buffer; keep only a possible prefix."""
        buf = self._buf
        while buf:
            start = buf.find(_SYNC)
            if start < 0:
                # Keep a trailing 0xFF: it may be the first half of the next sync.
                self._discard(len(buf) - (1 if buf[-1] == SYNC_BYTE else 0))
                return
            if start:
                self._discard(start)
            if len(buf) < HEADER_SIZE:
                return
            _, _, length, length_chk, topic_id = HEADER.unpack_from(buf)
            if _length_checksum(length) != length_chk:
                self.stats.bad_length_checksum += 1
                self._discard(1)
                continue
            if length > self.max_payload:
                self.stats.oversize += 1
                self._discard(1)
                continue
            end = HEADER_SIZE + length
            if len(buf) <= end:
                return
            payload = bytes(buf[HEADER_SIZE:end])
            if _body_checksum(topic_id, payload) != buf[end]:
                self.stats.bad_checksum += 1
                self._discard(1)
                continue
            del buf[: end + 1]
            self.stats.frames += 1
            self._frames.append(Frame(topic_id, payload))
