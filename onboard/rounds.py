"""Robot side of the encrypted rounds: contribute, then decrypt own block(s).

Per control step robot ``i`` sends a *fresh* packed encryption of its share
``eta * G_i @ s_i`` of ``eta c_mu`` for every block it touches (its own
duals and the next robot's coupling rows), using pooled obfuscators so the
step only pays one multiplication per ciphertext. Per iteration it
validates and decrypts the result block(s) it owns: half decryption modulo
``p^2`` when the layout keeps blocks below ``p`` (one exponentiation with a
half-size modulus), otherwise CRT with both halves in parallel. Given the
inverses of its blocks' column randomness (``T_j^-1 mod p^2``, from its key
store; never the column ciphertexts), a half-mode robot decrypts by tracking the
results' randomness instead (:mod:`pmpc.crypto.tracked`: ~0.1 ms instead of
~1.3 ms here), which also rejects any result that is not the honest one at
the public point it was sent with. With pair keys (:mod:`pmpc.crypto.sealed`)
that holds for the first result of a step too: each contribution to a block
another robot owns carries the inverse of its randomness mod ``p^2`` sealed
for that owner (:attr:`RobotRounds.sealed_out`; inverted when encrypting,
~10 us, not in a round), the coordinator relays the blobs in round 1, and
:meth:`RobotRounds.receive_sealed` gives each own block's tracker the step's
``T_B^-1``; :meth:`RobotRounds.prepare` carries the trackers to the next
step's starting point between steps. Without pair keys (a key store made
before them) the first result of a step is half-decrypted, unchecked. A
missing, moved or altered blob is refused
like a tampered ciphertext (:class:`pmpc.crypto.sealed.SealError`). Decoding
checks every guard field, so an overflow or a tampered ciphertext raises
:class:`pmpc.wire.packed.SlotOverflowError` instead of steering the robot.

:attr:`RobotRounds.bignum_s` counts the thread CPU of the big-number steps
(encryption, inversion, decryption, tracking): what the robot's CPU
emulation holds to the board's big-number speed and counts at it, apart
from the Python around them (:mod:`onboard.cpu_emulation`).

Projection, stop test and restart share are :func:`pmpc.dualstep.robot_update`
on the decoded ``mu~`` (the engine's solver loop calls it).
"""

from __future__ import annotations

import time
from typing import Mapping, Sequence

import gmpy2
import numpy as np

from pmpc.crypto.paillier_raw import RawPrivateKey, RawPublicKey
from pmpc.crypto.pool import ObfuscatorPool
from pmpc.crypto.sealed import SealError, Sealer
from pmpc.crypto.tracked import BlockTracker, TrackingError
from pmpc.wire.packed import KIND_CONTRIB, KIND_RESULT, PackedCiphertext, PackedError, PackedLayout, key_fingerprint

__all__ = ["RobotRounds", "own_inverses"]


def own_inverses(model) -> dict[tuple[int, int], int] | None:
    """``(block, j) -> T_j^-1 mod p^2`` of the robot's own blocks, from its model slice.

    ``None`` when the store carries none (a full-mode layout): the robot
    then decrypts every result by CRT.
    """
    return dict(model.inverses) if model.inverses else None


class RobotRounds:
    """Robot ``index``'s packed-crypto work, given its private slice ``eta * G_i``.

    ``inverses``: ``(block, j) -> T_j^-1 mod p^2`` for the columns of this
    robot's own blocks (or more; :func:`pmpc.crypto.tracked.column_inverse`);
    with them, half-mode results are decrypted by tracking (see the module
    docstring), without them every result costs a half decryption.

    ``sealer``: this robot's pair keys (:class:`pmpc.crypto.sealed.Sealer`).
    With it (and the inverses) the robot seals its contributions' randomness
    for the other blocks' owners and tracks the first result of every step
    from the blobs it receives (:attr:`sealing`); without it (a key store
    made before pair keys) a follower's first result is half-decrypted.
    """

    def __init__(self, index: int, layout: PackedLayout, key: RawPrivateKey,
                 eta_G: np.ndarray, pool: ObfuscatorPool | None = None,
                 inverses: Mapping[tuple[int, int], int] | None = None,
                 sealer: Sealer | None = None,
                 peers: Mapping[int, tuple[RawPublicKey, ObfuscatorPool]] | None = None) -> None:
        self.index = index
        self.layout = layout
        self.key = key
        self.eta_G = np.asarray(eta_G, dtype=float)
        self.pool = pool if pool is not None else ObfuscatorPool(key)
        #: owner -> (its public key, a pool of obfuscators for it): whom this robot's shares
        #: of other robots' blocks are encrypted to (one key per robot). Absent
        #: owners share this robot's key (a fleet with one key, the in-process engine).
        self.peers: dict[int, tuple[RawPublicKey, ObfuscatorPool]] = dict(peers or {})
        self.own_blocks = layout.blocks_of(index)
        #: The duals this robot owns, in the order :meth:`decrypt` returns them.
        self.own_rows = [r for b in self.own_blocks for r in layout.blocks[b].rows]
        self.contrib_blocks = layout.contribution_blocks(index)
        if layout.mode == "half" and key.half_bits < layout.capacity_bits:
            raise ValueError("key's p is too small for the layout's half-decryption capacity")
        self.trackers: dict[int, BlockTracker] = {}
        if inverses is not None and layout.mode == "half":
            for b in self.own_blocks:
                missing = [j for j in layout.blocks[b].cols if (b, j) not in inverses]
                if missing:
                    raise ValueError(f"robot {index}: no column randomness for block {b}, columns {missing[:3]}")
                self.trackers[b] = BlockTracker(key, {j: inverses[(b, j)] for j in layout.blocks[b].cols},
                                                layout.exponent_bits)
        #: (block, sender) of every sealed blob a round-1 request must carry, in order:
        #: the robot's blocks in order, each block's other contributors in layout order.
        self.sealed_from = [(b, s) for b in self.own_blocks for s in layout.blocks[b].contributors
                            if s != index]
        self.set_sealer(sealer)
        #: The sealed blobs of the last contribution, one per ciphertext (``b""`` for own blocks).
        self.sealed_out: tuple[bytes, ...] = ()
        self._own_t: dict[int, object] = {}  # own block -> inverse of own contributions' randomness
        self._step: object = None
        #: Thread CPU seconds of big-number work so far (see the module docstring).
        self.bignum_s = 0.0

    def set_sealer(self, sealer: Sealer | None) -> None:
        """Use ``sealer``'s pair keys from now on (at start, and after a neighbour was re-keyed)."""
        index, layout = self.index, self.layout
        if sealer is not None and self.trackers:
            missing = [s for _, s in self.sealed_from if not sealer.can_open_from(s)]
            missing += [blk.owner for b, blk in enumerate(layout.blocks)
                        if b in self.contrib_blocks and blk.owner != index and not sealer.can_seal_to(blk.owner)]
            if missing:
                raise ValueError(f"robot {index}: no pair key with robot(s) {sorted(set(missing))}")
        self.sealer = sealer
        #: Every result, the first of a step included, is tracked and checked: the robot
        #: knows all of each step's contribution randomness (own, and sealed from the others).
        self.sealing = bool(self.trackers) and (sealer is not None or not self.sealed_from)
        # Only half-mode owners track (full-mode results are CRT-decrypted): seal for them only.
        self._seal_out = sealer is not None and layout.mode == "half"

    def set_peers(self, peers: Mapping[int, tuple[RawPublicKey, ObfuscatorPool]]) -> None:
        """Encrypt to these owners' keys from the next contribution on (a re-key)."""
        self.peers = dict(peers)

    def _encryption_key(self, owner: int) -> tuple[RawPublicKey, ObfuscatorPool]:
        if owner == self.index or owner not in self.peers:
            return self.key, self.pool
        return self.peers[owner]

    def contributions(self, s: np.ndarray, step: int = 0) -> list[PackedCiphertext]:
        """Fresh packed encryptions of ``eta G_i s_i`` for each block this robot touches."""
        return self.encrypt_share(self.eta_G @ np.asarray(s, dtype=float), step)

    def encrypt_share(self, eta_share: np.ndarray, step: int = 0) -> list[PackedCiphertext]:
        """Fresh packed encryptions of an already computed share of ``eta c_mu`` (length n_mu)
        for ``step``; their sealed randomness is left in :attr:`sealed_out`.

        The network client gets the robot's plaintext share of ``c_mu`` from
        the control loop (set-point overrides included) and scales it by eta.
        """
        share = np.asarray(eta_share, dtype=float)
        if share.shape != (self.layout.n_mu,):
            raise PackedError(f"share must have {self.layout.n_mu} entries, got shape {share.shape}")
        self.new_step(step)
        out, sealed, p2 = [], [], self.key.p2
        for b in self.contrib_blocks:
            blk = self.layout.blocks[b]
            key, pool = self._encryption_key(blk.owner)
            m = self.layout.encode_contribution(b, share[list(blk.rows)])
            c0 = time.thread_time()
            obfuscator = pool.take()
            c = key.encrypt_with(m, obfuscator)
            out.append(PackedCiphertext(KIND_CONTRIB, b, self.index, key_fingerprint(key.n), int(c)))
            # The inverse of this contribution's randomness (g^m has none) is what the block
            # owner's tracker multiplies by; inverted now, before the step's rounds: mod our
            # p^2 for our own blocks, mod the owner's n^2 for its (we do not know its p).
            if blk.owner == self.index:
                if self.sealing:
                    t_inv = gmpy2.invert(obfuscator % p2, p2)
                    self._own_t[b] = self._own_t[b] * t_inv % p2 if b in self._own_t else t_inv
                sealed.append(b"")
            elif self._seal_out and self.sealer.can_seal_to(blk.owner):
                t_inv = gmpy2.invert(obfuscator, key.n2)
                self.bignum_s += time.thread_time() - c0
                sealed.append(self.sealer.seal(int(step), b, blk.owner, int(t_inv)))
                continue
            else:
                sealed.append(b"")
            self.bignum_s += time.thread_time() - c0
        self.sealed_out = tuple(sealed)
        return out

    def receive_sealed(self, step: int, sealed: Sequence[bytes]) -> None:
        """Round 1 of ``step``: the blobs the coordinator relays (one per :attr:`sealed_from`).

        With :attr:`sealing`, opens them and tells each own block's tracker
        the step's ``T_B``; raises :class:`SealError` for a wrong count or a
        blob that does not open, :class:`TrackingError` if this robot did not
        contribute to ``step``. Without, only the count is checked.
        """
        if len(sealed) != len(self.sealed_from):
            raise SealError(f"robot {self.index}: {len(sealed)} sealed blobs, expected {len(self.sealed_from)}")
        if not self.sealing:
            return
        if step != self._step:
            raise TrackingError(f"robot {self.index}: a round of step {step}, but it contributed to {self._step}")
        p2, t_b_inv = self.key.p2, {}
        for b in self.own_blocks:
            t_b_inv[b] = self._own_t.get(b, 1)
        for (b, sender), blob in zip(self.sealed_from, sealed):  # opened mod our n^2; we track mod p^2
            t_b_inv[b] = t_b_inv[b] * (self.sealer.open(int(step), b, sender, blob) % p2) % p2
        for b in self.own_blocks:
            self.trackers[b].expect(t_b_inv[b])

    def prepare(self, y: Sequence[float]) -> None:
        """Between steps (off the critical path): carry the trackers to the point the next
        step is expected to start from, the ``mu`` of the last StepResult (the coordinator
        warm-starts there), so the next first round costs a few multiplications."""
        if not self.sealing:
            return
        try:
            k = self.layout.quantize_y(y)
        except PackedError:  # an out-of-range mu: the first round will say so
            return
        c0 = time.thread_time()
        for tracker in self.trackers.values():
            tracker.prepare(k)
        self.bignum_s += time.thread_time() - c0

    def new_step(self, step: object = None) -> None:
        """Results from now on belong to a new step (its contributions changed): resynchronise."""
        self._step = step
        self._own_t = {}
        for t in self.trackers.values():
            t.reset()

    def decrypt_block(self, b: int, c: int, y_ints: Sequence[int] | None = None,
                      step: object = None) -> np.ndarray:
        """Decrypt and check one result block (``mu~`` of its rows).

        ``y_ints``: the quantized public point the result was computed at
        (all duals); with it, a tracked block is decrypted without an
        exponentiation and checked against it. ``step``: the step the
        result belongs to (a change resynchronises the trackers).
        """
        if step is not None and step != self._step:
            self.new_step(step)
        tracker = self.trackers.get(b)
        if tracker is not None and self.sealing and (y_ints is None or not tracker.synced):
            # Never a blind decryption when every result can be checked: that is what a
            # coordinator would want by leaving out round 1's sealed randomness.
            raise TrackingError(f"robot {self.index}: block {b}'s result came without the public "
                                f"point or before its step's sealed randomness")
        c0 = time.thread_time()
        if tracker is not None and y_ints is not None:
            m = tracker.decrypt(c, y_ints)
        elif self.layout.mode == "half":
            m = self.key.decrypt_half(c)
        else:
            m = self.key.decrypt_crt(c)
        self.bignum_s += time.thread_time() - c0
        return self.layout.decode_result(b, int(m))

    def decrypt(self, results: Mapping[int, PackedCiphertext], y: Sequence[float] | None = None,
                step: object = None) -> np.ndarray:
        """``mu~`` of this robot's group (its blocks in order) from the results received.

        ``y``: the public point (all duals) the results were computed at.
        """
        k = self.layout.quantize_y(y) if y is not None else None
        parts = []
        for b in self.own_blocks:
            ct = results.get(b)
            if ct is None or ct.kind != KIND_RESULT or ct.block != b:
                raise PackedError(f"robot {self.index}: no result for block {b}")
            parts.append(self.decrypt_block(b, ct.value, k, step))
        return np.concatenate(parts) if parts else np.zeros(0)
