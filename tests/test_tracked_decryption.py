"""Robot-side decryption by tracking the results' randomness (pmpc.crypto.tracked).

The reference is the plain half decryption of the same ciphertext: the
tracker must give bit-for-bit the same plaintext for every honest result,
and refuse every result that is not the coordinator's honest one at the
public point the robot was told.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.affine import EncryptedAffineMap
from onboard.rounds import RobotRounds
from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.crypto.tracked import BlockTracker, TrackingError, column_inverse, column_randomness
from pmpc.wire.packed import key_fingerprint
from pmpc.wire.packed import KIND_RESULT, PackedCiphertext, SlotOverflowError, plan_layout
from tests.conftest import fuzz_examples
from tests.test_packed_crypto import fixed_key

GROUPS = [list(range(0, 5)), list(range(5, 9)), list(range(9, 13))]
N_MU = 13


@pytest.fixture(scope="module")
def rig():
    pk, sk = fixed_key(1024)
    key = RawPrivateKey(pk, sk)
    rng = np.random.default_rng(7)
    M = rng.uniform(-0.3, 0.3, (N_MU, N_MU))
    M[:5, 9:] = M[9:, :5] = 0.0  # only neighbours couple: structural zeros
    contrib = [np.ones(N_MU, bool)] * 3
    lay = plan_layout(1024, GROUPS, M != 0, contrib, int_bits=10, mode="half")
    cols = {(b, j): int(key.encrypt(lay.encode_column(b, M[list(blk.rows), j])))
            for b, blk in enumerate(lay.blocks) for j in blk.cols}
    amap = EncryptedAffineMap(lay, int(pk.n), cols, window=4)
    yield key, lay, M, cols, amap
    key.close()


def _step(key, lay, amap, rng):
    shares = [rng.uniform(-3, 3, N_MU) for _ in GROUPS]
    amap.begin_step({b: [int(key.encrypt(lay.encode_contribution(b, s[list(blk.rows)]))) for s in shares]
                     for b, blk in enumerate(lay.blocks)})


def _inverses(key, cols):
    """``(b, j) -> T_j^-1 mod p^2``: what the fleet owner writes into a robot's key store."""
    return {bj: column_inverse(key, c) for bj, c in cols.items()}


def _tracker(key, lay, cols, b):
    """A tracker built as a robot builds it: from the inverses alone, no ciphertext."""
    inv = _inverses(key, {(b, j): cols[(b, j)] for j in lay.blocks[b].cols})
    return BlockTracker(key, {j: inv[(b, j)] for j in lay.blocks[b].cols}, lay.exponent_bits, window=4)


def test_a_tracker_from_the_inverses_equals_one_from_the_ciphertexts(rig):
    key, lay, _, cols, amap = rig
    from_inv = _tracker(key, lay, cols, 1)
    from_cts = BlockTracker.from_columns(key, {j: cols[(1, j)] for j in lay.blocks[1].cols}, lay.exponent_bits,
                                         window=4)
    assert from_inv.tables == from_cts.tables
    _step(key, lay, amap, np.random.default_rng(3))
    for y in (np.zeros(N_MU), np.full(N_MU, 1.5), np.linspace(-4, 4, N_MU)):
        c = amap.apply(y)[1]
        assert from_inv.decrypt(c, lay.quantize_y(y)) == from_cts.decrypt(c, lay.quantize_y(y)) \
            == key.decrypt_half(c)


def test_an_inverse_that_is_not_a_unit_below_p2_is_refused(rig):
    key, lay, _, _, _ = rig
    for bad in (0, int(key.p), int(key.p2), int(key.p2) + 1):
        with pytest.raises(ValueError, match="not a unit below p"):
            BlockTracker(key, {0: bad}, lay.exponent_bits, window=4)


def test_column_randomness_strips_the_plaintext(rig):
    key, lay, _, cols, _ = rig
    c = cols[(0, 0)]
    T = column_randomness(key, c)
    # T is in the order-(p-1) subgroup (T^(p-1) = 1 mod p^2) and c = (1 + m n) T mod p^2.
    assert pow(int(T), int(key.p) - 1, int(key.p2)) == 1
    m = key.decrypt_half(c)
    assert (1 + m * key.n) * T % key.p2 == c % key.p2


@settings(max_examples=fuzz_examples(25), deadline=None)
@given(st.lists(st.lists(st.sampled_from([0.0, 0.0, 1.5, -0.75, 3.25, 17.0, -40.125, 1e-7]),
                         min_size=N_MU, max_size=N_MU), min_size=2, max_size=6),
       st.integers(0, 2**32 - 1))
def test_tracked_equals_half_decryption_on_any_sequence(rig, points, seed):
    key, lay, _, cols, amap = rig
    rng = np.random.default_rng(seed)
    trackers = [_tracker(key, lay, cols, b) for b in range(len(lay.blocks))]
    steps = 0
    for t, y in enumerate(points):
        if t == 0 or rng.random() < 0.3:  # a new step: new contributions, trackers resynchronise
            _step(key, lay, amap, rng)
            steps += 1
            for tr in trackers:
                tr.reset()
        k = lay.quantize_y(y)
        for b, c in enumerate(amap.apply(y)):
            assert trackers[b].decrypt(c, k) == key.decrypt_half(c)
    assert all((tr.full, tr.tracked) == (steps, len(points) - steps) for tr in trackers)


def test_only_the_first_result_of_a_step_costs_an_exponentiation(rig):
    key, lay, _, cols, amap = rig
    rng = np.random.default_rng(1)
    tr = _tracker(key, lay, cols, 1)
    for _ in range(2):
        _step(key, lay, amap, rng)
        tr.reset()
        for _ in range(5):
            y = rng.uniform(-5, 5, N_MU)
            assert tr.decrypt(amap.apply(y)[1], lay.quantize_y(y)) == key.decrypt_half(amap.apply(y)[1])
    assert (tr.full, tr.tracked) == (2, 8)


def _synced(rig, b=1):
    key, lay, _, cols, amap = rig
    rng = np.random.default_rng(3)
    _step(key, lay, amap, rng)
    tr = _tracker(key, lay, cols, b)
    y0 = rng.uniform(-5, 5, N_MU)
    tr.decrypt(amap.apply(y0)[b], lay.quantize_y(y0))
    return tr, rng


def test_results_that_are_not_the_honest_one_are_refused(rig):
    key, lay, _, cols, amap = rig
    tr, rng = _synced(rig)
    y = rng.uniform(-5, 5, N_MU)
    k = lay.quantize_y(y)
    honest = amap.apply(y)
    other_y = np.array(y)
    other_y[lay.blocks[1].cols[0]] += 2.0 ** -lay.y_frac_bits  # one unit of one exponent
    forged = {
        "tampered": honest[1] * key.encrypt(5) % key.n2,               # plaintext + 5, as anyone can
        "rerandomised": honest[1] * key.obfuscator() % key.n2,         # same plaintext, new randomness
        "bit flip": honest[1] ^ (1 << 100),
        "another block": honest[0],
        "another point": amap.apply(other_y)[1],
        "a column": cols[(1, lay.blocks[1].cols[0])],
    }
    for what, c in forged.items():
        with pytest.raises(TrackingError):
            tr.decrypt(c, k)
    # a refused result leaves the tracker as it was: the honest one still decrypts
    m = tr.decrypt(honest[1], k)
    assert m == key.decrypt_half(honest[1])
    # The limit (documented): a shift by a public amount with *no* randomness,
    # (1 + d n) = g^d, keeps the randomness and so passes; it tells the sender nothing new.
    assert tr.decrypt(honest[1] * (1 + 5 * key.n) % key.n2, k) == m + 5


def test_a_result_from_the_previous_step_is_refused(rig):
    key, lay, _, cols, amap = rig
    tr, rng = _synced(rig)
    y = rng.uniform(-5, 5, N_MU)
    stale = amap.apply(y)[1]
    _step(key, lay, amap, rng)  # the coordinator moved on; the robot did not reset
    with pytest.raises(TrackingError):
        tr.decrypt(amap.apply(y)[1], lay.quantize_y(y))
    tr.reset()
    fresh = amap.apply(y)[1]
    assert tr.decrypt(fresh, lay.quantize_y(y)) == key.decrypt_half(fresh)
    with pytest.raises(TrackingError):
        tr.decrypt(stale, lay.quantize_y(y))


def test_robot_rounds_track_per_step_and_decode(rig):
    key, lay, M, cols, amap = rig
    rng = np.random.default_rng(11)
    eta_G = rng.uniform(-0.1, 0.1, (N_MU, 3))
    inv = _inverses(key, cols)
    robots = [RobotRounds(i, lay, key, eta_G, inverses=inv) for i in range(3)]
    plain = RobotRounds(1, lay, key, eta_G)  # no inverses: every result half-decrypted
    assert robots[1].trackers and not plain.trackers
    cpu0 = time.thread_time()
    for step in range(3):
        s = [rng.uniform(-1, 1, 3) for _ in robots]
        by_block = {b: [] for b in range(len(lay.blocks))}
        for r, si in zip(robots, s):
            for ct in r.contributions(si):
                by_block[ct.block].append(ct.value)
        amap.begin_step(by_block)
        c_mu = sum(eta_G @ si for si in s)
        for _ in range(3):
            y = rng.uniform(-5, 5, N_MU)
            res = {b: PackedCiphertext(KIND_RESULT, b, 0, key_fingerprint(key.n), int(c))
                   for b, c in enumerate(amap.apply(y))}
            got = [r.decrypt(res, y, step=step) for r in robots]
            for r, g in zip(robots, got):
                np.testing.assert_allclose(g, (y + M @ y + c_mu)[r.own_rows], atol=1e-9)
            np.testing.assert_array_equal(plain.decrypt(res), got[1])
    assert all(t.full == 3 and t.tracked == 6 for r in robots for t in r.trackers.values())
    # each robot counted its own big-number seconds (what the CPU emulation holds to the board's
    # GMP speed): some, and together no more than this thread spent in all
    spent = [r.bignum_s for r in robots + [plain]]
    assert all(b > 0 for b in spent) and sum(spent) <= time.thread_time() - cpu0


def test_a_blind_first_decryption_still_checks_the_guard_bits(rig):
    key, lay, _, cols, amap = rig
    r = RobotRounds(1, lay, key, np.zeros((N_MU, 3)), inverses=_inverses(key, cols))
    garbage = key.encrypt(int(key.p) - 12345)  # a plaintext far outside every slot's range
    with pytest.raises(SlotOverflowError):
        r.decrypt_block(1, garbage, lay.quantize_y(np.zeros(N_MU)), step=0)


def test_missing_columns_are_a_clear_error(rig):
    key, lay, _, cols, _ = rig
    partial = {k: v for k, v in _inverses(key, cols).items() if k != (1, lay.blocks[1].cols[0])}
    with pytest.raises(ValueError, match="no column randomness for block 1"):
        RobotRounds(1, lay, key, np.zeros((N_MU, 3)), inverses=partial)
