"""A pool of precomputed obfuscators ``r^n mod n^2``, refilled off the critical path.

A fresh encryption is one multiplication once ``r^n`` is known; computing
``r^n`` is the expensive part (docs/design.md, levers 6 and 12). The robot keeps a
pool and refills it in idle time, from a background thread whose gmpy2
context releases the GIL, so the control loop only pops. Every obfuscator is
used exactly once (a reused ``r`` would link two ciphertexts).

When the pool runs dry :meth:`ObfuscatorPool.take` computes one on the spot
and counts a miss, so correctness never depends on the refill keeping up.
"""

from __future__ import annotations

import threading
from collections import deque

from pmpc.crypto.paillier_raw import RawPrivateKey, RawPublicKey, release_gil_in_this_thread

__all__ = ["ObfuscatorPool"]


class ObfuscatorPool:
    """Single-use ``r^n`` values for one key (own or another robot's public key); thread-safe."""

    def __init__(self, key: RawPrivateKey | RawPublicKey, target: int = 16) -> None:
        if target < 1:
            raise ValueError("pool target must be >= 1")
        self.key = key
        self.target = target
        self.misses = 0
        self.taken = 0
        self.computed = 0   # by fill() and the background thread; misses are counted apart
        self._items: deque = deque()
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._stop = False

    def __len__(self) -> int:
        return len(self._items)

    def fill(self, count: int | None = None) -> None:
        """Synchronously add ``count`` obfuscators (default: up to the target)."""
        todo = self.target - len(self._items) if count is None else count
        for _ in range(max(0, todo)):
            value = self.key.obfuscator()
            with self._cond:
                self._items.append(value)
                self.computed += 1

    def counts(self) -> dict[str, int]:
        """Taken, computed ahead (fill and refill) and missed (computed on the spot) so far."""
        with self._cond:
            return {"taken": self.taken, "computed": self.computed, "misses": self.misses, "held": len(self._items)}

    def take(self):
        """Pop one obfuscator (computing one now if the pool is empty)."""
        with self._cond:
            self.taken += 1
            if self._items:
                value = self._items.popleft()
                self._cond.notify_all()
                return value
            self.misses += 1
            self._cond.notify_all()
        return self.key.obfuscator()

    # --- background refill -----------------------------------------------------
    def start(self) -> None:
        """Keep the pool at its target from a daemon thread until :meth:`stop`."""
        if self._thread is not None:
            return
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="pmpc-obfuscators", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    def _run(self) -> None:
        release_gil_in_this_thread()
        while True:
            with self._cond:
                while not self._stop and len(self._items) >= self.target:
                    self._cond.wait()
                if self._stop:
                    return
            value = self.key.obfuscator()
            with self._cond:
                self._items.append(value)
                self.computed += 1
