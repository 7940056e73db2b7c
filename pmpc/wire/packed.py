"""Packed Paillier ciphertext format: fixed-point slots, layout, bytes (sans-IO).

This is the one definition both ends agree on (the fleet owner packs, the
coordinator multiplies, the robots unpack). Everything here is a pure
function over ints and bytes; no key material, no randomness, no I/O. The
spec with worked numbers is ``docs/packed-format.md``.

Why packing: one Paillier plaintext (``Z_n``, 2048 bits) holds many
fixed-point numbers ("slots") side by side, so one ciphertext operation acts
on all of them at once. A packed plaintext is ``sum_k v_k 2**(w k)``; slot
values ``v_k`` are *signed* integers and the sum is taken modulo ``n``, so
homomorphic additions and multiplications by public integers act slot-wise
as long as every slot stays inside its bound.

Fixed-point scales (one per kind of number, no floating exponents):

- ``eta * H_mu`` entries: integers at scale ``2**h_frac_bits``;
- the public point ``y``: integers at scale ``2**y_frac_bits`` (``y`` may be
  negative: FISTA extrapolates past zero);
- results and contributions ``eta * c_mu``: at the product scale
  ``2**(h_frac_bits + y_frac_bits)``.

Result slots carry an *offset* ``2**(frac + int_bits)``, added exactly once
by the coordinator, so every slot of a correct result lies in
``[0, 2**value_bits)`` with ``value_bits = frac + int_bits + 1``; above each
slot sit ``guard_bits`` zero bits. The decoder checks every guard field and
that nothing lies above the last slot: an overflowing slot (a carry into its
guard bits, or a borrow from a negative slot) or a forged or bit-flipped
ciphertext (whose plaintext is a uniformly random residue) is rejected with
:class:`SlotOverflowError`, never decoded to a wrong number.

Layout: the dual vector is split into *blocks*, each owned by one robot and
holding (a contiguous run of) that robot's duals, so a robot decrypts only
its own block(s). ``[[eta H_mu]]`` is encrypted by column blocks: one
ciphertext per (column ``j``, block ``b``) holding ``eta H_mu[rows_b, j]``;
columns that are structurally zero for a block (platoon topology: only
neighbours couple) are not sent. Mode ``"half"`` keeps each block's packed
result below ``2**(key_bits/2 - 1) <= p`` so the robot decrypts modulo
``p**2`` alone; mode ``"full"`` allows up to ``2**(key_bits - 1) <= n`` and
needs a CRT decryption.
"""

from __future__ import annotations

import functools
import hashlib
import math
import struct
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

import gmpy2
import numpy as np

__all__ = [
    "FORMAT_VERSION", "MAGIC", "KIND_COLUMN", "KIND_CONTRIB", "KIND_RESULT", "HEADER",
    "PackedError", "EncodeRangeError", "SlotOverflowError", "CiphertextError", "FingerprintError",
    "Block", "PackedLayout", "PackedCiphertext", "plan_layout", "key_fingerprint",
    "pack_signed", "unpack_slots", "quantize", "check_ciphertext_int", "ciphertext_bytes",
]

FORMAT_VERSION = 1
#: Version of the layout document (2: no key fingerprint, keys are per robot).
LAYOUT_VERSION = 2
MAGIC = b"PMPK"
KIND_COLUMN, KIND_CONTRIB, KIND_RESULT = 1, 2, 3
_KINDS = {KIND_COLUMN: "column", KIND_CONTRIB: "contribution", KIND_RESULT: "result"}
#: magic, version, kind, block, index, key fingerprint (then the ciphertext).
HEADER = struct.Struct(">4sBBHI32s")
_MODES = ("half", "full")


class PackedError(ValueError):
    """Base class: something about a packed value or ciphertext is wrong."""


class EncodeRangeError(PackedError):
    """A value to encode is outside the bound the layout allows for it."""


class SlotOverflowError(PackedError):
    """A decrypted packed value fails its guard/range checks (overflow or tampering)."""


class CiphertextError(PackedError):
    """Received ciphertext bytes are malformed or not a valid ciphertext for the key."""


class FingerprintError(CiphertextError):
    """A ciphertext belongs to another key (fingerprint mismatch)."""


@functools.lru_cache(maxsize=256)  # checked on every ciphertext received: one key per robot
def key_fingerprint(n: int) -> bytes:
    """SHA-256 of the modulus ``n`` as minimal big-endian bytes (32 bytes)."""
    return hashlib.sha256(int(n).to_bytes((int(n).bit_length() + 7) // 8, "big")).digest()


@functools.lru_cache(maxsize=16)
def _square(n: int) -> int:
    return n * n


def ciphertext_bytes(key_bits: int) -> int:
    """Width in bytes of a ciphertext (an element of ``Z_{n^2}``) for ``key_bits``."""
    return (2 * key_bits + 7) // 8


# --- slots --------------------------------------------------------------------
def pack_signed(values: Iterable[int], width: int) -> int:
    """``sum_k v_k 2**(width k)`` as a (possibly negative) Python int.

    Reduce modulo ``n`` before encrypting; linear in ``values``, so sums and
    integer multiples of packed values are the packed sums and multiples.
    """
    acc = 0
    for k, v in enumerate(values):
        acc += int(v) << (width * k)
    return acc


def unpack_slots(m: int, count: int, width: int, value_bits: int, offset: int) -> list[int]:
    """Split a non-negative packed value into ``count`` offset slots and check them.

    Raises :class:`SlotOverflowError` if ``m`` is negative, has bits above
    the last slot, or any slot has a non-zero guard field.
    """
    if m < 0 or m >> (width * count):
        raise SlotOverflowError("packed value has bits above its last slot (overflow or tampering)")
    mask = (1 << width) - 1
    out = []
    for k in range(count):
        chunk = (m >> (width * k)) & mask
        if chunk >> value_bits:
            raise SlotOverflowError(f"slot {k}: guard bits set (overflow or tampering)")
        out.append(chunk - offset)
    return out


def quantize(x: np.ndarray | Sequence[float], frac_bits: int, int_bits: int, what: str) -> list[int]:
    """Round ``x * 2**frac_bits`` to integers, requiring ``|x| < 2**int_bits``.

    Scaling by a power of two is exact in floating point, so the only error
    is the final rounding (at most half a unit of ``2**-frac_bits``).
    """
    arr = np.asarray(x, dtype=float)
    # One reduction on the common path (a round's public point, ~40 values): the largest
    # magnitude below the bound (a nan fails the comparison too); the messages come after.
    if arr.size and not np.abs(arr).max() < 2.0 ** int_bits:
        if not np.isfinite(arr).all():
            raise EncodeRangeError(f"{what}: non-finite value")
        big = np.abs(arr) >= 2.0 ** int_bits
        raise EncodeRangeError(f"{what}: |{float(arr[big][0])!r}| >= 2**{int_bits} (layout bound)")
    scaled = np.rint(np.ldexp(arr, frac_bits))
    if frac_bits + int_bits < 63:  # exact in int64: one C-level conversion
        return scaled.astype(np.int64).tolist()
    return [int(v) for v in scaled]


# --- layout ------------------------------------------------------------------
@dataclass(frozen=True)
class Block:
    """One packed result ciphertext: ``rows`` (dual indices, slot order) owned by ``owner``.

    ``cols``: dual indices ``j`` whose column ``eta H_mu[rows, j]`` is sent
    encrypted (the others are structurally zero); ``contributors``: robots
    that send a share of ``eta c_mu[rows]`` each step.
    """

    owner: int
    rows: tuple[int, ...]
    cols: tuple[int, ...]
    contributors: tuple[int, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"owner": self.owner, "rows": list(self.rows), "cols": list(self.cols),
                "contributors": list(self.contributors)}


@dataclass(frozen=True)
class PackedLayout:
    """All public parameters of the packed format for one key size and one QP shape.

    The layout names no key: block ``b`` is encrypted under the key of its
    owner (one Paillier key per robot), and a robot can be re-keyed
    without changing the layout every other robot holds. Which key a
    ciphertext is under is in its header (:class:`PackedCiphertext`).
    """

    key_bits: int
    n_mu: int
    h_frac_bits: int
    y_frac_bits: int
    int_bits: int
    guard_bits: int
    mode: str
    blocks: tuple[Block, ...]

    def __post_init__(self) -> None:
        if self.mode not in _MODES:
            raise PackedError(f"mode must be one of {_MODES}, got {self.mode!r}")
        for name in ("h_frac_bits", "y_frac_bits", "int_bits", "guard_bits"):
            if getattr(self, name) < 1:
                raise PackedError(f"{name} must be >= 1")
        rows = sorted(r for b in self.blocks for r in b.rows)
        if rows != list(range(self.n_mu)):
            raise PackedError("blocks' rows must partition the duals 0..n_mu-1")
        for i, b in enumerate(self.blocks):
            if len(b.rows) * self.slot_width > self.capacity_bits:
                raise PackedError(f"block {i}: {len(b.rows)} slots of {self.slot_width} bits "
                                  f"exceed the {self.mode} capacity of {self.capacity_bits} bits")
            if any(not 0 <= j < self.n_mu for j in b.cols):
                raise PackedError(f"block {i}: column index out of range")

    # derived sizes
    @property
    def frac_bits(self) -> int:
        """Scale exponent of results and contributions: ``h_frac + y_frac``."""
        return self.h_frac_bits + self.y_frac_bits

    @property
    def value_bits(self) -> int:
        return self.frac_bits + self.int_bits + 1

    @property
    def slot_width(self) -> int:
        return self.value_bits + self.guard_bits

    @property
    def offset(self) -> int:
        return 1 << (self.frac_bits + self.int_bits)

    @property
    def capacity_bits(self) -> int:
        """Bits a block's packed result may use: below ``p`` (half) or ``n`` (full)."""
        return self.key_bits // 2 - 1 if self.mode == "half" else self.key_bits - 1

    @property
    def exponent_bits(self) -> int:
        """Bit length bound of ``|y_j * 2**y_frac|`` (the coordinator's exponents)."""
        return self.y_frac_bits + self.int_bits

    # encoders (return signed packed ints; reduce mod n before encrypting)
    def encode_column(self, block: int, values: Sequence[float]) -> int:
        """``eta H_mu[rows_b, j]`` at scale ``2**h_frac`` (entries must be |x| < 2)."""
        self._check_len(block, values)
        return pack_signed(quantize(values, self.h_frac_bits, 1, "eta*H_mu entry"), self.slot_width)

    def encode_contribution(self, block: int, values: Sequence[float]) -> int:
        """A share of ``eta c_mu[rows_b]`` at the product scale."""
        self._check_len(block, values)
        return pack_signed(quantize(values, self.frac_bits, self.int_bits, "eta*c_mu share"),
                           self.slot_width)

    def quantize_y(self, y: Sequence[float]) -> list[int]:
        """The public point as the integer exponents the coordinator uses."""
        if len(y) != self.n_mu:
            raise EncodeRangeError(f"y has {len(y)} entries, layout has {self.n_mu}")
        return quantize(y, self.y_frac_bits, self.int_bits, "public point y")

    def encode_public(self, block: int, y_ints: Sequence[int]) -> int:
        """``y[rows_b]`` (already quantized) at the product scale, plus the offset."""
        rows = self.blocks[block].rows
        vals = [(int(y_ints[r]) << self.h_frac_bits) + self.offset for r in rows]
        return pack_signed(vals, self.slot_width)

    def decode_result(self, block: int, m: int) -> np.ndarray:
        """Checked decode of a decrypted result block into floats (row order)."""
        count = len(self.blocks[block].rows)
        ints = unpack_slots(m, count, self.slot_width, self.value_bits, self.offset)
        return np.array([math.ldexp(v, -self.frac_bits) for v in ints])

    def _check_len(self, block: int, values: Sequence[float]) -> None:
        if len(values) != len(self.blocks[block].rows):
            raise EncodeRangeError(f"block {block} has {len(self.blocks[block].rows)} slots, "
                                   f"got {len(values)} values")

    def blocks_of(self, robot: int) -> list[int]:
        """Indices of the blocks robot ``robot`` owns (decrypts)."""
        return [i for i, b in enumerate(self.blocks) if b.owner == robot]

    def contribution_blocks(self, robot: int) -> list[int]:
        """Indices of the blocks robot ``robot`` sends a share of ``eta c_mu`` to, in the
        order its contribution lists them."""
        return [i for i, b in enumerate(self.blocks) if robot in b.contributors]

    def encrypts_to(self, robot: int) -> list[int]:
        """The other robots whose keys robot ``robot`` encrypts its shares under (the owners
        of the blocks it contributes to; one key per robot)."""
        return sorted({self.blocks[b].owner for b in self.contribution_blocks(robot)} - {robot})

    # serialization (for the provisioning bundle)
    def to_dict(self) -> dict[str, Any]:
        return {"version": LAYOUT_VERSION, "key_bits": self.key_bits, "n_mu": self.n_mu,
                "h_frac_bits": self.h_frac_bits, "y_frac_bits": self.y_frac_bits,
                "int_bits": self.int_bits, "guard_bits": self.guard_bits, "mode": self.mode,
                "blocks": [b.to_dict() for b in self.blocks]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PackedLayout":
        """Inverse of :meth:`to_dict`; raises :class:`PackedError` on a bad document."""
        try:
            if d["version"] != LAYOUT_VERSION:
                raise PackedError(f"unsupported packed layout version {d['version']!r} (one shared key: "
                                  f"made by an older pmpc, provision the fleet again)")
            blocks = tuple(Block(int(b["owner"]), tuple(map(int, b["rows"])),
                                 tuple(map(int, b["cols"])), tuple(map(int, b["contributors"])))
                           for b in d["blocks"])
            return cls(int(d["key_bits"]), int(d["n_mu"]),
                       int(d["h_frac_bits"]), int(d["y_frac_bits"]), int(d["int_bits"]),
                       int(d["guard_bits"]), str(d["mode"]), blocks)
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, PackedError):
                raise
            raise PackedError(f"bad packed layout document: {exc}") from None


def plan_layout(
    key_bits: int,
    groups: Sequence[Sequence[int]],
    col_nonzero: np.ndarray,
    contrib_nonzero: Sequence[np.ndarray],
    h_frac_bits: int = 46,
    y_frac_bits: int = 34,
    int_bits: int = 13,
    guard_bits: int = 8,
    mode: str = "auto",
) -> PackedLayout:
    """Choose blocks for ``groups`` (dual indices per robot, in order).

    ``col_nonzero[r, j]``: whether ``H_mu[r, j]`` may be non-zero (structure);
    ``contrib_nonzero[i][r]``: whether robot ``i``'s share touches dual ``r``.
    ``mode="auto"`` picks half decryption whenever one slot fits below
    ``p``; a group longer than a block's capacity is split into blocks of
    near-equal size (in either mode).

    Why auto no longer falls back to full blocks when one group is too long
    for a half block: at V = 20 the hard-constraint bound adds one integer
    bit, the leader's 10 duals no longer fit 1023 bits, and every robot of
    the fleet lost half decryption and tracking (a robot's later round went
    from ~0.3 ms to a CRT decryption of ~3-5 ms, the cost growing with V).
    Splitting that one group costs the coordinator one more block.
    """
    width = int_bits + h_frac_bits + y_frac_bits + 1 + guard_bits
    if mode == "auto":
        mode = "half" if (key_bits // 2 - 1) // width >= 1 else "full"
    cap = (key_bits // 2 - 1 if mode == "half" else key_bits - 1) // width
    if cap < 1:
        raise PackedError(f"a {width}-bit slot does not fit a {key_bits}-bit key in {mode} mode")
    blocks = []
    for owner, group in enumerate(groups):
        group = [int(r) for r in group]
        parts = max(1, -(-len(group) // cap))
        size = -(-len(group) // parts)
        for start in range(0, len(group), size):
            rows = tuple(group[start:start + size])
            cols = tuple(int(j) for j in np.flatnonzero(np.any(col_nonzero[list(rows)], axis=0)))
            contribs = tuple(i for i, nz in enumerate(contrib_nonzero) if np.any(nz[list(rows)]))
            blocks.append(Block(owner, rows, cols, contribs))
    return PackedLayout(key_bits, sum(len(g) for g in groups), h_frac_bits,
                        y_frac_bits, int_bits, guard_bits, mode, tuple(blocks))


# --- ciphertexts on the wire ---------------------------------------------------
def check_ciphertext_int(c: int, n: int) -> None:
    """``0 < c < n**2`` and ``gcd(c, n) == 1``, else :class:`CiphertextError`."""
    if not 0 < c < _square(n):
        raise CiphertextError("ciphertext out of range (must be 0 < c < n^2)")
    if gmpy2.gcd(c, n) != 1:  # GMP's: half the time of math.gcd at 4096 bits (~9 us)
        raise CiphertextError("ciphertext shares a factor with n (not a unit mod n^2)")


@dataclass(frozen=True)
class PackedCiphertext:
    """One packed ciphertext as sent: what it is, for which block, under which key.

    ``index``: column ``j`` (columns), robot (contributions) or iteration
    counter (results). Bytes: :data:`HEADER` then ``value`` big-endian in
    exactly :func:`ciphertext_bytes` bytes.
    """

    kind: int
    block: int
    index: int
    fingerprint: bytes
    value: int

    def to_bytes(self, key_bits: int) -> bytes:
        width = ciphertext_bytes(key_bits)
        if not 0 < self.value < 1 << (8 * width):
            raise CiphertextError("ciphertext value does not fit its width")
        head = HEADER.pack(MAGIC, FORMAT_VERSION, self.kind, self.block, self.index,
                           self.fingerprint)
        return head + int(self.value).to_bytes(width, "big")

    @classmethod
    def from_bytes(cls, data: bytes, n: int | Sequence[int], layout: PackedLayout, kind: int | None = None
                   ) -> "PackedCiphertext":
        """Parse and fully validate received bytes (width, header, key, range, gcd).

        ``n``: the modulus of every robot's key, indexed by robot (a block is
        under its owner's key), or one modulus all blocks must be under.
        """
        width = ciphertext_bytes(layout.key_bits)
        if len(data) != HEADER.size + width:
            raise CiphertextError(f"packed ciphertext must be {HEADER.size + width} bytes, "
                                  f"got {len(data)}")
        magic, version, k, block, index, fp = HEADER.unpack_from(data)
        if magic != MAGIC or version != FORMAT_VERSION:
            raise CiphertextError("not a packed ciphertext (bad magic or version)")
        if k not in _KINDS or (kind is not None and k != kind):
            raise CiphertextError(f"unexpected ciphertext kind {k}")
        if block >= len(layout.blocks):
            raise CiphertextError(f"block {block} not in layout ({len(layout.blocks)} blocks)")
        if isinstance(n, (list, tuple)):
            n = n[layout.blocks[block].owner]
        n = int(n)
        if fp != key_fingerprint(n):
            raise FingerprintError("ciphertext is for another key (fingerprint mismatch)")
        value = int.from_bytes(data[HEADER.size:], "big")
        check_ciphertext_int(value, n)
        return cls(k, block, index, fp, value)
