"""Micro XRCE-DDS "stream framing" over a serial line, sans-IO.

Read from eProsima Micro-XRCE-DDS-Client
``src/c/profile/transport/stream_framing/stream_framing_protocol.c``
(commit 0840e720): a frame is

    0x7E | source address | destination address | length (uint16 LE) | payload | CRC-16 (LE)

where everything after the 0x7E flag is escaped: 0x7E and 0x7D are sent as
0x7D followed by the byte XOR 0x20. The CRC is CRC-16/ARC (polynomial 0x8005
reflected, initial value 0) over the unescaped payload only. A 0x7E anywhere
starts a new frame (a reader that sees one mid-frame drops what it had).
The custom transport the micro-ROS CORE2 firmware uses gives both ends
address 0 (``custom_transport.c``: ``uxr_init_framing_io(..., 0x00)``).

:class:`FrameParser` is fed whatever bytes arrived and returns whole
payloads; it never raises on input and counts what it threw away.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, fields

__all__ = ["FLAG", "ESC", "crc16_arc", "encode_frame", "FrameParser", "FramingStats", "MAX_PAYLOAD"]

FLAG = 0x7E
ESC = 0x7D
XOR = 0x20
#: The client's serial MTU is 512 (UXR_CONFIG_CUSTOM_TRANSPORT_MTU); larger claims are noise.
MAX_PAYLOAD = 4096


def _table() -> list[int]:
    out = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        out.append(crc)
    return out


_TABLE = _table()


def crc16_arc(data: bytes, crc: int = 0) -> int:
    """CRC-16/ARC: reflected 0x8005, init 0, no final XOR (``uxr_update_crc``)."""
    table = _TABLE
    for b in data:
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    return crc


def _escape(data: bytes) -> bytes:
    if FLAG not in data and ESC not in data:
        return data
    return data.replace(bytes([ESC]), bytes([ESC, ESC ^ XOR])).replace(bytes([FLAG]), bytes([ESC, FLAG ^ XOR]))


def encode_frame(payload: bytes, src: int = 0, dst: int = 0) -> bytes:
    """One frame carrying ``payload`` from address ``src`` to ``dst``."""
    n = len(payload)
    if n > 0xFFFF:
        raise ValueError(f"payload of {n} bytes exceeds 65535")
    crc = crc16_arc(payload)
    body = bytes((src & 0xFF, dst & 0xFF, n & 0xFF, n >> 8)) + bytes(payload) + bytes((crc & 0xFF, crc >> 8))
    return bytes([FLAG]) + _escape(body)


@dataclass(slots=True)
class FramingStats:
    frames: int = 0
    bad_crc: int = 0
    other_address: int = 0
    oversize: int = 0
    garbage_bytes: int = 0
    cut_frames: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class FrameParser:
    """Incremental reader: ``feed(bytes) -> [(source address, payload), ...]``.

    Frames addressed to another ``local_addr`` are skipped, as the client's
    reader does; ``max_payload`` bounds what a garbled length can make it
    buffer.
    """

    def __init__(self, local_addr: int = 0, max_payload: int = MAX_PAYLOAD):
        self.local_addr = local_addr
        self.max_payload = max_payload
        self.stats = FramingStats()
        self._raw = bytearray()    # escaped bytes since the last flag
        self._in_frame = False

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        """Whole payloads completed by ``data``; the bytes between flags are handled a run at a time."""
        out: list[tuple[int, bytes]] = []
        i, n = 0, len(data)
        while i < n:
            j = data.find(FLAG, i)
            end = n if j < 0 else j
            if self._in_frame:
                self._raw += data[i:end]
                frame = self._try_frame(closing=j >= 0)
                if frame is not None:
                    out.append(frame)
            else:
                self.stats.garbage_bytes += end - i
            if j < 0:
                break
            self._in_frame, self._raw = True, bytearray()
            i = j + 1
        return out

    def _try_frame(self, closing: bool) -> tuple[int, bytes] | None:
        """A frame from the escaped bytes so far, if complete; ``closing``: a flag follows them."""
        raw = bytes(self._raw)
        dangling = (len(raw) - len(raw.rstrip(bytes([ESC])))) % 2 == 1   # an ESC waiting for its byte
        body = _unescape(raw[:-1] if dangling else raw)
        if len(body) < 4:
            if closing and raw:
                self.stats.cut_frames += 1
            return None
        length = body[2] | body[3] << 8
        if length > self.max_payload:
            self.stats.oversize += 1
            self._in_frame = False
            return None
        need = 4 + length + 2
        if len(body) < need:
            if closing:
                self.stats.cut_frames += 1
            return None
        self._in_frame = False
        payload = body[4:need - 2]
        if crc16_arc(payload) != (body[need - 2] | body[need - 1] << 8):
            self.stats.bad_crc += 1
            return None
        if body[1] != self.local_addr:
            self.stats.other_address += 1
            return None
        self.stats.frames += 1
        return body[0], payload


_ESCAPED = re.compile(rb"\x7d(.)", re.S)


def _unescape(raw: bytes) -> bytes:
    """ESC + b is b ^ 0x20 for any b, as the client's reader does (``uxr_get_next_octet``)."""
    if ESC not in raw:
        return raw
    return _ESCAPED.sub(lambda m: bytes((m[1][0] ^ XOR,)), raw)
