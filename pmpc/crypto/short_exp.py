"""Short-exponent randomness for Paillier under a public key alone (docs/design.md, lever 9).

Why: with a key pair per robot, a robot encrypts its contribution to the
block of the robot behind under that *neighbour's* public key. It does not
know that key's ``p`` and ``q``, so the CRT obfuscator of lever 12
(:meth:`pmpc.crypto.paillier_raw.RawPrivateKey.obfuscator`, ~2.3 ms here)
is out of reach: a fresh ``r^n mod n^2`` with a 2048-bit exponent costs
~8 ms on this machine and ~10x that on the robot's ARM CPU, for every
contribution, from the pool's refill thread.

Damgard, Jurik and Nielsen (DJN, "A generalization of Paillier's public-key
system with applications to electronic voting", 2010, section 4.1)
replace ``r^n`` by ``h_s^a``: ``h = -x^2 mod n`` for one random unit ``x``,
``h_s = h^n mod n^2`` (one full exponentiation per modulus, made once),
and a fresh uniformly random exponent ``a`` per obfuscator of ``ceil(k/2)``
bits for a ``k``-bit ``n`` (their parameter). ``h_s`` is fixed, so a
fixed-base table (:mod:`pmpc.crypto.fixed_base`) turns ``h_s^a`` into one
multiplication modulo ``n^2`` per non-zero window digit of ``a``: ~130 at
8-bit windows for a 1024-bit ``a``, instead of ~3000 for ``r^n``.

Security: the ciphertexts are Paillier ciphertexts (anyone, the key's
owner included, decrypts them as usual), but their randomness is not a
uniform ``n``-th residue: semantic security rests on DJN's assumption that
``h_s^a`` with ``a`` of ``k/2`` bits cannot be told from a uniform ``n``-th
residue (DCR together with a short-exponent assumption in the subgroup),
not on DCR alone. The robots use it for the shares under a neighbour's key
by default (a full ``r^n`` per share does not fit the board's real-time
budget; the assumption and its literature are in
docs/threat-model-randomness.md; ``--neighbour-randomness full`` turns it
off); their own key's obfuscators stay uniform (CRT). ``exponent_bits`` below ``k/2`` is
refused unless ``allow_shorter=True`` (shorter exponents, such as 2x the
security level, are faster still but rest on a stronger assumption; the
bench measures them for comparison only).

Keyed by the public modulus ``n`` alone: no private key, no factor of
``n``, nothing secret but ``x`` (kept in the object) and each ``a`` (never
stored). An instance has :meth:`obfuscator`, so an
:class:`pmpc.crypto.pool.ObfuscatorPool` takes it in place of a key.
"""

from __future__ import annotations

import math
import secrets

import gmpy2
from gmpy2 import mpz

from pmpc.crypto.fixed_base import FixedBaseTable, digit_positions, power, signed_digits

__all__ = ["ShortExponentRandomness", "OwnShortExponentRandomness", "own_source", "full_obfuscator",
           "DEFAULT_WINDOW"]

#: Table window bits. 6: ~170 multiplications for a 1024-bit exponent, tables of
#: 173 x 65 entries of 512 bytes (~5.8 MB per modulus, 2048-bit keys); 8 saves a
#: quarter of the multiplications for ~4x the memory.
DEFAULT_WINDOW = 6


def _random_unit(n: mpz) -> mpz:
    while True:
        x = mpz(secrets.randbelow(int(n) - 2) + 2)
        if gmpy2.gcd(x, n) == 1:
            return x


def full_obfuscator(n: int) -> mpz:
    """A fresh ``r^n mod n^2`` with a uniform unit ``r``: what an encrypter without the
    factors of ``n`` computes by default (the reference :class:`ShortExponentRandomness`
    is measured against)."""
    n = mpz(n)
    return gmpy2.powmod(_random_unit(n), n, n * n)


class ShortExponentRandomness:
    """Obfuscators ``h_s^a mod n^2`` for the public modulus ``n`` (see the module docstring).

    Args:
        n: the public modulus.
        exponent_bits: bits of each fresh ``a`` (default ``ceil(k/2)``, DJN's).
        window: fixed-base table window (see :data:`DEFAULT_WINDOW`).
        allow_shorter: accept ``exponent_bits < ceil(k/2)`` (a stronger assumption).
    """

    def __init__(self, n: int, exponent_bits: int | None = None, window: int = DEFAULT_WINDOW,
                 allow_shorter: bool = False) -> None:
        self.n = mpz(n)
        self.n2 = self.n * self.n
        half = math.ceil(int(self.n.bit_length()) / 2)
        self.exponent_bits = half if exponent_bits is None else int(exponent_bits)
        if self.exponent_bits < 1:
            raise ValueError("exponent_bits must be >= 1")
        if self.exponent_bits < half and not allow_shorter:
            raise ValueError(f"exponent_bits {self.exponent_bits} < {half} (half of n's bits, DJN's "
                             f"parameter) rests on a stronger assumption: pass allow_shorter=True")
        self.window = window
        x = _random_unit(self.n)
        h = (-x * x) % self.n
        #: ``h_s = h^n mod n^2``, DJN's fixed base (``h = -x^2`` generates the Jacobi-symbol-1
        #: subgroup of ``Z_n^*`` with overwhelming probability), public in their scheme.
        self.h_s = gmpy2.powmod(h, self.n, self.n2)
        positions = digit_positions(self.exponent_bits + 1, window)
        self._rows = FixedBaseTable(self.h_s, self.n2, window, positions).rows

    def obfuscator(self) -> mpz:
        """A fresh ``h_s^a mod n^2`` for a new uniformly random ``a`` of ``exponent_bits`` bits."""
        a = secrets.randbits(self.exponent_bits)
        value = power(self._rows, signed_digits(a, self.window), self.n2)
        return mpz(1) if value is None else value

    def encrypt(self, m: int) -> mpz:
        """``(1 + m n) h_s^a mod n^2``: a Paillier ciphertext of ``m mod n`` (``g = n + 1``)."""
        return (1 + (mpz(m) % self.n) * self.n) * self.obfuscator() % self.n2


class OwnShortExponentRandomness:
    """DJN's ``h_s^a mod n^2`` for a key whose factors are known (the robot's own), by CRT.

    The same distribution as :class:`ShortExponentRandomness` (``h = -x^2``,
    ``h_s = h^n``, a fresh ``a`` of ``ceil(k/2)`` bits), so the same
    assumption; computed as ``h_s^a`` modulo ``p^2`` and ``q^2`` from a
    fixed-base table each (half-size moduli) and combined by CRT: bit for bit
    ``h_s^a mod n^2``. Opt-in (``pmpc onboard --own-randomness
    short-exponent``): the own key's default stays the uniform ``r^n`` of
    :meth:`pmpc.crypto.paillier_raw.RawPrivateKey.obfuscator`, whose
    security rests on DCR alone.
    """

    def __init__(self, key, window: int = DEFAULT_WINDOW) -> None:
        self.key = key
        self.exponent_bits = math.ceil(int(key.n.bit_length()) / 2)
        self.window = window
        x = _random_unit(key.n)
        h = (-x * x) % key.n
        positions = digit_positions(self.exponent_bits + 1, window)
        self._rows = [FixedBaseTable(gmpy2.powmod(h % m2, key.n, m2), m2, window, positions).rows
                      for m2 in (key.p2, key.q2)]
        #: ``h_s mod n^2`` (for checking against the direct computation).
        self.h_s = key._crt_square(*(rows[0][1] for rows in self._rows))

    def obfuscator(self) -> mpz:
        """A fresh ``h_s^a mod n^2`` for a new uniformly random ``a`` of ``exponent_bits`` bits."""
        return self.obfuscator_for(secrets.randbits(self.exponent_bits))

    def obfuscator_for(self, a: int) -> mpz:
        """``h_s^a mod n^2`` for a given exponent (known answers)."""
        digits = signed_digits(a, self.window)
        xp, xq = (power(rows, digits, m2) for rows, m2 in zip(self._rows, (self.key.p2, self.key.q2)))
        return mpz(1) if xp is None else self.key._crt_square(xp, xq)


def own_source(key, own_randomness: str):
    """Where a robot's own-key obfuscators come from: the key itself (``uniform``: exact
    ``r^n`` by CRT) or DJN short exponents (``short-exponent``, opt-in). One definition
    for the client's pool and the parked reservoir fill, so both draw the same distribution."""
    return key if own_randomness == "uniform" else OwnShortExponentRandomness(key)
