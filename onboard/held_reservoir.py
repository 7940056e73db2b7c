"""The onboard process's hold on its obfuscator reservoir (:mod:`pmpc.crypto.reservoir`).

Taken whole at start (read, then removed from disk before any entry is
used), handed to the pools as reserves, and at a clean exit the unused
remainder is sealed back into a new file; a crash loses it, so an entry is
never used twice. A reservoir that cannot be used (permissions, altered,
sealed for another key) is one line on stderr and the robot computes its
obfuscators online, as without one.
"""

from __future__ import annotations

import sys
from pathlib import Path

from pmpc.crypto import reservoir as rsv
from pmpc.crypto.pool import key_fingerprint_hex
from pmpc.wire.messages import ciphertext_width

__all__ = ["HeldReservoir"]


class HeldReservoir:
    """The entries of one reservoir file while this process runs."""

    def __init__(self, path: str | Path, key) -> None:
        self.path = Path(path)
        self._owner = key_fingerprint_hex(key)
        self._secret = rsv.secret_of(key)
        self._width = ciphertext_width(int(key.n))
        self._left: list[rsv.Section] = []
        self.taken = 0
        self.refused: str | None = None

    def take(self, pools) -> int:
        """Claim the file and give its sections to ``pools`` (``(purpose, pool)`` pairs)."""
        try:
            sections = rsv.take_file(self.path, self._owner, self._secret)
        except rsv.ReservoirError as exc:
            self.refused = str(exc)
            print(f"reservoir: {exc}", file=sys.stderr, flush=True)
            return 0
        self.taken = sum(len(s.values) for s in sections)
        self._left = rsv.attach(sections, pools)
        if self.taken:
            print(f"reservoir: took {self.taken} obfuscators from {self.path} "
                  f"({', '.join(f'{k}={v}' for k, v in rsv.counts(sections).items())})", file=sys.stderr, flush=True)
        return self.taken

    def offer(self, pools) -> None:
        """Give sections no pool took so far to new pools (a neighbour's key arrived or changed)."""
        self._left = rsv.attach(self._left, pools)

    def put_back(self, pools) -> int:
        """Seal every unused entry (the pools' reserves, drained) back to the file; the count."""
        unused = rsv.drain(pools, self._left)
        self._left = []
        try:
            return rsv.put_back(self.path, unused, self._owner, self._secret, self._width)
        except OSError as exc:   # a read-only folder: the remainder is lost, never reused
            print(f"reservoir: cannot seal the unused obfuscators back to {self.path}: {exc}", file=sys.stderr)
            return 0
