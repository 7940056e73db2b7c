"""Checks on every ciphertext received from outside (docs/design.md, levers: what packing must not break).

A ciphertext is accepted only if it is for our key (fingerprint), has the
exact width, and is a unit of ``Z_{n^2}``: ``0 < c < n^2`` and
``gcd(c, n) = 1``. A non-unit would reveal a factor of ``n`` to whoever
decrypts it carelessly, and out-of-range values are never produced by
honest parties. Errors are :class:`pmpc.wire.packed.CiphertextError`
(``FingerprintError`` for a foreign key), subclasses of ``ValueError``.
"""

from __future__ import annotations

import gmpy2

from typing import Sequence

from pmpc.wire.packed import CiphertextError, FingerprintError, PackedCiphertext, PackedLayout

__all__ = ["CiphertextError", "FingerprintError", "validate_ciphertext", "receive"]


def validate_ciphertext(c: int, public_key) -> None:
    """Raise :class:`CiphertextError` unless ``c`` is a unit of ``Z_{n^2}`` for ``public_key``."""
    n = gmpy2.mpz(public_key.n)
    if not 0 < c < n * n:
        raise CiphertextError("ciphertext out of range (must be 0 < c < n^2)")
    if gmpy2.gcd(c, n) != 1:
        raise CiphertextError("ciphertext shares a factor with n (not a unit mod n^2)")


def receive(data: bytes, keys, layout: PackedLayout, kind: int | None = None) -> PackedCiphertext:
    """Parse received bytes into a validated :class:`PackedCiphertext` (see module doc).

    ``keys``: one public key every block must be under, or a sequence of
    them indexed by robot (each block under its owner's key).
    """
    if isinstance(keys, (list, tuple)):
        return PackedCiphertext.from_bytes(data, tuple(int(k.n) for k in keys), layout, kind)
    return PackedCiphertext.from_bytes(data, int(keys.n), layout, kind)
