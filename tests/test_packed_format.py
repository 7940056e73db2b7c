"""Packed format (pmpc.wire.packed): pure encode/decode properties, layout, bytes."""

from __future__ import annotations

import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pmpc.wire.packed import (HEADER, KIND_COLUMN, KIND_CONTRIB, KIND_RESULT, Block, CiphertextError,
                              EncodeRangeError, FingerprintError, PackedCiphertext, PackedError,
                              PackedLayout, SlotOverflowError, ciphertext_bytes, key_fingerprint,
                              pack_signed, plan_layout, quantize, unpack_slots)
from tests.conftest import fuzz_examples

# A fake 2048-bit "n" is enough for everything that never decrypts.
N_FAKE = (1 << 2047) + 12345 * 2 + 1


def layout(rows: int = 10, blocks: int = 2, mode: str = "half", int_bits: int = 13) -> PackedLayout:
    groups = [list(range(b * rows, (b + 1) * rows)) for b in range(blocks)]
    n_mu = rows * blocks
    return plan_layout(2048, groups, np.ones((n_mu, n_mu), bool),
                       [np.ones(n_mu, bool)] * blocks, int_bits=int_bits, mode=mode)


LAY = layout()
W, VB, OFF = LAY.slot_width, LAY.value_bits, LAY.offset
BOUND = 1 << (LAY.frac_bits + LAY.int_bits)  # |slot| < BOUND is representable

slot_ints = st.integers(min_value=-(BOUND - 1), max_value=BOUND - 1)


def test_default_layout_numbers():
    # 46 + 34 fractional bits, 13 integer bits, sign, 8 guard bits: 102-bit slots,
    # 10 of them fit below p (1023 bits) for a 2048-bit key: half decryption.
    assert (LAY.frac_bits, LAY.value_bits, LAY.slot_width) == (80, 94, 102)
    assert LAY.mode == "half" and LAY.capacity_bits == 1023 and 10 * 102 <= 1023
    assert LAY.offset == 1 << 93
    assert LAY.exponent_bits == 47
    assert "fingerprint" not in LAY.to_dict()  # a layout names no key: keys are per robot


def test_each_block_is_checked_against_its_owners_key():
    n_other = N_FAKE + 2
    moduli = (N_FAKE, n_other)  # robot 0 owns block 0, robot 1 block 1
    data = PackedCiphertext(KIND_RESULT, 1, 42, key_fingerprint(n_other), 5).to_bytes(2048)
    assert PackedCiphertext.from_bytes(data, moduli, LAY).block == 1
    with pytest.raises(FingerprintError):  # block 1 under robot 0's key: refused
        PackedCiphertext.from_bytes(data, (N_FAKE, N_FAKE), LAY)
    wrong_block = PackedCiphertext(KIND_RESULT, 0, 42, key_fingerprint(n_other), 5).to_bytes(2048)
    with pytest.raises(FingerprintError):  # robot 1's key on robot 0's block
        PackedCiphertext.from_bytes(wrong_block, moduli, LAY)


@settings(max_examples=fuzz_examples(300))
@given(st.lists(slot_ints, min_size=1, max_size=10))
def test_round_trip_with_offset(values):
    m = pack_signed([v + OFF for v in values], W)
    assert unpack_slots(m, len(values), W, VB, OFF) == values


@settings(max_examples=fuzz_examples(300))
@given(st.lists(st.tuples(st.integers(1 - BOUND // 4, BOUND // 4 - 1), st.integers(1 - BOUND // 4, BOUND // 4 - 1)),
                min_size=1, max_size=10), st.integers(-3, 3))
def test_sums_and_scalar_products_are_slotwise(pairs, k):
    a = [x for x, _ in pairs]
    b = [y for _, y in pairs]
    n = N_FAKE
    pa, pb = pack_signed(a, W) % n, pack_signed(b, W) % n
    # Homomorphic ops act on plaintexts mod n: (pa + k*pb + offset) mod n.
    m = (pa + k * pb + pack_signed([OFF] * len(a), W)) % n
    assert unpack_slots(m, len(a), W, VB, OFF) == [x + k * y for x, y in zip(a, b)]


@settings(max_examples=fuzz_examples(300))
@given(st.floats(-1.999, 1.999, allow_nan=False), st.floats(-4096, 4096, allow_nan=False))
def test_fixed_point_round_trip_within_scale(h, y):
    (hq,) = quantize([h], LAY.h_frac_bits, 1, "h")
    (yq,) = quantize([y], LAY.y_frac_bits, LAY.int_bits, "y")
    assert abs(hq / 2.0 ** LAY.h_frac_bits - h) <= 2.0 ** -(LAY.h_frac_bits + 1)
    assert abs(yq / 2.0 ** LAY.y_frac_bits - y) <= 2.0 ** -(LAY.y_frac_bits + 1)
    # the product of the integers is exact at the result scale
    m = pack_signed([hq * yq + OFF], W)
    (v,) = unpack_slots(m, 1, W, VB, OFF)
    assert v == hq * yq


def test_decode_result_floats():
    lay = layout(rows=3, blocks=1)
    vals = [1.25, -1000.5, 0.0]
    m = pack_signed([q + lay.offset for q in quantize(vals, lay.frac_bits, lay.int_bits, "x")],
                    lay.slot_width)
    assert list(lay.decode_result(0, m)) == vals


@settings(max_examples=fuzz_examples(300))
@given(st.lists(slot_ints, min_size=2, max_size=10), st.data())
def test_overflowing_slot_detected(values, data):
    k = data.draw(st.integers(0, len(values) - 1))
    excess = data.draw(st.integers(1, 1 << (W - 2)))
    sign = data.draw(st.sampled_from([1, -1]))
    bad = list(values)
    bad[k] = sign * (BOUND + excess - 1) if sign > 0 else -(BOUND + excess)
    m = pack_signed([v + OFF for v in bad], W) % N_FAKE
    with pytest.raises(SlotOverflowError):
        unpack_slots(m, len(bad), W, VB, OFF)


@settings(max_examples=fuzz_examples(300))
@given(st.lists(slot_ints, min_size=1, max_size=10), st.integers(0, 1022))
def test_flipped_plaintext_bit_outside_values_detected(values, bit):
    m = pack_signed([v + OFF for v in values], W)
    flipped = m ^ (1 << bit)
    in_value = bit < W * len(values) and bit % W < VB
    if in_value:  # flips inside a value field decode to a different value (ciphertext
        return    # tampering never does this: see test_random_plaintexts_rejected)
    with pytest.raises(SlotOverflowError):
        unpack_slots(flipped, len(values), W, VB, OFF)


def test_random_plaintexts_rejected():
    # A forged or bit-flipped ciphertext decrypts to a uniformly random residue
    # (mod p in half mode): the guard and top bits reject it (chance 2**-83 here).
    rnd = random.Random(7)
    p_like = (1 << 1023) + 1
    for _ in range(fuzz_examples(2000)):
        with pytest.raises(SlotOverflowError):
            unpack_slots(rnd.randrange(p_like), 10, W, VB, OFF)
    with pytest.raises(SlotOverflowError):
        unpack_slots(-1, 1, W, VB, OFF)


def test_encode_bounds_enforced():
    with pytest.raises(EncodeRangeError):
        LAY.encode_column(0, [2.0] + [0.0] * 9)
    with pytest.raises(EncodeRangeError):
        LAY.quantize_y([9000.0] + [0.0] * 19)
    with pytest.raises(EncodeRangeError):
        LAY.encode_contribution(0, [float("nan")] + [0.0] * 9)
    with pytest.raises(EncodeRangeError):
        LAY.encode_contribution(0, [0.0] * 9)


def test_encode_public_matches_slots():
    y = np.linspace(-5, 5, 20)
    k = LAY.quantize_y(y)
    m = LAY.encode_public(1, k)
    assert unpack_slots(m, 10, W, VB, OFF) == [ki << LAY.h_frac_bits for ki in k[10:]]


def test_plan_layout_modes_and_splitting():
    # 10-duals groups fit below p at 2048 bits; larger slots are split, auto stays in half mode
    assert layout().mode == "half"
    wide = layout(int_bits=40, mode="auto")
    assert wide.mode == "half" and len(wide.blocks) == 4  # split to stay below p
    assert [len(b.rows) for b in wide.blocks] == [5, 5, 5, 5]  # near-equal parts, not 8 + 2
    # a 512-bit key holds 2 slots below p, 5 below n: groups are split into blocks
    groups, cols, contrib = [range(0, 7), range(7, 10)], np.eye(10, dtype=bool), [np.ones(10, bool), np.zeros(10, bool)]
    full = plan_layout(512, groups, cols, contrib, mode="full")
    assert full.mode == "full"
    assert [b.rows for b in full.blocks] == [(0, 1, 2, 3), (4, 5, 6), (7, 8, 9)]
    assert [b.owner for b in full.blocks] == [0, 0, 1]
    assert full.blocks[1].cols == (4, 5, 6) and full.blocks[2].contributors == (0,)
    assert full.blocks_of(0) == [0, 1]
    auto = plan_layout(512, groups, cols, contrib, mode="auto")
    assert auto.mode == "half"
    assert [b.rows for b in auto.blocks] == [(0, 1), (2, 3), (4, 5), (6,), (7, 8), (9,)]
    assert plan_layout(128, groups, cols, contrib, mode="auto").mode == "full"  # no slot below p
    with pytest.raises(PackedError, match="does not fit"):
        plan_layout(64, groups, cols, contrib, mode="auto")


def test_layout_validation():
    with pytest.raises(PackedError):
        PackedLayout(2048, 3, 46, 34, 13, 8, "half", (Block(0, (0, 1), (), ()),))
    with pytest.raises(PackedError):
        PackedLayout(2048, 11, 46, 34, 13, 8, "half", (Block(0, tuple(range(11)), (), ()),))
    with pytest.raises(PackedError):
        PackedLayout(2048, 1, 0, 34, 13, 8, "half", (Block(0, (0,), (), ()),))
    with pytest.raises(PackedError):
        PackedLayout(2048, 1, 46, 34, 13, 8, "quarter", (Block(0, (0,), (), ()),))


def test_layout_dict_round_trip_and_errors():
    assert PackedLayout.from_dict(LAY.to_dict()) == LAY
    bad = LAY.to_dict()
    bad["version"] = 99
    with pytest.raises(PackedError):
        PackedLayout.from_dict(bad)
    del bad["version"]
    with pytest.raises(PackedError):
        PackedLayout.from_dict(bad)


# --- bytes -----------------------------------------------------------------------
def _ct(value: int = 3, kind: int = KIND_RESULT, block: int = 1) -> PackedCiphertext:
    return PackedCiphertext(kind, block, 42, key_fingerprint(N_FAKE), value)


def test_ciphertext_bytes_layout():
    data = _ct(0x1234).to_bytes(2048)
    assert len(data) == HEADER.size + ciphertext_bytes(2048) == 44 + 512
    assert data[:4] == b"PMPK" and data[4] == 1 and data[5] == KIND_RESULT
    assert data[6:8] == b"\x00\x01" and data[8:12] == (42).to_bytes(4, "big")
    assert data[12:44] == key_fingerprint(N_FAKE) and data[-2:] == b"\x12\x34"
    assert PackedCiphertext.from_bytes(data, N_FAKE, LAY) == _ct(0x1234)


@pytest.mark.parametrize("mutate, exc", [
    (lambda d: d[:-1], CiphertextError),
    (lambda d: d + b"\x00", CiphertextError),
    (lambda d: b"XMPK" + d[4:], CiphertextError),
    (lambda d: d[:4] + b"\x02" + d[5:], CiphertextError),
    (lambda d: d[:5] + b"\x09" + d[6:], CiphertextError),
    (lambda d: d[:6] + b"\x00\x07" + d[8:], CiphertextError),
    (lambda d: d[:12] + bytes(32) + d[44:], FingerprintError),
    (lambda d: d[:44] + bytes(512), CiphertextError),           # c = 0
    (lambda d: d[:44] + b"\xff" * 512, CiphertextError),        # c >= n^2
])
def test_ciphertext_parse_rejects(mutate, exc):
    data = _ct(5).to_bytes(2048)
    with pytest.raises(exc):
        PackedCiphertext.from_bytes(mutate(data), N_FAKE, LAY)


def test_ciphertext_parse_rejects_non_unit_and_wrong_kind():
    lay = layout()
    with pytest.raises(CiphertextError):  # gcd(c, n) = n
        PackedCiphertext.from_bytes(_ct(N_FAKE).to_bytes(2048), N_FAKE, lay)
    data = _ct(5, KIND_COLUMN).to_bytes(2048)
    with pytest.raises(CiphertextError):
        PackedCiphertext.from_bytes(data, N_FAKE, lay, kind=KIND_CONTRIB)
    with pytest.raises(FingerprintError):  # parsing under another key
        PackedCiphertext.from_bytes(data, N_FAKE + 2, lay)


@settings(max_examples=fuzz_examples(1000))
@given(st.binary(min_size=0, max_size=600))
def test_parse_never_crashes_on_garbage(blob):
    try:
        PackedCiphertext.from_bytes(blob, N_FAKE, LAY)
    except CiphertextError:
        pass
