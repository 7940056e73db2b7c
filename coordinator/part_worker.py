"""A worker process that holds part of the column tables (multi-core coordinator).

Why processes: one iteration is ~200-600 independent 4096-bit modular
multiplications of a few microseconds each. Threads cannot share them out:
gmpy2 releases the GIL per operation, and handing the GIL back and forth
every few microseconds costs more than it saves (measured: no gain). A
worker process owns the tables of its share of the columns (built there, in
parallel with the parent's), gets the iteration's public exponents ``k``,
and answers with its partial products, one per block: two small pipe
messages per iteration (~0.1 ms) against half the multiplications.

Wire format on the pipe (the codec is pure; the parent is the only peer):
every frame is a 4-byte big-endian length and a payload whose first byte is
its type.

- ``I`` init: ``>BBHHH`` window, table positions, modulus bytes ``L``,
  blocks, entries; then each block's modulus ``n_b`` (``L`` bytes each: a
  block is under its owner's key); then per entry ``>HH`` block,
  column and the ciphertext (``2L`` bytes). Answered by ``R`` (ready).
- ``K`` iteration: ``>H`` count and ``count`` signed 64-bit exponents.
  Answered by ``P``: ``>H`` count and ``count`` partial products (``2L``
  bytes each) or ``E`` and a UTF-8 reason.
- ``Q`` quit (no answer).

Run as ``python -m coordinator.part_worker``: frames on stdin/stdout, logs
on stderr. Used by :class:`coordinator.affine.EncryptedAffineMap`.
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import threading
from dataclasses import dataclass
from typing import BinaryIO, Mapping, Sequence

__all__ = ["PartWorkerError", "InitFrame", "encode_frame", "read_frame", "encode_init",
           "decode_init", "encode_exponents", "decode_exponents", "encode_partials",
           "decode_partials", "RemotePart", "serve"]

_LEN = struct.Struct(">I")
_INIT = struct.Struct(">BBHHH")
_ENTRY = struct.Struct(">HH")
_COUNT = struct.Struct(">H")
#: Largest frame accepted (an init for thousands of 4096-bit columns fits).
MAX_FRAME = 64 * 2**20
_INT64 = 1 << 63


class PartWorkerError(RuntimeError):
    """The worker process failed, died or answered something malformed."""


@dataclass(frozen=True)
class InitFrame:
    window: int
    positions: int
    moduli: tuple[int, ...]
    columns: dict[tuple[int, int], int]


# --- codec (pure) -------------------------------------------------------------
def encode_frame(payload: bytes) -> bytes:
    """Length-prefix one payload."""
    if len(payload) > MAX_FRAME:
        raise PartWorkerError(f"frame of {len(payload)} bytes exceeds {MAX_FRAME}")
    return _LEN.pack(len(payload)) + payload


def _width(n: int) -> int:
    return (int(n).bit_length() + 7) // 8


def encode_init(window: int, positions: int, moduli: Sequence[int],
                columns: Mapping[tuple[int, int], int]) -> bytes:
    """``moduli``: ``n`` of every block's key, in block order (all of one width)."""
    L = _width(max(moduli))
    parts = [b"I", _INIT.pack(window, positions, L, len(moduli), len(columns))]
    parts += [int(n).to_bytes(L, "big") for n in moduli]
    for (b, j), c in sorted(columns.items()):
        parts += [_ENTRY.pack(b, j), int(c).to_bytes(2 * L, "big")]
    return b"".join(parts)


def decode_init(payload: bytes) -> InitFrame:
    if payload[:1] != b"I" or len(payload) < 1 + _INIT.size:
        raise PartWorkerError("not an init frame")
    window, positions, L, n_blocks, count = _INIT.unpack_from(payload, 1)
    if not 2 <= window <= 12 or positions < 1 or L < 1 or n_blocks < 1:
        raise PartWorkerError("init frame has an impossible window, table size, modulus or block count")
    off = 1 + _INIT.size
    if len(payload) != off + n_blocks * L + count * (_ENTRY.size + 2 * L):
        raise PartWorkerError("init frame length does not match its header")
    moduli = tuple(int.from_bytes(payload[off + i * L:off + (i + 1) * L], "big") for i in range(n_blocks))
    if any(n < 3 for n in moduli):
        raise PartWorkerError("init frame has an impossible modulus")
    off += n_blocks * L
    columns = {}
    for _ in range(count):
        b, j = _ENTRY.unpack_from(payload, off)
        off += _ENTRY.size
        columns[(b, j)] = int.from_bytes(payload[off:off + 2 * L], "big")
        off += 2 * L
    return InitFrame(window, positions, moduli, columns)


def encode_exponents(k: Sequence[int]) -> bytes:
    if any(not -_INT64 <= int(v) < _INT64 for v in k):
        raise PartWorkerError("exponent does not fit 64 bits")
    return b"K" + _COUNT.pack(len(k)) + struct.pack(f">{len(k)}q", *k)


def decode_exponents(payload: bytes) -> list[int]:
    if payload[:1] != b"K" or len(payload) < 3:
        raise PartWorkerError("not an exponent frame")
    (count,) = _COUNT.unpack_from(payload, 1)
    if len(payload) != 3 + 8 * count:
        raise PartWorkerError("exponent frame length does not match its count")
    return list(struct.unpack_from(f">{count}q", payload, 3))


def encode_partials(values: Sequence[int], width: int) -> bytes:
    return b"P" + _COUNT.pack(len(values)) + b"".join(int(v).to_bytes(width, "big") for v in values)


def decode_partials(payload: bytes, width: int, count: int) -> list[int]:
    if payload[:1] == b"E":
        raise PartWorkerError("worker failed: " + payload[1:].decode("utf-8", "replace"))
    if payload[:1] != b"P" or len(payload) != 3 + count * width or _COUNT.unpack_from(payload, 1)[0] != count:
        raise PartWorkerError("malformed partials frame")
    return [int.from_bytes(payload[3 + i * width:3 + (i + 1) * width], "big") for i in range(count)]


def read_frame(stream: BinaryIO) -> bytes:
    """One payload from ``stream``; :class:`PartWorkerError` on EOF or an oversized length."""
    head = stream.read(_LEN.size)
    if len(head) < _LEN.size:
        raise PartWorkerError("pipe closed")
    (size,) = _LEN.unpack(head)
    if size > MAX_FRAME:
        raise PartWorkerError(f"frame length {size} exceeds {MAX_FRAME}")
    payload = stream.read(size)
    if len(payload) < size:
        raise PartWorkerError("pipe closed mid-frame")
    return payload


# --- the worker process ---------------------------------------------------------
def serve(inp: BinaryIO, out: BinaryIO) -> int:
    """The worker loop: init, then one ``P`` answer per ``K`` until ``Q`` or EOF."""
    import gmpy2

    from coordinator.column_tables import ColumnPart

    try:
        init = decode_init(read_frame(inp))
    except PartWorkerError as exc:
        print(f"pmpc part worker: {exc}", file=sys.stderr)
        return 2
    width = 2 * _width(max(init.moduli))
    part = ColumnPart([gmpy2.mpz(n) ** 2 for n in init.moduli], init.columns, init.window, init.positions)
    out.write(encode_frame(b"R"))
    out.flush()
    while True:
        try:
            payload = read_frame(inp)
        except PartWorkerError:
            return 0
        if payload[:1] == b"Q":
            return 0
        try:
            values = part.partials(decode_exponents(payload))
            reply = encode_partials(values, width)
        except Exception as exc:  # answer, never die: the parent decides what to do
            reply = b"E" + f"{type(exc).__name__}: {exc}".encode()
        out.write(encode_frame(reply))
        out.flush()


class RemotePart:
    """The parent's handle on one worker process (see module docstring).

    The init frame is written from a helper thread so the parent can build
    its own tables meanwhile; :meth:`wait_ready` joins it.
    """

    def __init__(self, window: int, positions: int, moduli: Sequence[int],
                 columns: Mapping[tuple[int, int], int]) -> None:
        self.n_blocks = len(moduli)
        self.width = 2 * _width(max(moduli))
        self.columns = dict(columns)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
        self.proc = subprocess.Popen([sys.executable, "-m", "coordinator.part_worker"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        frame = encode_frame(encode_init(window, positions, moduli, columns))
        self._init_error: BaseException | None = None
        self._writer = threading.Thread(target=self._write_init, args=(frame,), daemon=True)
        self._writer.start()

    def _write_init(self, frame: bytes) -> None:
        try:
            self.proc.stdin.write(frame)
            self.proc.stdin.flush()
        except OSError as exc:
            self._init_error = exc

    def wait_ready(self) -> None:
        self._writer.join()
        if self._init_error is not None:
            raise PartWorkerError(f"worker did not take its tables: {self._init_error}")
        if read_frame(self.proc.stdout) != b"R":
            raise PartWorkerError("worker did not report ready")

    def send(self, exponents: bytes) -> None:
        try:
            self.proc.stdin.write(encode_frame(exponents))
            self.proc.stdin.flush()
        except OSError as exc:
            raise PartWorkerError(f"worker pipe: {exc}") from exc

    def receive(self) -> list[int]:
        return decode_partials(read_frame(self.proc.stdout), self.width, self.n_blocks)

    def close(self, timeout: float = 2.0) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write(encode_frame(b"Q"))
                self.proc.stdin.close()
            except OSError:
                pass
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for stream in (self.proc.stdin, self.proc.stdout):
            try:
                stream.close()
            except OSError:
                pass


def main() -> int:
    out = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    sys.stdout = sys.stderr  # nothing but frames may reach the parent's pipe
    return serve(sys.stdin.buffer, out)


if __name__ == "__main__":
    sys.exit(main())
