"""Sealed randomness: a contributor tells a block's owner its contribution's randomness mod ``p^2``.

Why (DESIGN.md lever 13, issue 14): a step's first result for block ``b``
has randomness ``R(k) = T_B prod_j T_j^(k_j) mod p^2``, where ``T_B`` is the
product of the randomness of the contributions folded into ``b``. The owner
drew its own contribution's obfuscator ``r^n`` (so it knows ``r^n mod p^2``);
the other contributor's (the robot ahead, whose speed enters the coupling
rows) is the missing piece. With it the owner tracks the first result of a
step too (:meth:`pmpc.crypto.tracked.BlockTracker.expect`): no round costs an
exponentiation, and every round's result is checked.

The value is a secret from the coordinator: a contribution ``c`` is
``T (1 + m n) mod p^2``, so ``c - T`` is a multiple of ``p`` and
``gcd(c - T, n)`` factors the key. The contributor therefore seals it with
AES-256-GCM under a key it shares with the owner only (one per (sender,
owner) pair, 32 random bytes made at provisioning and kept in both robots'
key stores, never in the coordinator's bundle), and the coordinator relays
the blob as opaque bytes (``Contribution.sealed`` in,
``RoundRequest.sealed`` of round 1 out: docs/protocol.md).

A blob is ``nonce (12) || AES-GCM(T mod p^2 as ceil(width/2) big-endian
bytes) || tag (16)``, :func:`sealed_size` bytes for ciphertext width
``width``. The nonce is random per blob (a restarted robot cannot repeat a
counter it lost); with 10 blobs a second per pair the birthday bound of 96-bit
random nonces (2^-32 after 2^32 blobs) is some 13 years of continuous
driving away. The associated data binds protocol label, fleet, key
fingerprint, step, block, sender and owner: a blob moved to another step,
block or robot, truncated or altered fails to open (:class:`SealError`), and
the owner refuses the round - it never falls back to a blind decryption,
which is exactly what a dishonest coordinator stripping blobs would want.

The AEAD key is derived from the pair key with HKDF-SHA256 (info names the
purpose), so later uses of a pair key (issue 14's per-robot keys) get keys
of their own. Nothing here is sent anywhere; the caller moves the bytes.
"""

from __future__ import annotations

import secrets
from typing import Mapping

from gmpy2 import mpz

from pmpc.wire.messages import SEALED_OVERHEAD, sealed_blob_size
from pmpc.wire.packed import CiphertextError

__all__ = ["SealError", "Sealer", "SEALED_OVERHEAD", "PAIR_KEY_BYTES", "sealed_size", "payload_size",
           "sealing_pairs", "new_pair_keys", "pair_key_name", "parse_pair_key_name"]

NONCE_BYTES = 12
TAG_BYTES = 16
# SEALED_OVERHEAD (the wire's size rule, pmpc.wire.messages) is NONCE_BYTES + TAG_BYTES (tested).
PAIR_KEY_BYTES = 32
_LABEL = b"pmpc-sealed-randomness/1"
_HKDF_INFO = b"pmpc pair key -> AES-256-GCM for sealed contribution randomness, v1"


class SealError(CiphertextError):
    """A sealed blob is missing, the wrong size, does not open, or holds no valid value."""


def payload_size(width: int) -> int:
    """Bytes of the sealed value for ciphertext width ``width``: ``ceil(width / 2)`` (holds any value < n)."""
    return (width + 1) // 2


def sealed_size(width: int) -> int:
    """Bytes of one sealed blob for ciphertext width ``width`` (284 for a 2048-bit key)."""
    return sealed_blob_size(width)


def sealing_pairs(layout) -> list[tuple[int, int]]:
    """Every (sender, owner) pair: ``sender`` contributes to a block ``owner`` owns, ``sender != owner``."""
    return sorted({(c, b.owner) for b in layout.blocks for c in b.contributors if c != b.owner})


def new_pair_keys(layout) -> dict[tuple[int, int], bytes]:
    """Fresh random AEAD pair keys (fleet owner, at provisioning) for :func:`sealing_pairs`."""
    return {pair: secrets.token_bytes(PAIR_KEY_BYTES) for pair in sealing_pairs(layout)}


def pair_key_name(sender: int, owner: int) -> str:
    """The key store's name of a pair key: ``"<sender>-<owner>"``."""
    return f"{int(sender)}-{int(owner)}"


def parse_pair_key_name(name: str) -> tuple[int, int]:
    """Inverse of :func:`pair_key_name`; ValueError on anything else."""
    a, sep, b = str(name).partition("-")
    if not sep or not a.isdigit() or not b.isdigit() or len(a) > 4 or len(b) > 4:
        raise ValueError(f"bad pair key name {name!r}")
    return int(a), int(b)


def _aead_key(pair_key: bytes) -> bytes:
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.kdf.hkdf import HKDF

    if type(pair_key) is not bytes or len(pair_key) != PAIR_KEY_BYTES:
        raise ValueError(f"a pair key is {PAIR_KEY_BYTES} bytes")
    return HKDF(hashes.SHA256(), 32, salt=None, info=_HKDF_INFO).derive(pair_key)


class Sealer:
    """Robot ``index``'s sealing and opening with the pair keys it holds.

    Args:
        fleet_id, fingerprint: bound into every blob's associated data.
        index: this robot.
        pair_keys: ``(sender, owner) -> 32 bytes`` for the pairs this robot
            is part of (others are ignored).
        width: ciphertext width (bytes of ``n^2``): fixes the blob size.
        modulus: ``p^2`` of the owner's key (the range opened values must lie in).
    """

    def __init__(self, fleet_id: str, fingerprint: bytes, index: int,
                 pair_keys: Mapping[tuple[int, int], bytes], width: int, modulus: int) -> None:
        from cryptography.hazmat.primitives.ciphers.aead import AESGCM

        self.fleet_id, self.fingerprint, self.index = str(fleet_id), bytes(fingerprint), int(index)
        self.width, self.size, self.payload = width, sealed_size(width), payload_size(width)
        self.modulus = mpz(modulus)
        if self.modulus.bit_length() > 8 * self.payload:
            raise ValueError("modulus does not fit the sealed payload")
        self._aead = {pair: AESGCM(_aead_key(k)) for pair, k in pair_keys.items() if self.index in pair}

    def can_seal_to(self, owner: int) -> bool:
        return (self.index, owner) in self._aead

    def can_open_from(self, sender: int) -> bool:
        return (sender, self.index) in self._aead

    def _ad(self, step: int, block: int, sender: int, owner: int) -> bytes:
        return b"|".join([_LABEL, self.fleet_id.encode(), self.fingerprint.hex().encode(),
                          b"%d" % step, b"%d" % block, b"%d" % sender, b"%d" % owner])

    def seal(self, step: int, block: int, owner: int, value: int) -> bytes:
        """The blob carrying ``value`` (a contribution's randomness mod ``p^2``) to ``owner``."""
        aead = self._aead.get((self.index, owner))
        if aead is None:
            raise KeyError(f"robot {self.index} has no pair key for owner {owner}")
        if not 0 < value < self.modulus:
            raise ValueError("sealed value out of range")
        nonce = secrets.token_bytes(NONCE_BYTES)
        data = int(value).to_bytes(self.payload, "big")
        return nonce + aead.encrypt(nonce, data, self._ad(step, block, self.index, owner))

    def open(self, step: int, block: int, sender: int, blob: bytes) -> mpz:
        """The value ``sender`` sealed for this robot's ``block`` in ``step``; :class:`SealError` if not."""
        from cryptography.exceptions import InvalidTag

        aead = self._aead.get((sender, self.index))
        if aead is None:
            raise SealError(f"no pair key for robot {sender}'s sealed randomness")
        if type(blob) is not bytes or len(blob) != self.size:
            raise SealError(f"block {block}: sealed randomness from robot {sender} missing or not "
                            f"{self.size} bytes (a dishonest coordinator?)")
        try:
            data = aead.decrypt(blob[:NONCE_BYTES], blob[NONCE_BYTES:], self._ad(step, block, sender, self.index))
        except InvalidTag:
            raise SealError(f"block {block}: sealed randomness from robot {sender} does not open for "
                            f"step {step} (altered, or moved from another step/block/robot)") from None
        value = mpz(int.from_bytes(data, "big"))
        if not 0 < value < self.modulus:
            raise SealError(f"block {block}: sealed randomness from robot {sender} out of range")
        return value
