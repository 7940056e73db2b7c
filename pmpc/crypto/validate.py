"""Checks on every ciphertext received from outside (DESIGN.md section 3).

A ciphertext is accepted only if it is for our key (fingerprint), has the
exact width, and is a unit of ``Z_{n^2}``: ``0 < c < n^2`` and
``gcd(c, n) = 1``. A non-unit would reveal a factor of ``n`` to whoever
decrypts it carelessly, and out-of-range values are never produced by
honest parties. Errors are :class:`pmpc.wire.packed.CiphertextError`
(``FingerprintError`` for a foreign key), subclasses of ``ValueError``.
"""

from __future__ import annotations

import gmpy2

from pmpc.wire.packed import CiphertextError, FingerprintError, PackedCiphertext, PackedLayout, key_fingerprint

__all__ = ["CiphertextError", "FingerprintError", "validate_ciphertext", "receive"]


def validate_ciphertext(c: int, public_key) -> None:
    """Raise :class:`CiphertextError` unless ``c`` is a unit of ``Z_{n^2}`` for ``public_key``."""
    n = gmpy2.mpz(public_key.n)
    if not 0 < c < n * n:
        raise CiphertextError("ciphertext out of range (must be 0 < c < n^2)")
    if gmpy2.gcd(c, n) != 1:
        raise CiphertextError("ciphertext shares a factor with n (not a unit mod n^2)")


def receive(data: bytes, public_key, layout: PackedLayout, kind: int | None = None) -> PackedCiphertext:
    """Parse received bytes into a validated :class:`PackedCiphertext` (see module doc)."""
    if key_fingerprint(int(public_key.n)) != layout.fingerprint:
        raise FingerprintError("layout is for another key (fingerprint mismatch)")
    return PackedCiphertext.from_bytes(data, int(public_key.n), layout, kind)
