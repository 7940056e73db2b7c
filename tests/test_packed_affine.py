"""The coordinator's encrypted affine map (coordinator.affine) against exact integers."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.affine import EncryptedAffineMap
from pmpc.crypto.fixed_base import signed_digits
from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.wire.packed import SlotOverflowError, plan_layout, quantize, unpack_slots
from tests.conftest import fuzz_examples
from tests.test_packed_crypto import fixed_key


@settings(max_examples=fuzz_examples(500))
@given(st.integers(-(1 << 60), 1 << 60), st.integers(2, 10))
def test_signed_digits_recompose(k, w):
    digits = signed_digits(k, w)
    assert sum(d << (w * i) for i, d in digits) == k
    assert all(-(1 << (w - 1)) < d <= 1 << (w - 1) and d != 0 for _, d in digits)
    bits = max(1, abs(k).bit_length())
    assert all(i <= (bits + w - 1) // w for i, _ in digits)


def _setup(groups, rng, mask=None, mode="auto"):
    pk, sk = fixed_key(1024)
    key = RawPrivateKey(pk, sk)
    n_mu = sum(len(g) for g in groups)
    M = rng.uniform(-0.3, 0.3, (n_mu, n_mu))
    if mask is not None:
        M = M * mask
    lay = plan_layout(1024, groups, M != 0, [np.ones(n_mu, bool), np.ones(n_mu, bool)],
                      int_bits=10, mode=mode)
    cols = {(b, j): int(key.encrypt(lay.encode_column(b, M[list(blk.rows), j])))
            for b, blk in enumerate(lay.blocks) for j in blk.cols}
    return key, lay, M, cols


def _exact(lay, M, y, shares):
    """The integers the result slots must hold: y<<h + Hq yq + sum of shares."""
    k = np.array(lay.quantize_y(y), dtype=object)
    out = {}
    for b, blk in enumerate(lay.blocks):
        rows = list(blk.rows)
        Hq = np.array([quantize(M[r], lay.h_frac_bits, 1, "h") for r in rows], dtype=object)
        acc = Hq @ k + np.array([int(v) << lay.h_frac_bits for v in k[rows]], dtype=object)
        for share in shares:
            acc = acc + np.array(quantize(share[rows], lay.frac_bits, lay.int_bits, "c"), dtype=object)
        out[b] = [int(v) for v in acc]
    return out


@pytest.mark.parametrize("window, workers", [(2, 1), (4, 2), (6, 2), (8, 1)])
def test_affine_map_exact(window, workers):
    rng = np.random.default_rng(window)
    groups = [list(range(0, 7)), list(range(7, 12))]
    mask = np.ones((12, 12))
    mask[:7, 9:] = mask[7:, :4] = 0  # structural zeros: those columns are not sent
    key, lay, M, cols = _setup(groups, rng, mask)
    assert sum(len(b.cols) for b in lay.blocks) < 12 * len(lay.blocks)
    amap = EncryptedAffineMap(lay, int(key.n), cols, window=window, workers=workers)
    shares = [rng.uniform(-5, 5, 12), rng.uniform(-5, 5, 12)]
    contribs = {b: [int(key.encrypt(lay.encode_contribution(b, s[list(blk.rows)]))) for s in shares]
                for b, blk in enumerate(lay.blocks)}
    amap.begin_step(contribs)
    for y in (rng.uniform(-20, 20, 12), np.zeros(12), np.where(rng.random(12) < 0.5, 0.0, 7.25)):
        results = amap.apply(y)
        expect = _exact(lay, M, y, shares)
        for b, c in enumerate(results):
            m = int(key.decrypt_crt(c))
            got = unpack_slots(m, len(lay.blocks[b].rows), lay.slot_width, lay.value_bits, lay.offset)
            assert got == expect[b]
            np.testing.assert_allclose(lay.decode_result(b, m),
                                       (y + M @ y + sum(shares))[list(lay.blocks[b].rows)], atol=1e-9)
    amap.close()


def test_affine_overflow_is_detected_not_wrapped():
    rng = np.random.default_rng(3)
    key, lay, M, cols = _setup([list(range(4)), list(range(4, 8))], rng)
    amap = EncryptedAffineMap(lay, int(key.n), cols, workers=1)
    big = np.full(8, 2.0 ** lay.int_bits * 0.9)  # shares near the bound: y + ... exceeds it
    contribs = {b: [int(key.encrypt(lay.encode_contribution(b, big[list(blk.rows)])))] * 2
                for b, blk in enumerate(lay.blocks)}
    amap.begin_step(contribs)
    c = amap.apply(np.zeros(8))[0]
    with pytest.raises(SlotOverflowError):
        lay.decode_result(0, int(key.decrypt_crt(c)))


def test_affine_protocol_errors():
    rng = np.random.default_rng(4)
    key, lay, M, cols = _setup([list(range(4)), list(range(4, 8))], rng)
    with pytest.raises(ValueError, match="missing column"):
        EncryptedAffineMap(lay, int(key.n), {}, workers=1)
    with pytest.raises(ValueError, match="window"):
        EncryptedAffineMap(lay, int(key.n), cols, window=1, workers=1)
    amap = EncryptedAffineMap(lay, int(key.n), cols, workers=1)
    with pytest.raises(RuntimeError):
        amap.apply(np.zeros(8))
    with pytest.raises(ValueError, match="contributions"):
        amap.begin_step({0: [1], 1: [1, 1]})


def test_coordinator_imports_no_plaintext_model():
    code = ("import sys, coordinator.affine; "
            "bad = [m for m in sys.modules if m.startswith(('pmpc.control', 'hw_config', 'onboard', "
            "'pmpc_app', 'pmpc.dualstep'))]; print(bad); sys.exit(1 if bad else 0)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
