"""Key fingerprints: which Paillier key a ciphertext or layout belongs to.

The fingerprint is SHA-256 of the modulus ``n`` (big-endian, minimal
length), defined once in :func:`pmpc.wire.packed.key_fingerprint`; this
module only adapts phe key objects to it.
"""

from __future__ import annotations

from pmpc.wire.packed import key_fingerprint

__all__ = ["fingerprint", "key_fingerprint"]


def fingerprint(public_key) -> bytes:
    """32-byte fingerprint of a ``phe.PaillierPublicKey`` (or anything with ``.n``)."""
    return key_fingerprint(int(public_key.n))
