"""The fleet owner's packing of a platoon QP: its layout and its encrypted columns.

Shared by ``pmpc provision`` (the real fleet owner) and the in-process
engine of the benches (:mod:`pmpc_app.engine`), so both pack a QP the same
way. Default scales (see ``docs/packed-format.md``): ``eta H_mu`` at
``2**-46``, ``y`` at ``2**-34``, results at ``2**-80``; ``int_bits`` from a
bound ``64 V d_safe`` on ``|mu~|`` (>= 3.5x the reference scenario's peak)
for hard constraints, exact from ``mu_max`` for soft ones.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from typing import Sequence

import numpy as np

from pmpc.crypto.paillier_raw import RawPrivateKey, release_gil_in_this_thread
from pmpc.wire.packed import KIND_COLUMN, PackedCiphertext, PackedLayout, key_fingerprint, plan_layout

__all__ = ["default_int_bits", "plan_qp_layout", "encrypt_columns"]


def default_int_bits(qp) -> int:
    """Bits for ``|mu~|``.

    With soft constraints (``mu_max``) the bound is exact: ``mu <= mu_max``,
    the extrapolated ``|y| <= 2 mu_max`` and ``|mu~| <= |y| + eta |grad|``,
    so ``log2(mu_max) + 3`` bits hold every value. Hard constraints have no
    such bound; ``log2(64 V d_safe)`` is a heuristic (>= 3.5x the thesis's
    transients) and an out-of-range value raises instead of wrapping.
    """
    if qp.params.mu_max is not None:
        return max(4, math.ceil(math.log2(qp.params.mu_max)) + 3)
    bound = 64.0 * qp.params.vehicles * qp.params.d_safe
    return max(4, math.ceil(math.log2(bound)))


def plan_qp_layout(qp, key_bits: int, *, h_frac_bits: int = 46, y_frac_bits: int = 34,
                   int_bits: int | None = None, guard_bits: int = 8, mode: str = "auto") -> PackedLayout:
    """The packed layout for ``qp``'s shape under keys of ``key_bits`` bits.

    One definition shared by the in-process engine and ``pmpc provision``:
    the structural zeros of ``eta H_mu`` and of every ``G_i`` decide which
    columns are sent and who contributes to which block.
    """
    eta_H = qp.eta * np.asarray(qp.H_mu)
    return plan_layout(
        key_bits, [list(g) for g in qp.groups], eta_H != 0,
        [np.any(np.asarray(G) != 0, axis=1) for G in qp.G], h_frac_bits, y_frac_bits,
        default_int_bits(qp) if int_bits is None else int_bits, guard_bits, mode)


def encrypt_columns(qp, keys: RawPrivateKey | Sequence[RawPrivateKey], layout: PackedLayout,
                    workers: int = 2) -> list[bytes]:
    """Fleet owner: every (block, column) of ``eta H_mu`` as packed wire bytes.

    Block ``b`` is encrypted under its owner's key (``keys[owner]``; one key
    for every block when a single key is given). CRT encryption (the fleet
    owner holds the keys); columns structurally zero for a block are not
    encrypted. The bytes are what the coordinator receives.
    """
    eta_H = qp.eta * np.asarray(qp.H_mu)
    jobs = [(b, j) for b, blk in enumerate(layout.blocks) for j in blk.cols]

    def one(job: tuple[int, int]) -> bytes:
        b, j = job
        key = keys if isinstance(keys, RawPrivateKey) else keys[layout.blocks[b].owner]
        m = layout.encode_column(b, eta_H[list(layout.blocks[b].rows), j])
        c = key.encrypt(m)
        return PackedCiphertext(KIND_COLUMN, b, j, key_fingerprint(key.n), int(c)).to_bytes(layout.key_bits)

    with ThreadPoolExecutor(max(1, workers), initializer=release_gil_in_this_thread) as ex:
        return list(ex.map(one, jobs))
