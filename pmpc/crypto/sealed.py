"""Sealed randomness: a contributor tells a block's owner its contribution's randomness.

Why (docs/design.md, lever 13): a step's first result for block ``b``
has randomness ``R(k) = T_B prod_j T_j^(k_j) mod p^2``, where ``T_B`` is the
product of the randomness of the contributions folded into ``b``. The owner
drew its own contribution's obfuscator ``r^n`` (so it knows ``r^n mod p^2``);
the other contributor's (the robot ahead, whose speed enters the coupling
rows) is the missing piece. With it the owner tracks the first result of a
step too (:meth:`pmpc.crypto.tracked.BlockTracker.expect`): no round costs an
exponentiation, and every round's result is checked.

With one key per robot the contribution to block ``b`` is under
its owner's key, whose ``p`` the contributor does not know: it seals the
inverse of its obfuscator modulo the owner's ``n^2`` (``r^-n``, inverted
in idle time by its pool), and the owner reduces it modulo its ``p^2``.

The value is a secret from the coordinator: with ``r^n`` and the
contribution ``c = (1 + m n) r^n`` anyone reads ``m``, the contributor's
private share. The contributor therefore seals it with AES-256-GCM under a
key it shares with the owner only, and the coordinator relays the blob as
opaque bytes (``Contribution.sealed`` in, ``RoundRequest.sealed`` of round
1 out: docs/protocol.md). The pair key is derived by static X25519 between
the two robots' keys, each signed by the fleet owner
(:func:`derive_pair_keys`, :mod:`pmpc.crypto.key_statement`), bound to both
robots' Paillier key fingerprints: it is never written anywhere, the
coordinator holds only the public halves, and re-keying either robot gives
the pair a new key without touching the other robot's store.

A blob is ``nonce (12) || AES-GCM(value as width big-endian bytes) || tag
(16)``, :func:`sealed_size` bytes for ciphertext width ``width``. The nonce is random per blob (a restarted robot cannot repeat a
counter it lost); with 10 blobs a second per pair the birthday bound of 96-bit
random nonces (2^-32 after 2^32 blobs) is some 13 years of continuous
driving away. The associated data binds protocol label, fleet,
step, block, sender and owner (the key binds the two robots' keys): a blob moved to another step,
block or robot, truncated or altered fails to open (:class:`SealError`), and
the owner refuses the round - it never falls back to a blind decryption,
which is exactly what a dishonest coordinator stripping blobs would want.

The AEAD key is derived from the pair key with HKDF-SHA256 (info names the
purpose), so other uses of a pair key would get keys of their own. Nothing here is sent anywhere; the caller moves the bytes.
"""

from __future__ import annotations

import secrets
from typing import Mapping

from gmpy2 import mpz

from pmpc.wire.messages import SEALED_OVERHEAD, sealed_blob_size
from pmpc.wire.packed import CiphertextError

__all__ = ["SealError", "Sealer", "SEALED_OVERHEAD", "PAIR_KEY_BYTES", "sealed_size", "payload_size",
           "sealing_pairs", "new_pair_keys", "derive_pair_keys", "new_x25519", "pair_key_name",
           "parse_pair_key_name"]

NONCE_BYTES = 12
TAG_BYTES = 16
# SEALED_OVERHEAD (the wire's size rule, pmpc.wire.messages) is NONCE_BYTES + TAG_BYTES (tested).
PAIR_KEY_BYTES = 32
_LABEL = b"pmpc-sealed-randomness/2"
_PAIR_INFO = b"pmpc pair key from X25519, v1"
_HKDF_INFO = b"pmpc pair key -> AES-256-GCM for sealed contribution randomness, v1"


class SealError(CiphertextError):
    """A sealed blob is missing, the wrong size, does not open, or holds no valid value."""


def payload_size(width: int) -> int:
    """Bytes of the sealed value for ciphertext width ``width``: ``width`` (holds any value < n^2)."""
    return width


def sealed_size(width: int) -> int:
    """Bytes of one sealed blob for ciphertext width ``width`` (540 for a 2048-bit key)."""
    return sealed_blob_size(width)


def sealing_pairs(layout) -> list[tuple[int, int]]:
    """Every (sender, owner) pair: ``sender`` contributes to a block ``owner`` owns, ``sender != owner``."""
    return sorted({(c, b.owner) for b in layout.blocks for c in b.contributors if c != b.owner})


def new_pair_keys(layout) -> dict[tuple[int, int], bytes]:
    """Fresh random pair keys for :func:`sealing_pairs` (the in-process engine, tests)."""
    return {pair: secrets.token_bytes(PAIR_KEY_BYTES) for pair in sealing_pairs(layout)}


def new_x25519() -> tuple[bytes, bytes]:
    """A fresh X25519 key pair as (private, public) raw 32-byte strings (fleet owner)."""
    from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey
    from cryptography.hazmat.primitives.serialization import Encoding, NoEncryption, PrivateFormat, PublicFormat

    key = X25519PrivateKey.generate()
    return (key.private_bytes(Encoding.Raw, PrivateFormat.Raw, NoEncryption()),
            key.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw))


def derive_pair_keys(fleet_id: str, index: int, x25519_private: bytes, keys, layout) -> dict[tuple[int, int], bytes]:
    """The pair keys robot ``index`` shares with every robot it seals for or opens from.

    ``keys``: the fleet's signed statements in force
    (:class:`pmpc.crypto.key_statement.KeySet`). Static X25519 between the
    two robots gives both the same secret; HKDF binds it to the fleet, the
    pair's direction and both robots' Paillier and X25519 keys, so a re-key
    of either robot changes the pair's key. Pairs whose other robot has no
    statement here are left out (the rounds then name the missing pair).
    """
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey, X25519PublicKey
    from cryptography.hazmat.primitives.kdf.hkdf import HKDF

    own = X25519PrivateKey.from_private_bytes(x25519_private)
    out = {}
    for sender, owner in sealing_pairs(layout):
        if index not in (sender, owner):
            continue
        other = owner if sender == index else sender
        if other not in keys or index not in keys:
            continue
        secret = own.exchange(X25519PublicKey.from_public_bytes(keys[other].x25519))
        s, o = keys[sender], keys[owner]
        info = b"|".join([_PAIR_INFO, fleet_id.encode(), b"%d" % sender, b"%d" % owner,
                          s.fingerprint.hex().encode(), o.fingerprint.hex().encode(), s.x25519.hex().encode(),
                          o.x25519.hex().encode()])
        out[(sender, owner)] = HKDF(hashes.SHA256(), PAIR_KEY_BYTES, salt=None, info=info).derive(secret)
    return out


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
        fleet_id: bound into every blob's associated data.
        index: this robot.
        pair_keys: ``(sender, owner) -> 32 bytes`` for the pairs this robot
            is part of (others are ignored).
        width: ciphertext width (bytes of ``n^2``): fixes the blob size.
        modulus: ``n^2`` of this robot's own key (the range opened values must lie in).
    """

    def __init__(self, fleet_id: str, index: int, pair_keys: Mapping[tuple[int, int], bytes],
                 width: int, modulus: int) -> None:
        from cryptography.hazmat.primitives.ciphers.aead import AESGCM

        self.fleet_id, self.index = str(fleet_id), int(index)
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
        return b"|".join([_LABEL, self.fleet_id.encode(), b"%d" % step, b"%d" % block, b"%d" % sender, b"%d" % owner])

    def seal(self, step: int, block: int, owner: int, value: int) -> bytes:
        """The blob carrying ``value`` (a contribution's inverse randomness mod the owner's ``n^2``)."""
        aead = self._aead.get((self.index, owner))
        if aead is None:
            raise KeyError(f"robot {self.index} has no pair key for owner {owner}")
        if not 0 < value < 1 << (8 * self.payload):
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
