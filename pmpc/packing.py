"""The fleet owner's packing of a platoon QP: its layout and its encrypted columns.

Shared by ``pmpc provision`` (the real fleet owner) and the in-process
engine of the benches (:mod:`pmpc_app.engine`), so both pack a QP the same
way. Default scales (see ``docs/packed-format.md``): ``eta H_mu`` at
``2**-46``, ``y`` at a resolution tied to the stop tolerance ``delta``
(:func:`default_y_frac_bits`: ``2**-34`` for the robot-scale fleets,
``2**-30`` at full scale), results at ``2**-(46 + y_frac_bits)``;
``int_bits`` from a bound ``64 V d_safe`` on ``|mu~|`` (>= 3.5x the
reference scenario's peak) for hard constraints, from ``mu_max`` for soft ones.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from typing import Sequence

import numpy as np

from pmpc.crypto.paillier_raw import RawPrivateKey, release_gil_in_this_thread
from pmpc.wire.packed import KIND_COLUMN, PackedCiphertext, PackedLayout, key_fingerprint, plan_layout

__all__ = ["default_int_bits", "default_y_frac_bits", "plan_qp_layout", "encrypt_columns"]

#: Bits of ``y`` below the stop tolerance: ``y``'s quantum is at most ``2**-Y_BELOW_DELTA`` ``delta``.
Y_BELOW_DELTA = 23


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


def default_y_frac_bits(qp) -> int:
    """Fractional bits of the public point ``y``: its quantum a fixed fraction of ``delta``.

    Why relative: the duals, ``int_bits`` and the stop tolerance ``delta``
    all scale with the problem's length unit (a full-scale fleet's duals are
    20x a robot-scale one's, ``delta`` 0.01 vs 0.0005), so an absolute
    quantum (``2**-34`` for both, as before) spent ~4 bits of every slot at
    full scale on resolution 16x finer, relative to the problem, than the
    robot-scale fleets use. Those bits are what tipped the leader's 10 duals
    out of one half block (10 slots must fit 1023 bits of ``p``: slots of
    at most 102 bits): at full scale from V = 20 with hard constraints, and
    already at V = 4 for a full-scale fleet as ``pmpc provision`` builds it
    (soft, ``int_bits`` from ``mu_max = 32 V d_safe``); the leader then
    tracks two blocks and its round costs ~2x. Tied to ``delta``, a slot's
    width depends on ``mu_max / delta`` (or ``V d_safe / delta``) alone,
    which grows only with ``log2 V``: the leader keeps one block up to
    V = 50 at full scale and V = 64 at robot scale (hard or soft), where a
    fixed robot's round no longer grows with V (``scripts/per_robot_rounds.py``).
    ``2**-Y_BELOW_DELTA delta`` is 34 bits for the
    robot-scale fleets (unchanged) and 30 at full scale; there the encrypted
    closed loop stays within 1.7e-10 of the plaintext one (V = 4, 300 steps,
    FISTA, same iterations; 1.0e-11 at 34 bits) and 2.8e-10 at V = 10
    (2.0e-11), below the 1e-9 it is held to.
    """
    return max(8, math.ceil(math.log2(1.0 / qp.params.delta)) + Y_BELOW_DELTA)


def plan_qp_layout(qp, key_bits: int, *, h_frac_bits: int = 46, y_frac_bits: int | None = None,
                   int_bits: int | None = None, guard_bits: int = 8, mode: str = "auto") -> PackedLayout:
    """The packed layout for ``qp``'s shape under keys of ``key_bits`` bits.

    One definition shared by the in-process engine and ``pmpc provision``:
    the structural zeros of ``eta H_mu`` and of every ``G_i`` decide which
    columns are sent and who contributes to which block. ``y_frac_bits``
    and ``int_bits`` default to :func:`default_y_frac_bits` and
    :func:`default_int_bits`.
    """
    eta_H = qp.eta * np.asarray(qp.H_mu)
    return plan_layout(
        key_bits, [list(g) for g in qp.groups], eta_H != 0,
        [np.any(np.asarray(G) != 0, axis=1) for G in qp.G], h_frac_bits,
        default_y_frac_bits(qp) if y_frac_bits is None else y_frac_bits,
        default_int_bits(qp) if int_bits is None else int_bits, guard_bits, mode)


def encrypt_columns(qp, keys: RawPrivateKey | Sequence[RawPrivateKey], layout: PackedLayout,
                    workers: int = 2, owner: int | None = None) -> list[bytes]:
    """Fleet owner: every (block, column) of ``eta H_mu`` as packed wire bytes.

    Block ``b`` is encrypted under its owner's key (``keys[owner]``; one key
    for every block when a single key is given). CRT encryption (the fleet
    owner holds the keys); columns structurally zero for a block are not
    encrypted. The bytes are what the coordinator receives. ``owner``: only
    that robot's blocks (re-keying one robot), in layout order.
    """
    eta_H = qp.eta * np.asarray(qp.H_mu)
    jobs = [(b, j) for b, blk in enumerate(layout.blocks) for j in blk.cols if owner in (None, blk.owner)]

    def one(job: tuple[int, int]) -> bytes:
        b, j = job
        key = keys if isinstance(keys, RawPrivateKey) else keys[layout.blocks[b].owner]
        m = layout.encode_column(b, eta_H[list(layout.blocks[b].rows), j])
        c = key.encrypt(m)
        return PackedCiphertext(KIND_COLUMN, b, j, key_fingerprint(key.n), int(c)).to_bytes(layout.key_bits)

    with ThreadPoolExecutor(max(1, workers), initializer=release_gil_in_this_thread) as ex:
        return list(ex.map(one, jobs))
