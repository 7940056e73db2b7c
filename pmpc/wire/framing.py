"""Length-prefixed frames for the robot <-> coordinator link (sans-IO).

A frame is a 4-byte big-endian unsigned body length followed by that many
body bytes. The decoder validates every length prefix *as soon as its four
bytes arrive*, before any of the body is kept, so a peer announcing
0xFFFFFFFF bytes costs nothing: the decoder drops its buffer and stays
poisoned. The buffer as a whole is capped too, so a peer that streams many
small frames to an application that never drains them cannot grow it.

The errors raised here are :class:`pmpc.wire.messages`' protocol errors'
building block: :class:`FrameError` carries an ``error_code`` hint and is
re-raised by the connection as a ``RemoteProtocolError``.
"""

from __future__ import annotations

import struct

__all__ = [
    "HEADER",
    "MAX_FRAME",
    "FrameError",
    "FrameDecoder",
    "encode_frame",
]

#: The length prefix: one big-endian unsigned 32-bit integer.
HEADER = struct.Struct(">I")

#: Largest body accepted or produced (1 MiB). A 4-robot step moves a few KiB.
MAX_FRAME = 1 << 20


class FrameError(Exception):
    """A frame violates the framing rules; ``error_code`` names which one."""

    def __init__(self, message: str, error_code: str) -> None:
        super().__init__(message)
        self.error_code = error_code


def encode_frame(body: bytes, max_frame: int = MAX_FRAME) -> bytes:
    """Prefix ``body`` with its length; refuse bodies the peer would refuse."""
    if not body:
        raise FrameError("empty frame body", "malformed")
    if len(body) > max_frame:
        raise FrameError(f"frame body of {len(body)} bytes exceeds the {max_frame}-byte cap", "oversized")
    return HEADER.pack(len(body)) + body


class FrameDecoder:
    """Incremental frame splitter with bounded memory.

    ``feed`` buffers bytes and validates length prefixes eagerly; errors are
    stored and raised by the next :meth:`next_body`, so feeding never raises
    (h11's ``receive_data`` only buffers, too). ``next_body`` returns one
    complete body or ``None`` when more bytes are needed.
    """

    def __init__(self, max_frame: int = MAX_FRAME, max_buffer: int | None = None) -> None:
        if max_frame < 1:
            raise ValueError("max_frame must be positive")
        self.max_frame = max_frame
        self.max_buffer = max_buffer if max_buffer is not None else 4 * (max_frame + HEADER.size)
        self._buf = bytearray()
        self._scan = 0  # offset of the next frame boundary whose header is not yet checked
        self._error: FrameError | None = None
        self._eof = False

    @property
    def buffered(self) -> int:
        """Bytes held right now (for tests and metrics)."""
        return len(self._buf)

    @property
    def eof(self) -> bool:
        """True once the peer closed its sending side."""
        return self._eof

    def feed(self, data: bytes) -> None:
        """Append ``data``; ``b""`` marks end of stream. Never raises on bad input."""
        if self._error is not None:
            return
        if not data:
            self._eof = True
            return
        if self._eof:
            self._poison(FrameError("data after end of stream", "malformed"))
            return
        self._buf += data
        self._check_headers()

    def next_body(self) -> bytes | None:
        """Pop one complete body, ``None`` if incomplete; raise a stored error."""
        if self._error is not None:
            raise self._error
        if len(self._buf) < HEADER.size:
            return self._at_boundary()
        (length,) = HEADER.unpack_from(self._buf)
        end = HEADER.size + length
        if len(self._buf) < end:
            return self._at_boundary()
        body = bytes(self._buf[HEADER.size:end])
        del self._buf[:end]
        self._scan -= end
        return body

    def _at_boundary(self) -> None:
        if self._eof and self._buf:
            self._poison(FrameError(f"stream ended inside a frame ({len(self._buf)} bytes pending)", "truncated"))
            raise self._error  # type: ignore[misc]
        return None

    def _check_headers(self) -> None:
        while self._scan + HEADER.size <= len(self._buf):
            (length,) = HEADER.unpack_from(self._buf, self._scan)
            if length == 0:
                self._poison(FrameError("zero-length frame", "malformed"))
                return
            if length > self.max_frame:
                self._poison(FrameError(
                    f"frame announces {length} bytes, cap is {self.max_frame}", "oversized"))
                return
            self._scan += HEADER.size + length
        if len(self._buf) > self.max_buffer:
            self._poison(FrameError(f"more than {self.max_buffer} bytes buffered unread", "oversized"))

    def _poison(self, error: FrameError) -> None:
        """Remember the error and drop everything: nothing after it is trusted."""
        self._error = error
        self._buf = bytearray()
        self._scan = 0
