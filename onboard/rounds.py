"""Robot side of the encrypted rounds: contribute, then decrypt own block(s).

Per control step robot ``i`` sends a *fresh* packed encryption of its share
``eta * G_i @ s_i`` of ``eta c_mu`` for every block it touches (its own
duals and the next robot's coupling rows), using pooled obfuscators so the
step only pays one multiplication per ciphertext. Per iteration it
validates and decrypts the result block(s) it owns: half decryption modulo
``p^2`` when the layout keeps blocks below ``p`` (one exponentiation with a
half-size modulus), otherwise CRT with both halves in parallel. Given its
blocks' column ciphertexts, the robot does that exponentiation only for the
first result of each step and decrypts the others by tracking their
randomness (:mod:`pmpc.crypto.tracked`: ~0.2 ms instead of ~1.3 ms here),
which also rejects any result that is not the honest one at the public
point it was sent with. Decoding
checks every guard field, so an overflow or a tampered ciphertext raises
:class:`pmpc.wire.packed.SlotOverflowError` instead of steering the robot.

Projection, stop test and restart share are :func:`pmpc.dualstep.robot_update`
on the decoded ``mu~`` (the engine's solver loop calls it).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.crypto.pool import ObfuscatorPool
from pmpc.crypto.tracked import BlockTracker
from pmpc.crypto.validate import receive
from pmpc.errors import UserError
from pmpc.wire.packed import KIND_COLUMN, KIND_CONTRIB, KIND_RESULT, PackedCiphertext, PackedError, PackedLayout

__all__ = ["RobotRounds", "own_columns"]


def own_columns(model, public_key) -> dict[tuple[int, int], int] | None:
    """The column ciphertexts of the robot's own blocks from its model slice, validated.

    ``None`` when the store has none (made before they were added): the
    robot then half-decrypts every result.
    """
    if not model.column_records:
        return None
    out = {}
    try:
        for data in model.column_records:
            ct = receive(data, public_key, model.layout, KIND_COLUMN)
            out[(ct.block, ct.index)] = ct.value
    except PackedError as exc:
        raise UserError(f"robot model slice: a column ciphertext is invalid: {exc}") from None
    return out


class RobotRounds:
    """Robot ``index``'s packed-crypto work, given its private slice ``eta * G_i``.

    ``columns``: ``(block, j) -> ciphertext`` for the columns of this
    robot's own blocks (or more); with them, half-mode results are decrypted
    by tracking (see the module docstring), without them every result costs
    a half decryption.
    """

    def __init__(self, index: int, layout: PackedLayout, key: RawPrivateKey,
                 eta_G: np.ndarray, pool: ObfuscatorPool | None = None,
                 columns: Mapping[tuple[int, int], int] | None = None) -> None:
        self.index = index
        self.layout = layout
        self.key = key
        self.eta_G = np.asarray(eta_G, dtype=float)
        self.pool = pool if pool is not None else ObfuscatorPool(key)
        self.own_blocks = layout.blocks_of(index)
        #: The duals this robot owns, in the order :meth:`decrypt` returns them.
        self.own_rows = [r for b in self.own_blocks for r in layout.blocks[b].rows]
        self.contrib_blocks = [b for b, blk in enumerate(layout.blocks) if index in blk.contributors]
        if layout.mode == "half" and key.half_bits < layout.capacity_bits:
            raise ValueError("key's p is too small for the layout's half-decryption capacity")
        self.trackers: dict[int, BlockTracker] = {}
        if columns is not None and layout.mode == "half":
            for b in self.own_blocks:
                missing = [j for j in layout.blocks[b].cols if (b, j) not in columns]
                if missing:
                    raise ValueError(f"robot {index}: no column ciphertext for block {b}, columns {missing[:3]}")
                self.trackers[b] = BlockTracker(key, {j: columns[(b, j)] for j in layout.blocks[b].cols},
                                                layout.exponent_bits)
        self._step: object = None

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
        self.new_step()
        out = []
        for b in self.contrib_blocks:
            rows = list(self.layout.blocks[b].rows)
            m = self.layout.encode_contribution(b, share[rows])
            c = self.key.encrypt_with(m, self.pool.take())
            out.append(PackedCiphertext(KIND_CONTRIB, b, self.index, self.layout.fingerprint, int(c)))
        return out

    def new_step(self, step: object = None) -> None:
        """Results from now on belong to a new step (its contributions changed): resynchronise."""
        self._step = step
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
        if tracker is not None and y_ints is not None:
            m = tracker.decrypt(c, y_ints)
        elif self.layout.mode == "half":
            m = self.key.decrypt_half(c)
        else:
            m = self.key.decrypt_crt(c)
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
