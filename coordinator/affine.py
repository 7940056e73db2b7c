"""The coordinator's encrypted affine map ``[[mu~]] = y + eta([[H_mu]] y + [[c_mu]])``.

Works on one packed result ciphertext per block (per robot): with the
public point ``y`` quantized to integers ``k_j = round(y_j 2**y_frac)``,

    [[mu~_b]] = Enc(offset + y_b) * prod_j [[col_{j,b}]]^{k_j} * prod_i [[eta c_{i,b}]]

where ``Enc(offset + y_b)`` is the public plaintext ``1 + m n`` (no
randomness needed: it is public) and the last product is formed once per
control step from the robots' fresh contributions. The coordinator only
ever raises *its own static columns* to *public* exponents; it never sees a
ciphertext together with a power of it by a private number.

Speed (DESIGN.md lever 3): each static column gets a fixed-base table of
``col^(+-d 2^(w i))`` for ``1 <= d <= 2^(w-1)`` (so negative ``y``, which
FISTA produces, costs nothing extra). Each ``k_j`` is recoded into signed
``w``-bit digits, and every non-zero digit costs exactly one modular
multiplication: about ``ceil(bits/w)`` per non-zero ``y_j`` and block,
against ``~1.5 bits`` for a plain exponentiation. Zero ``y_j`` (inactive
duals, the common case) cost nothing. Factors are multiplied in pairs
before each reduction (one 8192-bit reduction instead of two 4096-bit
ones). Memory: ``2^w`` ciphertexts per digit position and column, about
28 MB for 4 robots and 77 MB for 10 at ``w = 6``. (Bucket accumulation with
tables of ``col^(2^(w i))`` only would need ``2^w`` fewer entries but about
``2^w`` extra multiplications per block to combine the buckets; measured
slower here.) Blocks are independent and can be spread over worker threads
whose gmpy2 contexts release the GIL.

This module imports nothing that holds a plaintext model: it sees only the
public layout, the public key's ``n`` and ciphertexts.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Mapping, Sequence

import gmpy2
from gmpy2 import mpz

from pmpc.wire.packed import PackedLayout

__all__ = ["FixedBaseTable", "EncryptedAffineMap", "signed_digits"]


def _release_gil() -> None:
    gmpy2.get_context().allow_release_gil = True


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


class FixedBaseTable:
    """``base^(d 2^(w i))`` and ``base^(-d 2^(w i))`` for ``1 <= d <= 2^(w-1)``, ``i < digits``.

    With signed digits any exponent below ``2^(w (digits-1))`` in absolute
    value is a product of one entry per non-zero digit. Built with
    ``2^(w-1)`` multiplications per position and sign, plus one squaring to
    reach the next position (``base^(2^(w(i+1))) = (base^(2^(w-1) 2^(w i)))^2``).
    """

    __slots__ = ("pos", "neg")

    def __init__(self, base: int, n2: mpz, window: int, digits: int) -> None:
        half = 1 << (window - 1)
        b = mpz(base) % n2
        self.pos = self._chain(b, n2, half, digits)
        self.neg = self._chain(gmpy2.invert(b, n2), n2, half, digits)

    @staticmethod
    def _chain(b: mpz, n2: mpz, half: int, digits: int) -> list[list[mpz]]:
        rows = []
        for _ in range(digits):
            row = [mpz(1), b]
            for _ in range(half - 1):
                row.append(row[-1] * b % n2)
            rows.append(row)
            b = row[half] * row[half] % n2
        return rows


class EncryptedAffineMap:
    """The per-iteration encrypted map at the coordinator (see module docstring).

    ``columns[(b, j)]`` is the ciphertext of column ``j`` of block ``b`` for
    every ``j`` in ``layout.blocks[b].cols``. Building the tables is the
    offline cost; call :meth:`begin_step` once per control step with the
    robots' contributions, then :meth:`apply` once per iteration.
    """

    def __init__(self, layout: PackedLayout, n: int, columns: Mapping[tuple[int, int], int],
                 window: int = 6, workers: int = 2) -> None:
        if not 2 <= window <= 12:
            raise ValueError(f"window must be 2..12 bits, got {window}")
        self.layout = layout
        self.n = mpz(n)
        self.n2 = self.n * self.n
        self.window = window
        self.digits = (layout.exponent_bits + window - 1) // window + 1
        self._executor = (ThreadPoolExecutor(workers, thread_name_prefix="pmpc-coord",
                                             initializer=_release_gil) if workers > 1 else None)
        keys = [(b, j) for b, blk in enumerate(layout.blocks) for j in blk.cols]
        missing = [k for k in keys if k not in columns]
        if missing:
            raise ValueError(f"missing column ciphertexts for (block, column) {missing[:3]}")
        tables = self._map(lambda k: FixedBaseTable(columns[k], self.n2, window, self.digits), keys)
        self._tables: list[list[tuple[int, FixedBaseTable]]] = [[] for _ in layout.blocks]
        for (b, j), t in zip(keys, tables):
            self._tables[b].append((j, t))
        self._base: list[mpz] | None = None

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None

    def _map(self, fn, items):
        if self._executor is None:
            return [fn(x) for x in items]
        return list(self._executor.map(fn, items))

    def begin_step(self, contributions: Mapping[int, Sequence[int]]) -> None:
        """Fold this step's contributions (block -> ciphertexts) and the offset."""
        base = []
        for b, blk in enumerate(self.layout.blocks):
            got = list(contributions.get(b, ()))
            if len(got) != len(blk.contributors):
                raise ValueError(f"block {b}: expected {len(blk.contributors)} contributions, "
                                 f"got {len(got)}")
            acc = mpz(1)
            for c in got:
                acc = acc * mpz(c) % self.n2
            base.append(acc)
        self._base = base

    def apply(self, y: Sequence[float]) -> list[mpz]:
        """One iteration: the result ciphertext of every block at public point ``y``."""
        if self._base is None:
            raise RuntimeError("begin_step() must be called before apply()")
        k = self.layout.quantize_y(y)
        digits = {j: signed_digits(kj, self.window) for j, kj in enumerate(k) if kj}
        return self._map(lambda b: self._block(b, k, digits), range(len(self.layout.blocks)))

    def _block(self, b: int, k: Sequence[int], digits: Mapping[int, list]) -> mpz:
        n2 = self.n2
        plain = self.layout.encode_public(b, k) % self.n
        terms = [self._base[b], 1 + plain * self.n]
        for j, table in self._tables[b]:
            for i, d in digits.get(j, ()):
                terms.append(table.pos[i][d] if d > 0 else table.neg[i][-d])
        # One reduction per *pair* of factors: a 4096 x 4096-bit product and
        # one 8192-bit reduction beat two reductions (measured ~25% faster).
        acc = terms[0] * terms[1] % n2
        for t in range(2, len(terms) - 1, 2):
            acc = acc * (terms[t] * terms[t + 1]) % n2
        if len(terms) % 2:
            acc = acc * terms[-1] % n2
        return acc
