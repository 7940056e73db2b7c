"""The coordinator's encrypted affine map ``[[mu~]] = y + eta([[H_mu]] y + [[c_mu]])``.

Works on one packed result ciphertext per block (per robot): with the
public point ``y`` quantized to integers ``k_j = round(y_j 2**y_frac)``,

    [[mu~_b]] = Enc(offset + y_b) * prod_j [[col_{j,b}]]^{k_j} * prod_i [[eta c_{i,b}]]

where ``Enc(offset + y_b)`` is the public plaintext ``1 + m n`` (no
randomness needed: it is public) and the last product is formed once per
control step from the robots' fresh contributions. The coordinator only
ever raises *its own static columns* to *public* exponents; it never sees a
ciphertext together with a power of it by a private number.

Speed: the column powers come from fixed-base window tables
(:mod:`coordinator.column_tables`): one modular multiplication per
non-zero signed digit of ``k_j``, zero ``y_j`` (inactive duals, the common
case) cost nothing. The window is the widest whose tables fit a memory
budget (8 bits, ~85 MB, for 4 robots; 7 for 10). With ``workers > 1`` the
columns of every block are shared out between this process and
``workers - 1`` worker processes (:mod:`coordinator.part_worker`), each
holding the tables of its share and answering with partial products; a
worker that dies is replaced by tables built here, so the map keeps giving
exact results.

Block ``b`` is under its owner's key (one Paillier key per robot, issue
16): every product for it is taken modulo that key's ``n_b^2``.

This module imports nothing that holds a plaintext model: it sees only the
public layout, the robots' public moduli and ciphertexts.
"""

from __future__ import annotations

import logging
import os
from typing import Mapping, Sequence

from gmpy2 import mpz

from coordinator.column_tables import DEFAULT_TABLE_BUDGET, ColumnPart, choose_window
from coordinator.part_worker import PartWorkerError, RemotePart, encode_exponents
from pmpc.crypto.fixed_base import digit_positions
from pmpc.wire.packed import PackedLayout

__all__ = ["EncryptedAffineMap", "auto_workers", "split_columns"]

log = logging.getLogger("pmpc.coordinator.affine")


#: Below this many column ciphertexts an iteration is too short (~0.3 ms) for a
#: second process to pay for its two pipe messages (~0.1 ms): measured V = 2
#: (38 columns) slower with two processes, V = 4 (92) and V = 10 faster.
AUTO_WORKERS_MIN_COLUMNS = 64


def auto_workers(n_columns: int) -> int:
    """Processes for a map with ``n_columns`` column ciphertexts: 2 if it pays and there are cores."""
    return 2 if n_columns >= AUTO_WORKERS_MIN_COLUMNS and (os.cpu_count() or 1) >= 2 else 1


def split_columns(keys: Sequence[tuple[int, int]], parts: int) -> list[dict[int, list[int]]]:
    """Deal every block's columns round-robin over ``parts`` (balanced shares per block).

    Part 0 is this process, which also quantizes ``y``, encodes the public
    term and folds the partial products, so it is dealt to last (it gets
    the smaller share when a block's columns do not divide evenly).
    """
    by_block: dict[int, list[int]] = {}
    for b, j in keys:
        by_block.setdefault(b, []).append(j)
    out: list[dict[int, list[int]]] = [{} for _ in range(parts)]
    for b, cols in by_block.items():
        for t, j in enumerate(sorted(cols)):
            out[(t + 1) % parts].setdefault(b, []).append(j)
    return out


class EncryptedAffineMap:
    """The per-iteration encrypted map at the coordinator (see module docstring).

    ``columns[(b, j)]`` is the ciphertext of column ``j`` of block ``b`` for
    every ``j`` in ``layout.blocks[b].cols``. Building the tables is the
    offline cost; call :meth:`begin_step` once per control step with the
    robots' contributions, then :meth:`apply` once per iteration.

    Args:
        window: fixed-base window bits; ``None`` picks the widest that fits
            ``table_budget`` bytes.
        workers: processes sharing the multiplications (this one
            included); ``None`` picks with :func:`auto_workers`.
    """

    def __init__(self, layout: PackedLayout, n: int | Sequence[int], columns: Mapping[tuple[int, int], int],
                 window: int | None = None, workers: int | None = 1,
                 table_budget: int = DEFAULT_TABLE_BUDGET) -> None:
        keys = [(b, j) for b, blk in enumerate(layout.blocks) for j in blk.cols]
        missing = [k for k in keys if k not in columns]
        if missing:
            raise ValueError(f"missing column ciphertexts for (block, column) {missing[:3]}")
        if window is None:
            window = choose_window(len(keys), layout.exponent_bits, layout.key_bits, table_budget)
        if not 2 <= window <= 12:
            raise ValueError(f"window must be 2..12 bits, got {window}")
        if workers is None:
            workers = auto_workers(len(keys))
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        if layout.exponent_bits > 62:  # the pipe carries exponents as int64
            workers = 1
        self.layout = layout
        # ``n`` of every robot's key (or one for all); block b is under its owner's.
        per_robot = [int(v) for v in n] if isinstance(n, (list, tuple)) else None
        self.n = [mpz(per_robot[blk.owner] if per_robot else n) for blk in layout.blocks]
        self.n2 = [v * v for v in self.n]
        self.window = window
        # One bit more than |k| needs: differences of two exponents must fit too.
        self.positions = digit_positions(layout.exponent_bits + 1, window)
        shares = [{(b, j): columns[(b, j)] for b, cols in share.items() for j in cols}
                  for share in split_columns(keys, workers)]
        self._remote = [RemotePart(window, self.positions, [int(v) for v in self.n], share)
                        for share in shares[1:]]
        self._local = [ColumnPart(self.n2, shares[0], window, self.positions)]
        for part in list(self._remote):
            try:
                part.wait_ready()
            except PartWorkerError as exc:
                self._replace(part, exc)
        self._base: list[mpz] | None = None

    @property
    def workers(self) -> int:
        """Worker processes still running (0 once all were replaced or closed)."""
        return len(self._remote)

    def close(self) -> None:
        for part in self._remote:
            part.close()
        self._remote = []

    def _replace(self, part: RemotePart, exc: Exception) -> None:
        """A worker failed: build its tables here and carry on without it."""
        log.warning("event=coord_worker_lost pid=%s reason=%s (its columns move into this process)",
                    part.proc.pid, exc)
        self._remote.remove(part)
        part.close(timeout=0.5)
        self._local.append(ColumnPart(self.n2, part.columns, self.window, self.positions))

    def begin_step(self, contributions: Mapping[int, Sequence[int]]) -> None:
        """Fold this step's contributions (block -> ciphertexts)."""
        base = []
        for b, blk in enumerate(self.layout.blocks):
            got = list(contributions.get(b, ()))
            if len(got) != len(blk.contributors):
                raise ValueError(f"block {b}: expected {len(blk.contributors)} contributions, "
                                 f"got {len(got)}")
            acc = mpz(1)
            for c in got:
                acc = acc * mpz(c) % self.n2[b]
            base.append(acc)
        self._base = base

    def apply(self, y: Sequence[float]) -> list[mpz]:
        """One iteration: the result ciphertext of every block at public point ``y``."""
        if self._base is None:
            raise RuntimeError("begin_step() must be called before apply()")
        k = self.layout.quantize_y(y)
        sent = []
        if self._remote:
            frame = encode_exponents(k)
            for part in list(self._remote):
                try:
                    part.send(frame)
                    sent.append(part)
                except PartWorkerError as exc:
                    self._replace(part, exc)
        acc = self._plain_and_base(k)
        for part in self._local[:]:
            self._fold(acc, part.partials(k))
        for part in sent:
            try:
                got = part.receive()
            except PartWorkerError as exc:
                self._replace(part, exc)
                got = self._local[-1].partials(k)
            self._fold(acc, got)
        return acc

    def _plain_and_base(self, k: Sequence[int]) -> list[mpz]:
        n, n2 = self.n, self.n2
        return [self._base[b] * (1 + self.layout.encode_public(b, k) % n[b] * n[b]) % n2[b]
                for b in range(len(self.layout.blocks))]

    def _fold(self, acc: list[mpz], partials: Sequence[int]) -> None:
        for b, v in enumerate(partials):
            if v != 1:
                acc[b] = acc[b] * v % self.n2[b]
