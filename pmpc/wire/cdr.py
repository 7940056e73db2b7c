"""Plain CDR (XCDR1), little-endian: the encoding of Micro XRCE-DDS payloads and ROS 2 data.

Every primitive is aligned to its own size (at most 8) relative to the
buffer's origin. Micro XRCE-DDS starts a fresh origin for a sample's data
right after the WRITE_DATA/DATA submessage's 4-byte object request (eProsima
Micro-XRCE-DDS-Client ``write_access.c``: ``ucdr_init_buffer(ub,
ub->iterator, ...)``), and for every binary entity representation; no
encapsulation header is sent over the serial link. Strings are a uint32
length that counts the terminating NUL, the bytes, then the NUL. Sequences
are a uint32 count and the elements.

Pure functions over bytes: :class:`CdrWriter` builds, :class:`CdrReader`
reads and raises :class:`CdrError` (a ``ValueError``) on anything short or
malformed, never another exception type.
"""

from __future__ import annotations

import struct

__all__ = ["CdrError", "CdrWriter", "CdrReader"]

_FORMATS = {"u8": "<B", "i8": "<b", "bool": "<B", "u16": "<H", "i16": "<h", "u32": "<I", "i32": "<i",
            "u64": "<Q", "i64": "<q", "f32": "<f", "f64": "<d"}
_STRUCTS = {k: struct.Struct(v) for k, v in _FORMATS.items()}
#: Longest string or sequence a reader accepts (bounds memory on hostile input).
MAX_COUNT = 1 << 16


class CdrError(ValueError):
    """The bytes are not a valid CDR encoding of the expected type."""


class CdrWriter:
    """Appends aligned little-endian primitives; ``bytes(w)`` is the encoding."""

    __slots__ = ("_buf",)

    def __init__(self) -> None:
        self._buf = bytearray()

    def __bytes__(self) -> bytes:
        return bytes(self._buf)

    def __len__(self) -> int:
        return len(self._buf)

    def align(self, n: int) -> None:
        pad = -len(self._buf) % n
        if pad:
            self._buf += b"\x00" * pad

    def put(self, kind: str, value) -> None:
        """One primitive of ``kind`` (``u8`` ... ``f64``, ``bool``)."""
        st = _STRUCTS[kind]
        self.align(st.size)
        self._buf += st.pack(int(bool(value)) if kind == "bool" else value)

    def raw(self, data: bytes) -> None:
        self._buf += data

    def string(self, text: str) -> None:
        data = text.encode("utf-8")
        self.put("u32", len(data) + 1)
        self._buf += data + b"\x00"

    def octets(self, data: bytes) -> None:
        """sequence<octet>: a count, then the bytes."""
        self.put("u32", len(data))
        self._buf += data

    def seq(self, kind: str, values) -> None:
        """sequence of primitives (one alignment, then packed: they share a size)."""
        values = list(values)
        self.put("u32", len(values))
        if values:
            st = _STRUCTS[kind]
            self.align(st.size)
            self._buf += struct.pack(f"<{len(values)}{_FORMATS[kind][1]}", *values)

    def strings(self, values) -> None:
        values = list(values)
        self.put("u32", len(values))
        for v in values:
            self.string(v)

    def array(self, kind: str, values) -> None:
        """A fixed-size array (no count)."""
        values = list(values)
        if values:
            self.align(_STRUCTS[kind].size)
            self._buf += struct.pack(f"<{len(values)}{_FORMATS[kind][1]}", *values)


class CdrReader:
    """Reads what :class:`CdrWriter` writes; every method raises :class:`CdrError` when short."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes, pos: int = 0) -> None:
        self.data = data
        self.pos = pos

    @property
    def remaining(self) -> int:
        return len(self.data) - self.pos

    def align(self, n: int) -> None:
        self.pos += -self.pos % n

    def _take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise CdrError(f"needs {n} bytes at offset {self.pos}, {max(0, len(self.data) - self.pos)} left")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def get(self, kind: str):
        st = _STRUCTS[kind]
        self.align(st.size)
        value = st.unpack(self._take(st.size))[0]
        if kind == "bool":
            if value > 1:
                raise CdrError(f"bool byte {value} is neither 0 nor 1")
            return bool(value)
        return value

    def raw(self, n: int) -> bytes:
        return self._take(n)

    def count(self) -> int:
        n = self.get("u32")
        if n > MAX_COUNT:
            raise CdrError(f"count {n} exceeds {MAX_COUNT}")
        return n

    def string(self) -> str:
        n = self.count()
        if n == 0:
            return ""  # some writers send an empty string as length 0
        data = self._take(n)
        if data[-1] != 0:
            raise CdrError("string is not NUL-terminated")
        try:
            return data[:-1].decode("utf-8")
        except UnicodeDecodeError as exc:
            raise CdrError(f"string is not UTF-8: {exc.reason}") from None

    def octets(self) -> bytes:
        return self._take(self.count())

    def seq(self, kind: str) -> tuple:
        n = self.count()
        if not n:
            return ()
        st = _STRUCTS[kind]
        self.align(st.size)
        return struct.unpack(f"<{n}{_FORMATS[kind][1]}", self._take(n * st.size))

    def strings(self) -> tuple[str, ...]:
        return tuple(self.string() for _ in range(self.count()))

    def array(self, kind: str, n: int) -> tuple:
        st = _STRUCTS[kind]
        self.align(st.size)
        return struct.unpack(f"<{n}{_FORMATS[kind][1]}", self._take(n * st.size))
