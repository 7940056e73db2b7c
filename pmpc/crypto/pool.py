"""A pool of precomputed obfuscators ``r^n mod n^2``, refilled off the critical path.

A fresh encryption is one multiplication once ``r^n`` is known; computing
``r^n`` is the expensive part (docs/design.md, levers 6 and 12). The robot keeps a
pool and refills it in idle time, from a background thread whose gmpy2
context releases the GIL, so the control loop only pops. Every obfuscator is
used exactly once (a reused ``r`` would link two ciphertexts).

When the pool runs dry :meth:`ObfuscatorPool.take` computes one on the spot
and counts a miss, so correctness never depends on the refill keeping up.

A pool may also hold a reserve: obfuscators taken from the sealed reservoir
precomputed while the robot was parked (:mod:`pmpc.crypto.reservoir`).
:meth:`ObfuscatorPool.take` uses the reserve first; the reserve counts
towards the pool's length, so the refill computes nothing while the reserve
holds more than the target and starts only in its last ``target`` entries
(no miss when it runs out; from then on exactly the refill alone).
"""

from __future__ import annotations

import threading
from collections import deque

from gmpy2 import mpz

from pmpc.crypto.paillier_raw import RawPrivateKey, RawPublicKey, release_gil_in_this_thread

__all__ = ["ObfuscatorPool", "randomness_kind", "key_fingerprint_hex"]


def randomness_kind(source) -> str:
    """``short-exponent`` for DJN sources (:mod:`pmpc.crypto.short_exp`), else ``uniform``."""
    return "short-exponent" if hasattr(source, "exponent_bits") else "uniform"


def key_fingerprint_hex(source) -> str:
    """The fingerprint (hex) of the key a pool's source draws obfuscators for."""
    from pmpc.crypto.keystore import fingerprint_bytes

    n = getattr(source, "n", None)
    return fingerprint_bytes(int(source.key.n if n is None else n)).hex()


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
        self.from_reservoir = 0
        self._items: deque = deque()
        self._reserve: deque = deque()
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._stop = False

    def __len__(self) -> int:
        return len(self._items) + len(self._reserve)

    def slot(self, purpose: str) -> tuple[str, str, str]:
        """(purpose, fingerprint of the key, kind of randomness): the reservoir section for this pool."""
        return (purpose, key_fingerprint_hex(self.key), randomness_kind(self.key))

    def add_reserve(self, values) -> None:
        """Obfuscators from the reservoir, used before anything computed here."""
        with self._cond:
            self._reserve.extend(mpz(v) for v in values)
            self._cond.notify_all()

    def drain_reserve(self) -> list:
        """Remove and return the unused reserve (to seal it back at a clean exit): never taken after."""
        with self._cond:
            out = list(self._reserve)
            self._reserve.clear()
            return out

    def fill(self, count: int | None = None) -> None:
        """Synchronously add ``count`` obfuscators (default: up to the target)."""
        todo = self.target - len(self) if count is None else count
        for _ in range(max(0, todo)):
            value = self.key.obfuscator()
            with self._cond:
                self._items.append(value)
                self.computed += 1

    def counts(self) -> dict[str, int]:
        """Taken, computed ahead (fill and refill) and missed (computed on the spot) so far."""
        with self._cond:
            return {"taken": self.taken, "computed": self.computed, "misses": self.misses,
                    "from_reservoir": self.from_reservoir, "reserve": len(self._reserve),
                    "held": len(self._items)}

    def take(self):
        """Pop one obfuscator (computing one now if the pool is empty)."""
        with self._cond:
            self.taken += 1
            if self._reserve:
                self.from_reservoir += 1
                value = self._reserve.popleft()
                self._cond.notify_all()
                return value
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
                while not self._stop and len(self) >= self.target:
                    self._cond.wait()
                if self._stop:
                    return
            value = self.key.obfuscator()
            with self._cond:
                self._items.append(value)
                self.computed += 1
