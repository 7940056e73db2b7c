"""Robot side of the encrypted rounds: contribute, then decrypt own block(s).

Per control step robot ``i`` sends a *fresh* packed encryption of its share
``eta * G_i @ s_i`` of ``eta c_mu`` for every block it touches (its own
duals and the next robot's coupling rows), using pooled obfuscators so the
step only pays one multiplication per ciphertext. Per iteration it
validates and decrypts the result block(s) it owns: half decryption modulo
``p^2`` when the layout keeps blocks below ``p`` (one exponentiation with a
half-size modulus), otherwise CRT with both halves in parallel. Decoding
checks every guard field, so an overflow or a tampered ciphertext raises
:class:`pmpc.wire.packed.SlotOverflowError` instead of steering the robot.

Projection, stop test and restart share are :func:`pmpc.dualstep.robot_update`
on the decoded ``mu~`` (the engine's solver loop calls it).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.crypto.pool import ObfuscatorPool
from pmpc.wire.packed import KIND_CONTRIB, KIND_RESULT, PackedCiphertext, PackedError, PackedLayout

__all__ = ["RobotRounds"]


class RobotRounds:
    """Robot ``index``'s packed-crypto work, given its private slice ``eta * G_i``."""

    def __init__(self, index: int, layout: PackedLayout, key: RawPrivateKey,
                 eta_G: np.ndarray, pool: ObfuscatorPool | None = None) -> None:
        self.index = index
        self.layout = layout
        self.key = key
        self.eta_G = np.asarray(eta_G, dtype=float)
        self.pool = pool if pool is not None else ObfuscatorPool(key)
        self.own_blocks = layout.blocks_of(index)
        self.contrib_blocks = [b for b, blk in enumerate(layout.blocks) if index in blk.contributors]
        if layout.mode == "half" and key.half_bits < layout.capacity_bits:
            raise ValueError("key's p is too small for the layout's half-decryption capacity")

    def contributions(self, s: np.ndarray) -> list[PackedCiphertext]:
        """Fresh packed encryptions of ``eta G_i s_i`` for each block this robot touches."""
        return self.encrypt_share(self.eta_G @ np.asarray(s, dtype=float))

    def encrypt_share(self, eta_share: np.ndarray) -> list[PackedCiphertext]:
        """Fresh packed encryptions of an already computed share of ``eta c_mu`` (length n_mu).

        The network client gets the robot's plaintext share of ``c_mu`` from
        the control loop (set-point overrides included) and scales it by eta.
        """
        share = np.asarray(eta_share, dtype=float)
        if share.shape != (self.layout.n_mu,):
            raise PackedError(f"share must have {self.layout.n_mu} entries, got shape {share.shape}")
        out = []
        for b in self.contrib_blocks:
            rows = list(self.layout.blocks[b].rows)
            m = self.layout.encode_contribution(b, share[rows])
            c = self.key.encrypt_with(m, self.pool.take())
            out.append(PackedCiphertext(KIND_CONTRIB, b, self.index, self.layout.fingerprint, int(c)))
        return out

    def decrypt_block(self, b: int, c: int) -> np.ndarray:
        """Decrypt and check one result block (``mu~`` of its rows)."""
        if self.layout.mode == "half":
            m = self.key.decrypt_half(c)
        else:
            m = self.key.decrypt_crt(c)
        return self.layout.decode_result(b, int(m))

    def decrypt(self, results: Mapping[int, PackedCiphertext]) -> np.ndarray:
        """``mu~`` of this robot's group (its blocks in order) from the results received."""
        parts = []
        for b in self.own_blocks:
            ct = results.get(b)
            if ct is None or ct.kind != KIND_RESULT or ct.block != b:
                raise PackedError(f"robot {self.index}: no result for block {b}")
            parts.append(self.decrypt_block(b, ct.value))
        return np.concatenate(parts) if parts else np.zeros(0)
