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
n)`` after one half decryption each; the fleet owner does this and a robot's
key store carries only the inverses ``T_j^-1 mod p^2``), and it knows ``T_B`` for each step
(see below; without pair keys it learns it from the step's first result by
one half decryption). From then on

    R(k)^-1 = R(k')^-1 prod_j T_j^-(k_j - k'_j)       (fixed-base tables mod p^2)
    x = c(k) R(k)^-1 mod p^2 = 1 + m n mod p^2,   m = (x - 1)/p * q^-1 mod p

which costs a few dozen multiplications modulo ``p^2`` instead of an
exponentiation, and gives exactly the same ``m``.

**The first result of a step**. Told ``T_B^-1`` before the
first result (:meth:`BlockTracker.expect`: the owner inverted its own
contribution's randomness when it encrypted, and opens the other
contributor's inverse from a sealed blob, :mod:`pmpc.crypto.sealed`), the
tracker needs no exponentiation there either. Write ``C(k) = prod_j
T_j^-k_j``, so ``R(k)^-1 = T_B^-1 C(k)``. Between steps
(:meth:`BlockTracker.prepare`, off the critical path) it carries ``C`` over
from the previous step's last result at ``k'`` to the point ``k~`` the next
step will start from (the ``mu`` the coordinator broadcast: it warm-starts
there):

    C(k~) = R_old(k')^-1 * T_B_old * prod_j T_j^-(k~_j - k'_j)

(or from ``C(0) = 1`` through the tables, before any step), and the first
result at ``k`` then costs ``R(k)^-1 = C(k~) T_B^-1 prod_j T_j^-(k_j - k~_j)``:
one or two multiplications when ``k = k~``. Without :meth:`~BlockTracker.prepare`
the same carry-over runs in the first decryption. Without
:meth:`~BlockTracker.expect` (a key store made before pair keys existed)
the first result is half-decrypted and ``R^-1`` taken from it, as before.

It also checks the coordinator: ``x = 1 (mod p)`` holds only if the
ciphertext carries exactly the randomness of the honest result at the
public point the robot was told (and, through ``T_B``, for this step's
contributions). A ciphertext from anywhere else (another block's, another
robot's contribution, a column, a result for another point or an earlier
step, anything re-randomised or with an encrypted value added) fails it
with probability ``1 - 1/p``, and :meth:`BlockTracker.decrypt` raises
:class:`TrackingError` instead of decrypting it. So a coordinator cannot
use a robot to decrypt ciphertexts of its choice, in any round when
``T_B`` is known (only a first round decrypted blindly, without
:meth:`~BlockTracker.expect`, is unchecked). What the check cannot see is a shift of the plaintext by a public
amount ``d`` without randomness (multiplying by ``g^d = 1 + d n``). That is
not harmless: a known ``d`` per slot moves the robot's answer from
``max(0, mu~)`` to ``max(0, mu~ + d)`` and so un-clips the projection (docs/threat-model.md,
"the public shift").

What the robot holds: the inverses ``T_j^-1 mod p^2`` of its own blocks'
column randomness, and no column ciphertext. The ciphertexts would be more:
decrypted with the robot's key they give ``eta H_mu`` on its own rows, which
couple to its predecessor's private model (the leader's ``H^-1``
rows and weights can be rebuilt from them). A ``T_j`` mod ``p^2`` is a random
element of the order-``(p-1)`` subgroup and carries no plaintext. What the
robot learns while tracking are its own blocks' results, as with any
decryption. Nothing is sent anywhere. Only half-mode layouts (every
block's plaintext below ``p``) are tracked; full-mode layouts keep CRT
decryption.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import gmpy2
from gmpy2 import mpz

from pmpc.crypto.fixed_base import FixedBaseTable, digit_positions, signed_digits
from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.wire.packed import CiphertextError

__all__ = ["BlockTracker", "TrackingError", "column_inverse", "column_randomness", "DEFAULT_WINDOW"]

#: Table window bits. 8: ~5 multiplications for a 34-bit exponent change
#: (6 at 6 bits), tables of 7 x 257 entries of 256 bytes per column (2048-bit
#: key): ~13 MB for a follower's 28 columns.
DEFAULT_WINDOW = 8


class TrackingError(CiphertextError):
    """A result ciphertext is not the coordinator's honest result at the public point given."""


def column_randomness(key: RawPrivateKey, c: int) -> mpz:
    """``T = c / (1 + m n) mod p^2``: the randomness of ciphertext ``c`` modulo ``p^2``."""
    cp = mpz(c) % key.p2
    m = key.decrypt_half(cp)
    return cp * gmpy2.invert((1 + m * key.n) % key.p2, key.p2) % key.p2


def column_inverse(key: RawPrivateKey, c: int) -> mpz:
    """``T^-1 mod p^2`` for ciphertext ``c``: what a tracker's tables are built from.

    The fleet owner computes it for each column of a robot's own blocks and
    writes it into that robot's key store instead of the ciphertext, which
    would decrypt to ``eta H_mu`` on the robot's rows.
    """
    return gmpy2.invert(column_randomness(key, c), key.p2)


class BlockTracker:
    """Tracks ``R(k)^-1 mod p^2`` for one block's results (see module docstring).

    Args:
        key: the robot's key.
        inverses: ``j -> T_j^-1 mod p^2`` for every column ``j`` of the block
            (what the key store carries: the fleet owner computed them with
            :func:`column_inverse`; no ciphertext is needed here).
        window: table window bits (memory: ``2^w + 1`` entries of ``key_bits/8``
            bytes per digit position and column; see :data:`DEFAULT_WINDOW`).
        exponent_bits: bound on ``|k_j|`` (the layout's ``exponent_bits``).
    """

    def __init__(self, key: RawPrivateKey, inverses: Mapping[int, int], exponent_bits: int,
                 window: int = DEFAULT_WINDOW) -> None:
        self.key = key
        self.p, self.p2 = key.p, key.p2
        self.q_inv = gmpy2.invert(key.q % key.p, key.p)
        self.window = window
        positions = digit_positions(exponent_bits + 1, window)
        # Tables of T_j^-1: the tracked value is R^-1, which moves by T_j^-(k_j - k'_j).
        self.tables = {j: FixedBaseTable(self._unit(j, t), self.p2, window, positions).rows
                       for j, t in sorted(inverses.items())}
        self.columns = sorted(self.tables)
        self._rows = [self.tables[j] for j in self.columns]
        self._zero = [0] * len(self.columns)
        self._inverse: mpz | None = None   # R(k')^-1 of the last result decrypted
        self._k: list[int] = self._zero    # its k' (the exponents of self.columns, in order)
        self._tb_inv: mpz | None = None    # its step's T_B^-1, when known (for the carry-over)
        self._fresh = True                 # the next result is the first of a step
        self._expected: mpz | None = None  # that step's T_B^-1, if told
        self._column: mpz | None = None    # C(k~) = prod_j T_j^-k~_j, prepared for the next step
        self._column_k: list[int] = self._zero
        #: Results decrypted with an exponentiation (resynchronising), and by tracking
        #: (``first_tracked`` of them the first of their step).
        self.full = 0
        self.tracked = 0
        self.first_tracked = 0

    @classmethod
    def from_columns(cls, key: RawPrivateKey, columns: Mapping[int, int], exponent_bits: int,
                     window: int = DEFAULT_WINDOW) -> "BlockTracker":
        """A tracker from the block's column ciphertexts ``j -> C_j`` (whoever holds them:
        the fleet owner, the in-process engine, tests); a robot gets the inverses instead."""
        return cls(key, {j: column_inverse(key, c) for j, c in columns.items()}, exponent_bits, window)

    def _unit(self, j: int, t: int) -> mpz:
        """``T_j^-1`` checked to be a unit below ``p^2`` (a store's value, parsed elsewhere)."""
        t = mpz(t)
        if not 0 < t < self.p2 or t % self.p == 0:
            raise ValueError(f"column {j}: T_j^-1 is not a unit below p^2")
        return t

    @property
    def synced(self) -> bool:
        """Whether the next result can be checked and decrypted without an exponentiation."""
        return not self._fresh or self._expected is not None

    def reset(self) -> None:
        """A new step: the folded contributions changed. Its first result is half-decrypted
        unless :meth:`expect` tells the new ``T_B^-1`` first."""
        self._fresh, self._expected = True, None

    def expect(self, t_b_inverse: int) -> None:
        """A new step whose folded contributions' randomness mod ``p^2`` has inverse
        ``t_b_inverse``: its first result is tracked (carried over) and checked."""
        t = mpz(t_b_inverse) % self.p2
        if t == 0 or t % self.p == 0:
            raise TrackingError("the step's contribution randomness is not a unit mod p^2")
        self._fresh, self._expected = True, t

    def prepare(self, k: Sequence[int]) -> None:
        """Between steps: carry ``C`` to the point ``k`` the next step is expected to start
        from, so its first result costs a few multiplications (any other point still works)."""
        kc = self._own(k)
        self._column, self._column_k = self._column_at(kc), kc

    def _own(self, k: Sequence[int]) -> list[int]:
        """The exponents of this block's columns, in order."""
        return [int(k[j]) for j in self.columns]

    def _column_at(self, kc: list[int]) -> mpz:
        """``C(k)`` from the best known start: a prepared ``C``, the last result, or ``C(0) = 1``."""
        if self._column is not None:
            start, since = self._column, self._column_k
        elif self._inverse is not None and self._tb_inv is not None:
            start, since = self._inverse * gmpy2.invert(self._tb_inv, self.p2) % self.p2, self._k
        else:
            start, since = mpz(1), self._zero
        return self._move(start, since, kc)

    def _move(self, value: mpz, since: list[int], kc: list[int]) -> mpz:
        """``value * prod_j T_j^-(k_j - since_j)`` (the tables hold ``T_j^-1``)."""
        p2, w = self.p2, self.window
        for rows, a, b in zip(self._rows, kc, since):
            if a != b:
                for i, d in signed_digits(a - b, w):
                    value = value * rows[i][d] % p2
        return value

    def decrypt(self, c: int, k: Sequence[int]) -> mpz:
        """``m mod p`` of the result ``c`` at public exponents ``k`` (indexed by column ``j``).

        Raises :class:`TrackingError` if the tracker is synchronised and
        ``c`` is not the honest result at ``k`` (the tracker is then unchanged).
        """
        cp = mpz(c) % self.p2
        first = self._fresh
        kc = self._own(k)
        if first and self._expected is None:
            return self._resync(cp, kc)
        if first:
            tb_inv = self._expected
            inverse = self._column_at(kc) * tb_inv % self.p2
        else:
            tb_inv = self._tb_inv
            inverse = self._move(self._inverse, self._k, kc)
        x = cp * inverse % self.p2
        if x % self.p != 1:
            raise TrackingError("result does not match the public point (tampered, or not this "
                                "block's result for this step)")
        self._commit(inverse, kc, tb_inv)
        self.tracked += 1
        self.first_tracked += first
        return (x - 1) // self.p * self.q_inv % self.p

    def _resync(self, cp: mpz, kc: list[int]) -> mpz:
        m = self.key.decrypt_half(cp)
        # R = c / (1 + m n); keep R^-1 = (1 + m n) / c. T_B stays unknown.
        self._commit((1 + m * self.key.n) % self.p2 * gmpy2.invert(cp, self.p2) % self.p2, kc, None)
        self.full += 1
        return m

    def _commit(self, inverse: mpz, kc: list[int], tb_inv: mpz | None) -> None:
        """Remember ``R(k)^-1``, ``k`` and the step's ``T_B^-1``: where the next result is tracked from."""
        self._inverse, self._tb_inv = inverse, tb_inv
        self._k = kc
        self._fresh, self._expected = False, None
        self._column = None  # stale: the next prepare() starts from this result
