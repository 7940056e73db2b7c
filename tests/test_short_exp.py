"""Short-exponent randomness (docs/design.md, lever 9, opt-in): real Paillier ciphertexts from the
public modulus alone, decryptable by the key's owner, fresh every time."""

from __future__ import annotations

import gmpy2
import pytest

from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.crypto.pool import ObfuscatorPool
from pmpc.crypto.short_exp import ShortExponentRandomness, full_obfuscator
from tests.test_packed_crypto import fixed_key


@pytest.fixture(scope="module")
def key():
    pk, sk = fixed_key(1024)
    return pk, sk, ShortExponentRandomness(pk.n, window=4)


def test_ciphertexts_decrypt_with_the_private_key(key):
    pk, sk, src = key
    raw = RawPrivateKey(pk, sk)
    for m in (0, 1, 12345, pk.n - 1, 1 << 400):
        c = src.encrypt(m)
        assert sk.raw_decrypt(int(c)) == m % pk.n
        assert raw.decrypt_crt(c) == m % pk.n


def test_an_obfuscator_is_an_encryption_of_zero_and_they_add(key):
    pk, sk, src = key
    assert sk.raw_decrypt(int(src.obfuscator())) == 0
    a, b = src.encrypt(7), src.encrypt(35)
    assert sk.raw_decrypt(int(a * b % src.n2)) == 42
    assert sk.raw_decrypt(int(full_obfuscator(pk.n))) == 0


def test_obfuscators_are_fresh_and_h_s_to_the_drawn_exponent(key, monkeypatch):
    pk, sk, src = key
    values = {int(src.obfuscator()) for _ in range(20)}
    assert len(values) == 20 and all(0 < v < src.n2 and gmpy2.gcd(v, pk.n) == 1 for v in values)
    import pmpc.crypto.short_exp as mod

    monkeypatch.setattr(mod.secrets, "randbits", lambda bits: (1 << bits) - 12345)
    a = (1 << src.exponent_bits) - 12345
    assert src.obfuscator() == gmpy2.powmod(src.h_s, a, src.n2)


def test_keyed_by_the_public_modulus_only_and_djn_exponent_by_default():
    pk, _ = fixed_key(1024)
    src = ShortExponentRandomness(int(pk.n))
    assert src.exponent_bits == 512  # ceil(k / 2), DJN's parameter
    with pytest.raises(ValueError, match="stronger assumption"):
        ShortExponentRandomness(pk.n, exponent_bits=256)
    assert ShortExponentRandomness(pk.n, exponent_bits=256, allow_shorter=True).exponent_bits == 256


def test_an_obfuscator_pool_takes_it_in_place_of_a_key(key):
    pk, sk, src = key
    pool = ObfuscatorPool(src, target=3)
    pool.fill()
    obs = [pool.take() for _ in range(4)]  # the 4th is computed on the spot
    assert pool.misses == 1 and len({int(o) for o in obs}) == 4
    assert all(sk.raw_decrypt(int(o)) == 0 for o in obs)


def test_own_key_short_exponent_by_crt_is_djns_value_and_decrypts():
    from pmpc.crypto.short_exp import OwnShortExponentRandomness

    pk, sk = fixed_key(1024)
    raw = RawPrivateKey(pk, sk)
    src = OwnShortExponentRandomness(raw, window=4)
    assert src.exponent_bits == 512 and src.h_s == gmpy2.powmod(src.h_s, 1, raw.n2)
    for a in (1, 12345, (1 << 512) - 3):
        assert src.obfuscator_for(a) == gmpy2.powmod(src.h_s, a, raw.n2)
    values = {int(src.obfuscator()) for _ in range(10)}
    assert len(values) == 10 and all(sk.raw_decrypt(v) == 0 for v in values)
    assert raw.decrypt_crt(raw.encrypt_with(42, src.obfuscator())) == 42
