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
        self._body = bytearray()   # unescaped bytes after the flag
        self._in_frame = False
        self._escaped = False
        self._need = -1            # total body length once the header is known

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        out: list[tuple[int, bytes]] = []
        i, n = 0, len(data)
        while i < n:
            if not self._in_frame:
                j = data.find(FLAG, i)
                if j < 0:
                    self.stats.garbage_bytes += n - i
                    return out
                self.stats.garbage_bytes += j - i
                self._start()
                i = j + 1
                continue
            b = data[i]
            i += 1
            if b == FLAG:
                self.stats.cut_frames += 1
                self._start()
                continue
            if self._escaped:
                self._escaped = False
                b ^= XOR
            elif b == ESC:
                self._escaped = True
                continue
            self._body.append(b)
            frame = self._progress()
            if frame is not None:
                out.append(frame)
        return out

    def _start(self) -> None:
        self._in_frame = True
        self._escaped = False
        self._body.clear()
        self._need = -1

    def _progress(self) -> tuple[int, bytes] | None:
        body = self._body
        if self._need < 0:
            if len(body) < 4:
                return None
            length = body[2] | body[3] << 8
            if length > self.max_payload:
                self.stats.oversize += 1
                self._in_frame = False
                return None
            self._need = 4 + length + 2
        if len(body) < self._need:
            return None
        self._in_frame = False
        payload = bytes(body[4:-2])
        crc = body[-2] | body[-1] << 8
        if crc16_arc(payload) != crc:
            self.stats.bad_crc += 1
            return None
        if body[1] != self.local_addr:
            self.stats.other_address += 1
            return None
        self.stats.frames += 1
        return body[0], payload
