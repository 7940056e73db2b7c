"""Sealed contribution randomness: every round, the first of a step included, is tracked and checked.

The reference is the plain half decryption of the same ciphertext: with the
sealed randomness of the other contributors, a block's owner must give
bit-for-bit the same plaintext for the first result of every step without
any exponentiation, and refuse every first result that is not the
coordinator's honest one, and every sealed blob that was altered, moved or
left out (no blind fallback).
"""

from __future__ import annotations

import collections

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pmpc.crypto.tracked as tracked_mod
from coordinator.affine import EncryptedAffineMap
from onboard.rounds import RobotRounds
from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.crypto.sealed import (SEALED_OVERHEAD, SealError, Sealer, new_pair_keys, pair_key_name,
                                parse_pair_key_name, sealed_size, sealing_pairs)
from pmpc.crypto.tracked import TrackingError, column_inverse
from pmpc.wire.messages import ciphertext_width
from pmpc.wire.packed import key_fingerprint
from pmpc.wire.packed import KIND_RESULT, PackedCiphertext, plan_layout
from tests.conftest import fuzz_examples
from tests.test_packed_crypto import fixed_key

GROUPS = [list(range(0, 5)), list(range(5, 9)), list(range(9, 13))]
N_MU = 13
FLEET = "fleet-a"


@pytest.fixture(scope="module")
def rig():
    pk, sk = fixed_key(1024)
    key = RawPrivateKey(pk, sk)
    rng = np.random.default_rng(7)
    M = rng.uniform(-0.3, 0.3, (N_MU, N_MU))
    M[:5, 9:] = M[9:, :5] = 0.0
    # Robot i touches its own rows and the next robot's (as the platoon's followers do).
    contrib = [np.isin(np.arange(N_MU), GROUPS[i] + (GROUPS[i + 1] if i + 1 < 3 else [])) for i in range(3)]
    lay = plan_layout(1024, GROUPS, M != 0, contrib, int_bits=10, mode="half")
    cols = {(b, j): int(key.encrypt(lay.encode_column(b, M[list(blk.rows), j])))
            for b, blk in enumerate(lay.blocks) for j in blk.cols}
    amap = EncryptedAffineMap(lay, int(pk.n), cols, window=4)
    keys = new_pair_keys(lay)
    yield key, lay, cols, amap, keys
    key.close()


def _inverses(key, cols):
    """``(b, j) -> T_j^-1 mod p^2``: what the fleet owner writes into a robot's key store."""
    return {bj: column_inverse(key, c) for bj, c in cols.items()}


def _sealer(key, lay, keys, i, fleet=FLEET):
    return Sealer(fleet, i, keys, ciphertext_width(int(key.n)), key.n2)


def _robots(rig, sealed=True):
    key, lay, cols, _, keys = rig
    eta_G = np.random.default_rng(5).uniform(-0.1, 0.1, (N_MU, 3))
    return [RobotRounds(i, lay, key, eta_G, inverses=_inverses(key, cols), sealer=_sealer(key, lay, keys, i) if sealed else None)
            for i in range(3)]


def _contribute(robots, amap, step, rng):
    """Every robot contributes to ``step``; returns each owner's round-1 blobs (the relay)."""
    by_block, blobs = collections.defaultdict(list), {}
    for r in robots:
        for ct, blob in zip(r.contributions(rng.uniform(-1, 1, 3), step), r.sealed_out):
            by_block[ct.block].append(ct.value)
            blobs[(ct.block, r.index)] = blob
    amap.begin_step(by_block)
    return {r.index: [blobs[key] for key in r.sealed_from] for r in robots}


def test_the_layout_seals_from_each_predecessor_to_its_follower(rig):
    _, lay, _, _, keys = rig
    assert sealing_pairs(lay) == [(0, 1), (1, 2)] == sorted(keys)
    assert all(len(k) == 32 for k in keys.values()) and len(set(keys.values())) == 2
    assert parse_pair_key_name(pair_key_name(1, 2)) == (1, 2)
    for bad in ("1>2", "-1-2", "a-b", "1-", "12345-1"):
        with pytest.raises(ValueError):
            parse_pair_key_name(bad)


@settings(max_examples=fuzz_examples(25), deadline=None)
@given(st.lists(st.tuples(st.lists(st.sampled_from([0.0, 0.0, 1.5, -0.75, 3.25, 17.0, -40.125, 1e-7]),
                                   min_size=N_MU, max_size=N_MU),
                          st.sampled_from(["new step", "new step, prepared", "new step, prepared wrong",
                                           "same step"])),
                min_size=2, max_size=7),
       st.integers(0, 2**32 - 1))
def test_first_results_are_tracked_and_equal_half_decryption(rig, rounds, seed):
    key, lay, _, amap, _ = rig
    rng = np.random.default_rng(seed)
    robots = _robots(rig)
    step, relay, steps = -1, None, 0
    for t, (y, what) in enumerate(rounds):
        k = lay.quantize_y(y)
        if t == 0 or what != "same step":
            if what.endswith("prepared"):
                for r in robots:
                    r.prepare(y)  # the point the step is about to start from
            elif what.endswith("prepared wrong"):
                for r in robots:
                    r.prepare(rng.uniform(-5, 5, N_MU))
            step += 1
            steps += 1
            relay = _contribute(robots, amap, step, rng)
            for r in robots:
                r.receive_sealed(step, relay[r.index])
        for b, c in enumerate(amap.apply(y)):
            assert robots[lay.blocks[b].owner].trackers[b].decrypt(c, k) == key.decrypt_half(c)
    for r in robots:
        for tr in r.trackers.values():
            assert (tr.full, tr.first_tracked, tr.tracked) == (0, steps, len(rounds))


def test_a_prepared_first_round_costs_no_table_multiplication(rig, monkeypatch):
    key, lay, _, amap, _ = rig
    rng = np.random.default_rng(2)
    robots = _robots(rig)
    y0 = rng.uniform(-5, 5, N_MU)
    relay = _contribute(robots, amap, 0, rng)
    for r in robots:
        r.receive_sealed(0, relay[r.index])
        r.decrypt({b: PackedCiphertext(KIND_RESULT, b, 0, key_fingerprint(key.n), int(c))
                   for b, c in enumerate(amap.apply(y0))}, y0)
    mu = rng.uniform(0, 5, N_MU)  # the StepResult's mu: the next step starts there
    for r in robots:
        r.prepare(mu)
    relay = _contribute(robots, amap, 1, rng)
    calls = []
    real = tracked_mod.signed_digits
    monkeypatch.setattr(tracked_mod, "signed_digits", lambda *a: calls.append(a) or real(*a))
    res = amap.apply(mu)
    for r in robots:
        r.receive_sealed(1, relay[r.index])
        for b in r.own_blocks:
            assert r.trackers[b].decrypt(res[b], lay.quantize_y(mu)) == key.decrypt_half(res[b])
    assert calls == []


def _round1(rig, step_results=2):
    """Robots through ``step_results`` steps; returns them, the relay and rng at a fresh step."""
    key, lay, _, amap, _ = rig
    rng = np.random.default_rng(9)
    robots = _robots(rig)
    for step in range(step_results):
        relay = _contribute(robots, amap, step, rng)
        y = rng.uniform(-5, 5, N_MU)
        for r in robots:
            r.receive_sealed(step, relay[r.index])
            r.decrypt({b: PackedCiphertext(KIND_RESULT, b, 0, key_fingerprint(key.n), int(c))
                       for b, c in enumerate(amap.apply(y))}, y)
    return robots, rng


def test_dishonest_first_results_are_refused(rig):
    key, lay, cols, amap, _ = rig
    robots, rng = _round1(rig)
    y = rng.uniform(-5, 5, N_MU)
    k = lay.quantize_y(y)
    stale = amap.apply(y)  # the previous step's result at the very point of this round
    relay = _contribute(robots, amap, 2, rng)
    owner = robots[2]
    owner.receive_sealed(2, relay[2])
    honest = amap.apply(y)
    other_y = np.array(y)
    other_y[lay.blocks[2].cols[0]] += 2.0 ** -lay.y_frac_bits
    forged = {
        "previous step's": stale[2],
        "another block's": honest[1],
        "re-randomised": honest[2] * key.obfuscator() % key.n2,
        "plaintext + 5": honest[2] * key.encrypt(5) % key.n2,
        "bit flip": honest[2] ^ (1 << 100),
        "another point's": amap.apply(other_y)[2],
        "a column": cols[(2, lay.blocks[2].cols[0])],
    }
    tr = owner.trackers[2]
    for what, c in forged.items():
        with pytest.raises(TrackingError):
            tr.decrypt(c, k)
    assert tr.full == 0 and tr.synced  # refused without touching the tracker: the honest one decrypts
    assert tr.decrypt(honest[2], k) == key.decrypt_half(honest[2])


def test_tampered_moved_or_missing_blobs_are_refused(rig):
    key, lay, _, amap, _ = rig
    robots, rng = _round1(rig)
    relay_old = _contribute(robots, amap, 2, rng)
    relay = _contribute(robots, amap, 3, rng)  # the step in progress
    owner = robots[2]
    blob = relay[2][0]
    flipped = bytearray(blob)
    flipped[len(blob) // 2] ^= 1
    bad = {
        "bit flip": [bytes(flipped)],
        "previous step's blob": relay_old[2],
        "another owner's blob": relay[1],  # robot 0 -> 1: a different pair key
        "truncated": [blob[:-1]],
        "empty (stripped)": [b""],
        "none (count)": [],
        "two (count)": [blob, blob],
        "random bytes": [bytes(np.random.default_rng(1).integers(0, 256, len(blob), dtype=np.uint8))],
    }
    for what, blobs in bad.items():
        with pytest.raises(SealError):
            owner.receive_sealed(3, blobs)
    with pytest.raises(TrackingError):  # a round of a step it did not contribute to
        owner.receive_sealed(2, relay_old[2])
    # The round's result without the sealed randomness: refused, never decrypted blindly.
    y = rng.uniform(-5, 5, N_MU)
    res = {b: PackedCiphertext(KIND_RESULT, b, 0, key_fingerprint(key.n), int(c)) for b, c in enumerate(amap.apply(y))}
    with pytest.raises(TrackingError):
        owner.decrypt(res, y, step=3)
    with pytest.raises(TrackingError):
        owner.decrypt(res)  # no public point: cannot be checked, so not decrypted
    owner.receive_sealed(3, relay[2])
    np.testing.assert_array_equal(owner.decrypt(res, y, step=3),
                                  lay.decode_result(2, int(key.decrypt_half(res[2].value))))
    assert owner.trackers[2].full == 0


def test_blobs_bind_fleet_step_block_sender_and_owner(rig):
    key, lay, _, _, keys = rig
    s1 = _sealer(key, lay, keys, 1)
    s2 = _sealer(key, lay, keys, 2)
    value = int(key.obfuscator() % key.p2)
    blob = s1.seal(7, 2, 2, value)
    assert len(blob) == sealed_size(ciphertext_width(int(key.n))) == SEALED_OVERHEAD + 256
    assert s2.open(7, 2, 1, blob) == value
    for step, block, sender in ((8, 2, 1), (7, 1, 1), (7, 2, 0)):
        with pytest.raises(SealError):
            s2.open(step, block, sender, blob)
    with pytest.raises(SealError):
        _sealer(key, lay, keys, 2, fleet="fleet-b").open(7, 2, 1, blob)
    with pytest.raises(SealError):  # robot 0 holds no key of the pair (1, 2)
        _sealer(key, lay, keys, 0).open(7, 2, 1, blob)
    other = {pair: bytes(32) for pair in keys}  # another fleet's (or a guessed) key
    with pytest.raises(SealError):
        Sealer(FLEET, 2, other, ciphertext_width(int(key.n)), key.n2).open(7, 2, 1, blob)
    for bad in (0, 1 << (8 * s1.payload)):  # out of range (a value mod the owner's n^2): never sealed
        with pytest.raises(ValueError):
            s1.seal(7, 2, 2, bad)


def test_blobs_are_fresh_and_look_uniform(rig):
    """Every blob is new (random nonce, fresh randomness per step) and its bytes are
    near-uniform: a chi-square sanity check on the byte histogram of many blobs.

    What it shows: no constant, repeated or structured bytes (a counter nonce,
    an unencrypted value, a zero pad would all fail it). What it does not show:
    that AES-GCM is a PRF (that is the cipher's assumption), nor anything about
    a coordinator that can also see the key.
    """
    key, lay, _, amap, _ = rig
    rng = np.random.default_rng(4)
    robots = _robots(rig)
    blobs = []
    for step in range(150):
        relay = _contribute(robots, amap, step, rng)
        blobs += [b for r in robots for b in relay[r.index]]
    same_value = [robots[1].sealer.seal(0, 2, 2, 12345) for _ in range(50)]  # fixed value and AD
    assert len(set(blobs)) == len(blobs) == 300 and len(set(same_value)) == 50
    counts = np.bincount(np.frombuffer(b"".join(blobs + same_value), dtype=np.uint8), minlength=256)
    expected = counts.sum() / 256
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    # 255 degrees of freedom: mean 255, sd ~22.6; 400 is beyond 6 sd.
    assert chi2 < 400, chi2
    # and no byte position is stuck (a fixed header or pad would show here)
    arr = np.frombuffer(b"".join(blobs), dtype=np.uint8).reshape(len(blobs), -1)
    assert all(len(set(arr[:, i])) > 100 for i in range(arr.shape[1]))


def test_without_pair_keys_a_follower_half_decrypts_its_first_result(rig):
    key, lay, _, amap, _ = rig
    rng = np.random.default_rng(6)
    robots = _robots(rig, sealed=False)
    assert [r.sealing for r in robots] == [True, False, False]  # the leader's block has only its own
    for step in range(3):
        relay = _contribute(robots, amap, step, rng)
        assert all(b == b"" for r in robots for b in r.sealed_out)
        for _ in range(2):
            y = rng.uniform(-5, 5, N_MU)
            res = {b: PackedCiphertext(KIND_RESULT, b, 0, key_fingerprint(key.n), int(c))
                   for b, c in enumerate(amap.apply(y))}
            for r in robots:
                if _ == 0:
                    r.receive_sealed(step, relay[r.index])
                np.testing.assert_array_equal(
                    r.decrypt(res, y, step),
                    np.concatenate([lay.decode_result(b, int(key.decrypt_half(res[b].value)))
                                    for b in r.own_blocks]))
    assert [(t.full, t.tracked) for r in robots for t in r.trackers.values()] == [(0, 6), (3, 3), (3, 3)]


def test_a_robot_missing_a_pair_key_is_a_clear_error(rig):
    key, lay, cols, _, keys = rig
    partial = {pair: k for pair, k in keys.items() if pair != (1, 2)}
    with pytest.raises(ValueError, match=r"no pair key with robot\(s\) \[1\]"):
        RobotRounds(2, lay, key, np.zeros((N_MU, 3)), inverses=_inverses(key, cols), sealer=_sealer(key, lay, partial, 2))
