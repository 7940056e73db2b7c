"""Fixed-base window tables: ``base^k`` for many ``k`` at one modular multiplication per digit.

Both ends of the encrypted iteration raise a *fixed* element to a new public
exponent every iteration: the coordinator its static column ciphertexts
modulo ``n^2`` (:mod:`coordinator.column_tables`), a robot the randomness of
its block's columns modulo ``p^2`` (:mod:`pmpc.crypto.tracked`). With the
base fixed, a table of ``base^(d 2^(w i))`` for signed digits ``d`` turns
each exponentiation into one multiplication per non-zero ``w``-bit digit of
the exponent: about ``bits / w`` multiplications instead of ``~1.5 bits``.
Negative exponents cost nothing extra: the table holds the inverse powers
too, and Python's negative indexing picks them.
"""

from __future__ import annotations

import gmpy2
from gmpy2 import mpz

__all__ = ["signed_digits", "digit_positions", "FixedBaseTable", "power"]


def signed_digits(k: int, window: int) -> list[tuple[int, int]]:
    """``k = sum d_i 2^(window i)`` with ``-2^(w-1) < d_i <= 2^(w-1)``; non-zero ``(i, d_i)`` only."""
    out = []
    full, half = 1 << window, 1 << (window - 1)
    i = 0
    while k:
        d = k & (full - 1)
        if d > half:
            d -= full
        if d:
            out.append((i, d))
        k = (k - d) >> window
        i += 1
    return out


def digit_positions(exponent_bits: int, window: int) -> int:
    """Table rows needed for exponents below ``2**exponent_bits`` (one more for the recoding carry)."""
    return (exponent_bits + window - 1) // window + 1


class FixedBaseTable:
    """``rows[i][d] = base^(d 2^(w i))`` for ``-2^(w-1) < d <= 2^(w-1)``, ``i < positions``.

    Row layout: ``[1, b, b^2, .., b^half, b^-half, .., b^-1]`` (``2^w + 1``
    entries), so a negative digit indexes from the end. Built with
    ``2^(w-1)`` multiplications per position and sign plus one squaring to
    reach the next position (``b^(2^(w(i+1))) = (b^(2^(w-1) 2^(w i)))^2``).
    """

    __slots__ = ("rows",)

    def __init__(self, base: int, n2: mpz, window: int, positions: int) -> None:
        half = 1 << (window - 1)
        b = mpz(base) % n2
        pos = self._chain(b, n2, half, positions)
        neg = self._chain(gmpy2.invert(b, n2), n2, half, positions)
        self.rows = [p + n[:0:-1] for p, n in zip(pos, neg)]

    @staticmethod
    def _chain(b: mpz, n2: mpz, half: int, positions: int) -> list[list[mpz]]:
        rows = []
        for _ in range(positions):
            row = [mpz(1), b]
            for _ in range(half - 1):
                row.append(row[-1] * b % n2)
            rows.append(row)
            b = row[half] * row[half] % n2
        return rows


def power(rows: list[list[mpz]], digits: list[tuple[int, int]], modulus: mpz, acc: mpz | None = None) -> mpz | None:
    """``acc * base^k`` from a table's ``rows`` and the signed digits of ``k`` (``None`` = nothing yet)."""
    for i, d in digits:
        acc = rows[i][d] if acc is None else acc * rows[i][d] % modulus
    return acc
