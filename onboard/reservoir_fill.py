"""Filling a robot's obfuscator reservoir while it is parked (``pmpc keys reservoir``).

Per control period a robot encrypts one contribution under its own key and,
with a successor, one share under each key it encrypts to; so ``N`` periods
need ``N`` obfuscators per key, of the kind the client would draw for that
key (own: uniform unless ``--own-randomness short-exponent``; a neighbour's:
short-exponent unless ``--neighbour-randomness full``). The sources are the
client's own (:class:`onboard.peer_keys.PeerKeys` builds the neighbours'),
so a reservoir value has exactly the distribution of an online one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from onboard.peer_keys import PeerKeys
from pmpc.crypto import reservoir as rsv
from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.crypto.pool import ObfuscatorPool, key_fingerprint_hex
from pmpc.crypto.short_exp import own_source
from pmpc.provision import robot_model
from pmpc.wire.messages import ciphertext_width

__all__ = ["FillResult", "fill_reservoir", "sources"]


@dataclass(frozen=True)
class FillResult:
    """What one fill added and what it cost this host."""

    per_key: int
    keys: int
    added: int
    total: int          # in the file afterwards (appended to what was there)
    cpu_s: float        # this thread's CPU seconds computing them
    wall_s: float


def sources(store, own_randomness: str = "uniform", neighbour_randomness: str = "short-exponent"):
    """``(purpose, pool)`` for the robot's own key and each key it encrypts to, as the client has them."""
    key = RawPrivateKey(store.public_key, store.private_key)
    own = ObfuscatorPool(own_source(key, own_randomness), 1)
    peers = PeerKeys(store, robot_model(store.model), key, own, 1,
                     short_exponent=neighbour_randomness == "short-exponent")
    return key, [("own", own)] + [("neighbour", p) for _k, p in peers.peers.values() if p is not own]


def fill_reservoir(store, path: Path | str, periods: int, *, own_randomness: str = "uniform",
                   neighbour_randomness: str = "short-exponent",
                   progress: Callable[[int, int], None] | None = None) -> FillResult:
    """Compute ``periods`` obfuscators per key and append them to the reservoir at ``path``.

    The existing file is taken first (as the robot would take it), so an
    entry is never in two places even if a robot started meanwhile; a fill
    that is interrupted loses what it held, it never duplicates it.
    """
    if periods < 1:
        raise ValueError("periods must be >= 1")
    key, pools = sources(store, own_randomness, neighbour_randomness)
    owner, secret = key_fingerprint_hex(key), rsv.secret_of(key)
    old = rsv.take_file(path, owner, secret)
    t0, c0 = time.monotonic(), time.thread_time()
    new = []
    done, total = 0, periods * len(pools)
    for purpose, pool in pools:
        values = []
        for _ in range(periods):
            values.append(int(pool.key.obfuscator()))
            done += 1
            if progress is not None:
                progress(done, total)
        new.append(rsv.Section(*pool.slot(purpose), tuple(values)))
    cpu_s, wall_s = time.thread_time() - c0, time.monotonic() - t0
    written = rsv.write_file(path, old + new, owner, secret, ciphertext_width(int(key.n)))
    return FillResult(periods, len(pools), total, written, cpu_s, wall_s)
