"""Raw Paillier layer, obfuscator pool and ciphertext validation on fixed keys."""

from __future__ import annotations

import functools
import math

import gmpy2
import numpy as np
import pytest
from phe import paillier

from pmpc.crypto.fingerprint import fingerprint
from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.crypto.pool import ObfuscatorPool
from pmpc.crypto.validate import receive, validate_ciphertext
from pmpc.wire.packed import (KIND_RESULT, CiphertextError, FingerprintError, PackedCiphertext,
                              SlotOverflowError, key_fingerprint, pack_signed, plan_layout)


@functools.lru_cache(maxsize=None)
def fixed_key(bits: int, index: int = 0):
    """A deterministic key (primes after fixed offsets) so tests need no keygen; ``index``
    picks one of a family of distinct keys (one per robot)."""
    half = bits // 2
    p = int(gmpy2.next_prime((1 << (half - 1)) + 0x1234567 + (index << 40)))
    q = int(gmpy2.next_prime((1 << (half - 1)) + (1 << (half - 3)) + 0x7654321 + (index << 41)))
    pk = paillier.PaillierPublicKey(p * q)
    return pk, paillier.PaillierPrivateKey(pk, p, q)


def fixed_keys(bits: int, count: int) -> list:
    """``count`` distinct deterministic keys of ``bits`` bits: one per robot of a fleet."""
    return [fixed_key(bits, i) for i in range(count)]


# phe's own known-answer key (its tests): n = 126869 = 293 * 433.
TINY_P, TINY_Q = 293, 433


def tiny():
    pk = paillier.PaillierPublicKey(TINY_P * TINY_Q)
    return pk, paillier.PaillierPrivateKey(pk, TINY_P, TINY_Q), RawPrivateKey(pk, paillier.PaillierPrivateKey(pk, TINY_P, TINY_Q))


def test_known_answers_tiny_key():
    pk, sk, raw = tiny()
    n, n2 = 126869, 126869 ** 2
    assert raw.n2 == n2 and raw.p == 293 and raw.q == 433
    # textbook: Enc(m, r) = (1 + n)^m r^n mod n^2, computed independently with pow()
    for m, r in [(0, 1), (1, 2), (100, 17), (126868, 9999)]:
        expected = pow(1 + n, m, n2) * pow(r, n, n2) % n2
        assert raw.obfuscator_for(r) == pow(r, n, n2)
        assert raw.encrypt(m, r) == expected == pk.raw_encrypt(m, r_value=r)
        assert raw.decrypt_crt(expected) == m == sk.raw_decrypt(expected)
        assert raw.decrypt_crt(expected, parallel=False) == m
        assert raw.decrypt_half(expected) == m % 293
    # a hard-coded vector: Enc(42, r=5) under n = 126869
    assert pow(1 + n, 42, n2) == 1 + 42 * n == 5328499  # binomial: (1+n)^m = 1 + mn mod n^2
    assert raw.encrypt(42, 5) == 5328499 * pow(5, n, n2) % n2 == 15026319241
    raw.close()


@pytest.mark.parametrize("bits", [512, 1024])
def test_raw_layer_against_phe(bits):
    pk, sk = fixed_key(bits)
    raw = RawPrivateKey(pk, sk)
    rng = np.random.default_rng(bits)
    lam = (raw.p - 1) * (raw.q - 1)
    for _ in range(5):
        m = int(rng.integers(0, 2**62)) * int(rng.integers(1, 2**62))
        x = raw.obfuscator()
        assert gmpy2.powmod(x, lam, raw.n2) == 1  # an n-th residue, as r^n is
        c = raw.encrypt_with(m, x)
        assert sk.raw_decrypt(int(c)) == m % int(raw.n)
        assert raw.decrypt_crt(c) == m % raw.n
        assert raw.decrypt_half(c) == m % raw.p
        r = int(rng.integers(2, 2**62))
        assert raw.obfuscator_for(r, parallel=True) == pow(r, int(raw.n), int(raw.n2))
    assert raw.half_bits == bits // 2 - 1
    raw.close()


def test_obfuscators_are_fresh():
    pk, sk = fixed_key(512)
    raw = RawPrivateKey(pk, sk)
    values = {int(raw.obfuscator()) for _ in range(20)}
    assert len(values) == 20


def test_pool_refill_and_misses():
    pk, sk = fixed_key(512)
    raw = RawPrivateKey(pk, sk)
    pool = ObfuscatorPool(raw, target=3)
    pool.fill()
    assert len(pool) == 3
    got = [pool.take() for _ in range(5)]
    assert pool.misses == 2 and pool.taken == 5 and len({int(g) for g in got}) == 5
    assert pool.counts() == {"taken": 5, "computed": 3, "misses": 2, "from_reservoir": 0, "reserve": 0,
                             "held": 0}   # misses are not "computed"
    pool.start()
    deadline = 200
    while len(pool) < 3 and deadline:
        import time
        time.sleep(0.01)
        deadline -= 1
    pool.stop()
    assert len(pool) == 3 and pool.counts()["computed"] == 6
    with pytest.raises(ValueError):
        ObfuscatorPool(raw, target=0)


def test_packed_encrypt_decrypt_negative_slots():
    # Signed packed plaintexts wrap mod n; with the offset added they decode exactly.
    pk, sk = fixed_key(1024)
    raw = RawPrivateKey(pk, sk)
    lay = plan_layout(1024, [range(5)], np.ones((5, 5), bool), [np.ones(5, bool)])
    vals = [-3.5, 2.0, -0.001, 1000.0, 0.0]
    c = raw.encrypt(lay.encode_contribution(0, vals))
    c = c * raw.plain(pack_signed([lay.offset] * 5, lay.slot_width)) % raw.n2
    np.testing.assert_allclose(lay.decode_result(0, int(raw.decrypt_crt(c))), vals, rtol=0, atol=2.0**-80)


def test_tampered_ciphertext_detected_on_decode():
    pk, sk = fixed_key(1024)
    raw = RawPrivateKey(pk, sk)
    lay = plan_layout(1024, [range(5)], np.ones((5, 5), bool), [np.ones(5, bool)])
    good = raw.encrypt(pack_signed([lay.offset + 7] * 5, lay.slot_width))
    assert list(lay.decode_result(0, int(raw.decrypt_crt(good)))) == [7 * 2.0**-80] * 5
    for bit in (0, 1, 100, 1000, 2000):
        with pytest.raises(SlotOverflowError):
            lay.decode_result(0, int(raw.decrypt_crt(good ^ (1 << bit))))
    forged = raw.encrypt(12345678901234567890 << 900)  # a valid ciphertext of junk
    with pytest.raises(SlotOverflowError):
        lay.decode_result(0, int(raw.decrypt_crt(forged)))


def test_validation_errors():
    pk, sk = fixed_key(512)
    raw = RawPrivateKey(pk, sk)
    n = int(pk.n)
    validate_ciphertext(int(raw.encrypt(5)), pk)
    for bad in (0, n * n, n * n + 5, -1, int(raw.p) * 7, n):
        with pytest.raises(CiphertextError):
            validate_ciphertext(bad, pk)
    assert fingerprint(pk) == key_fingerprint(n) and len(fingerprint(pk)) == 32
    lay = plan_layout(512, [range(2)], np.ones((2, 2), bool), [np.ones(2, bool)])
    c = PackedCiphertext(KIND_RESULT, 0, 0, key_fingerprint(n), int(raw.encrypt(3)))
    assert receive(c.to_bytes(512), pk, lay).value == c.value
    other_pk, _ = fixed_key(1024)
    with pytest.raises(FingerprintError):
        receive(c.to_bytes(512), other_pk, lay)
    non_unit = PackedCiphertext(KIND_RESULT, 0, 0, key_fingerprint(n), int(raw.q) * 3)
    with pytest.raises(CiphertextError, match="factor"):
        receive(non_unit.to_bytes(512), pk, lay)
    assert issubclass(CiphertextError, ValueError) and math.gcd(n, 2) == 1
