"""The coordinator's share of the encrypted map: column tables and their products.

The coordinator raises each static column ciphertext ``[[col_{j,b}]]`` to
the public exponent ``k_j = round(y_j 2**y_frac)`` every iteration, through
fixed-base window tables (:mod:`pmpc.crypto.fixed_base`, docs/design.md,
lever 3). A :class:`ColumnPart` holds the tables of any subset of (block, column)
pairs and multiplies out its share of every block's product; the
coordinator splits the columns over several parts so that they can run in
separate processes (:mod:`coordinator.part_worker`), and the partial
products multiply together to the same ciphertext. :func:`choose_window`
sizes the tables to a memory budget.

Why one reduction per factor: measured with gmpy2 2.3 on 4096-bit values,
``acc * t % n2`` per factor (~4.4 us) beats multiplying factors in pairs
before one reduction of the 12288-bit product (~5.4 us per factor) and any
deeper product tree (GMP's division dominates at these sizes).
"""

from __future__ import annotations

from typing import Mapping, Sequence

from gmpy2 import mpz

from pmpc.crypto.fixed_base import FixedBaseTable, digit_positions, power, signed_digits

__all__ = ["ColumnPart", "choose_window", "table_bytes", "DEFAULT_TABLE_BUDGET", "WINDOWS"]

#: Windows tried by :func:`choose_window`, best first.
WINDOWS = (8, 7, 6, 5, 4)
#: Default memory budget for all of one fleet's tables (bytes).
DEFAULT_TABLE_BUDGET = 192 * 2**20
#: Bytes one table entry costs in memory beyond its ciphertext (mpz header, list slot).
_ENTRY_OVERHEAD = 48


def table_bytes(entries: int, exponent_bits: int, key_bits: int, window: int) -> int:
    """Estimated memory of the tables of ``entries`` columns at ``window``."""
    per_entry = (2 * key_bits) // 8 + _ENTRY_OVERHEAD
    return entries * digit_positions(exponent_bits, window) * ((1 << window) + 1) * per_entry


def choose_window(entries: int, exponent_bits: int, key_bits: int,
                  budget_bytes: int = DEFAULT_TABLE_BUDGET) -> int:
    """The widest window whose tables fit ``budget_bytes`` (fewest multiplications per iteration).

    Each extra bit of window doubles the memory and the set-up work and
    saves about ``1/w`` of the iteration's multiplications; 4 bits is the
    floor (below it the tables stop paying for themselves).
    """
    for w in WINDOWS:
        if table_bytes(entries, exponent_bits, key_bits, w) <= budget_bytes:
            return w
    return WINDOWS[-1]


class ColumnPart:
    """Tables for a set of (block, column) pairs and their share of each block's product.

    ``columns[(b, j)]`` is the ciphertext of column ``j`` of block ``b``.
    The part remembers the exponents of its last call and each block's
    product at them: consecutive iterations of a solve move ``y`` a little,
    so ``prod col^(k_j - k_j')`` often has far fewer non-zero digits than
    ``prod col^(k_j)``. Every call picks, per block, whichever of the two
    takes fewer multiplications; either gives the same ciphertext (the
    exponents are exact integers), so the state only changes the cost.
    """

    def __init__(self, n2: Sequence[int], columns: Mapping[tuple[int, int], int],
                 window: int, positions: int) -> None:
        #: ``n^2`` of each block's key (a block is under its owner's key).
        self.n2 = [mpz(v) for v in n2]
        self.window = window
        self.n_blocks = n_blocks = len(self.n2)
        self.by_block: list[list[tuple[int, list[list[mpz]]]]] = [[] for _ in range(n_blocks)]
        for (b, j), c in sorted(columns.items()):
            if not 0 <= b < n_blocks:
                raise ValueError(f"column ({b}, {j}) names a block outside 0..{n_blocks - 1}")
            self.by_block[b].append((j, FixedBaseTable(c, self.n2[b], window, positions).rows))
        self.columns = sorted({j for blk in self.by_block for j, _ in blk})
        self._prev = {j: 0 for j in self.columns}
        self._products = [mpz(1)] * n_blocks
        #: Multiplications done by the last call (for benchmarks and tests).
        self.last_multiplications = 0

    def partials(self, k: Sequence[int]) -> list[mpz]:
        """``prod_j [[col_{j,b}]]^{k_j}`` over this part's columns, for every block ``b``."""
        w, prev = self.window, self._prev
        fresh = {j: signed_digits(int(k[j]), w) for j in self.columns if k[j]}
        delta = {j: signed_digits(int(k[j]) - prev[j], w) for j in self.columns if k[j] != prev[j]}
        out, count = [], 0
        for b, blk in enumerate(self.by_block):
            cost_fresh = sum(len(fresh.get(j, ())) for j, _ in blk)
            cost_delta = sum(len(delta.get(j, ())) for j, _ in blk)
            if cost_delta < cost_fresh:
                acc, count = self._product(blk, delta, self._products[b], self.n2[b]), count + cost_delta
            else:
                acc, count = self._product(blk, fresh, None, self.n2[b]), count + cost_fresh
            self._products[b] = acc
            out.append(acc)
        self._prev = {j: int(k[j]) for j in self.columns}
        self.last_multiplications = count
        return out

    def _product(self, blk, digits: Mapping[int, list[tuple[int, int]]], acc: mpz | None, n2: mpz) -> mpz:
        for j, rows in blk:
            dj = digits.get(j)
            if dj:
                acc = power(rows, dj, n2, acc)
        return mpz(1) if acc is None else acc
