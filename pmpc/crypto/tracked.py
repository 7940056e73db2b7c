"""Robot-side decryption of a block's results by tracking their randomness modulo ``p^2``.

Why: a half decryption is one exponentiation ``c^(p-1) mod p^2`` (~1.3 ms
here, ~10x that on the robot's ARM CPU), and a robot decrypts its block
every iteration. But within a control step the result ciphertexts differ
only by what the coordinator did with *public* exponents. Modulo ``p^2``
every ciphertext is ``(1 + m n) T`` with ``T`` its randomness (an element
of the order-``(p-1)`` subgroup), and the coordinator's result for block
``b`` at the public point with exponents ``k`` is

    c(k) = B * (1 + P(k) n) * prod_j C_j^(k_j)

(``B`` the step's folded contributions, ``P(k)`` the public plaintext,
``C_j`` the block's static column ciphertexts), so its randomness is
``R(k) = T_B prod_j T_j^(k_j)``. The robot knows the private key, so it can
strip each ``T_j`` off the column ciphertexts once (``T_j = C_j / (1 + m_j
n)`` after one half decryption each), and it learns ``T_B`` from the first
result of each step (one half decryption). From then on

    R(k)^-1 = R(k')^-1 prod_j T_j^-(k_j - k'_j)       (fixed-base tables mod p^2)
    x = c(k) R(k)^-1 mod p^2 = 1 + m n mod p^2,   m = (x - 1)/p * q^-1 mod p

which costs a few dozen multiplications modulo ``p^2`` instead of an
exponentiation, and gives exactly the same ``m``.

It also checks the coordinator: ``x = 1 (mod p)`` holds only if the
ciphertext carries exactly the randomness of the honest result at the
public point the robot was told (and, through ``T_B``, for this step's
contributions). A ciphertext from anywhere else (another block's, another
robot's contribution, a column, a result for another point or an earlier
step, anything re-randomised or with an encrypted value added) fails it
with probability ``1 - 1/p``, and :meth:`BlockTracker.decrypt` raises
:class:`TrackingError` instead of decrypting it. So a coordinator can no
longer use a robot to decrypt ciphertexts of its choice, except in the
first round of a step, which is decrypted blindly (as every round was
before). What the check cannot see is a shift of the plaintext by a public
amount ``d`` without randomness (multiplying by ``g^d = 1 + d n``): the
sender knows ``d``, so that learns it nothing a dishonest result could not.

Security: the robot learns nothing it could not compute itself (it holds
the key); nothing is sent anywhere. Only half-mode layouts (every block's
plaintext below ``p``) are tracked; full-mode layouts keep CRT decryption.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import gmpy2
from gmpy2 import mpz

from pmpc.crypto.fixed_base import FixedBaseTable, digit_positions, power, signed_digits
from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.wire.packed import CiphertextError

__all__ = ["BlockTracker", "TrackingError", "column_randomness"]


class TrackingError(CiphertextError):
    """A result ciphertext is not the coordinator's honest result at the public point given."""


def column_randomness(key: RawPrivateKey, c: int) -> mpz:
    """``T = c / (1 + m n) mod p^2``: the randomness of ciphertext ``c`` modulo ``p^2``."""
    cp = mpz(c) % key.p2
    m = key.decrypt_half(cp)
    return cp * gmpy2.invert((1 + m * key.n) % key.p2, key.p2) % key.p2


class BlockTracker:
    """Tracks ``R(k)^-1 mod p^2`` for one block's results (see module docstring).

    Args:
        key: the robot's key.
        columns: ``j -> C_j`` for every column ``j`` of the block (the same
            ciphertexts the coordinator holds).
        window: table window bits (memory: ``2^w`` entries of 2 KiB per
            digit position and column, ~3 MB for 23 columns at ``w = 6``).
        exponent_bits: bound on ``|k_j|`` (the layout's ``exponent_bits``).
    """

    def __init__(self, key: RawPrivateKey, columns: Mapping[int, int], exponent_bits: int,
                 window: int = 6) -> None:
        self.key = key
        self.p, self.p2 = key.p, key.p2
        self.q_inv = gmpy2.invert(key.q % key.p, key.p)
        self.window = window
        positions = digit_positions(exponent_bits + 1, window)
        # Tables of T_j^-1: the tracked value is R^-1, which moves by T_j^-(k_j - k'_j).
        self.tables = {j: FixedBaseTable(gmpy2.invert(column_randomness(key, c), self.p2), self.p2,
                                         window, positions).rows
                       for j, c in sorted(columns.items())}
        self.columns = sorted(self.tables)
        self._inverse: mpz | None = None
        self._k: dict[int, int] = {}
        #: Results decrypted with an exponentiation (resynchronising) and by tracking.
        self.full = 0
        self.tracked = 0

    @property
    def synced(self) -> bool:
        """Whether the next result can be checked and decrypted without an exponentiation."""
        return self._inverse is not None

    def reset(self) -> None:
        """A new step: the folded contributions changed, so the next result resynchronises."""
        self._inverse = None

    def decrypt(self, c: int, k: Sequence[int]) -> mpz:
        """``m mod p`` of the result ``c`` at public exponents ``k`` (indexed by column ``j``).

        Raises :class:`TrackingError` if the tracker is synchronised and
        ``c`` is not the honest result at ``k``.
        """
        cp = mpz(c) % self.p2
        if self._inverse is None:
            return self._resync(cp, k)
        inverse = self._inverse
        for j in self.columns:
            dk = int(k[j]) - self._k[j]
            if dk:
                inverse = power(self.tables[j], signed_digits(dk, self.window), self.p2, inverse)
        x = cp * inverse % self.p2
        if x % self.p != 1:
            raise TrackingError("result does not match the public point (tampered, or not this "
                                "block's result for this step)")
        self._commit(inverse, k)
        self.tracked += 1
        return (x - 1) // self.p * self.q_inv % self.p

    def _resync(self, cp: mpz, k: Sequence[int]) -> mpz:
        m = self.key.decrypt_half(cp)
        # R = c / (1 + m n); keep R^-1 = (1 + m n) / c.
        self._commit((1 + m * self.key.n) % self.p2 * gmpy2.invert(cp, self.p2) % self.p2, k)
        self.full += 1
        return m

    def _commit(self, inverse: mpz, k: Sequence[int]) -> None:
        """Remember ``R(k)^-1`` and ``k``: the point the next result is tracked from."""
        self._inverse = inverse
        self._k = {j: int(k[j]) for j in self.columns}
