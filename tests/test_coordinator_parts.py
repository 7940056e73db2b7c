"""The coordinator's column parts: worker processes, their pipe codec, windows, reuse of products."""

from __future__ import annotations

import io

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.affine import EncryptedAffineMap, split_columns
from coordinator.column_tables import ColumnPart, choose_window, table_bytes
from coordinator.part_worker import (MAX_FRAME, PartWorkerError, decode_exponents, decode_init, decode_partials,
                                     encode_exponents, encode_frame, encode_init, encode_partials, read_frame,
                                     serve)
from pmpc.crypto.fixed_base import digit_positions
from tests.conftest import fuzz_examples
from tests.test_packed_affine import _exact, _setup
from pmpc.wire.packed import unpack_slots


def _decode(key, lay, results):
    return {b: unpack_slots(int(key.decrypt_crt(c)), len(lay.blocks[b].rows), lay.slot_width, lay.value_bits,
                            lay.offset) for b, c in enumerate(results)}


def _contribs(key, lay, shares):
    return {b: [int(key.encrypt(lay.encode_contribution(b, s[list(blk.rows)]))) for s in shares]
            for b, blk in enumerate(lay.blocks)}


def test_split_deals_every_column_once_and_the_parent_last():
    keys = [(b, j) for b in range(3) for j in range(b, b + 5)]
    parts = split_columns(keys, 2)
    dealt = sorted((b, j) for part in parts for b, cols in part.items() for j in cols)
    assert dealt == sorted(keys)
    assert sum(map(len, parts[0].values())) < sum(map(len, parts[1].values()))  # 5 per block: 2 here, 3 there


def test_worker_processes_give_the_exact_results_and_survive_a_killed_worker():
    rng = np.random.default_rng(21)
    groups = [list(range(0, 6)), list(range(6, 11))]
    key, lay, M, cols = _setup(groups, rng)
    amap = EncryptedAffineMap(lay, int(key.n), cols, window=5, workers=3)
    try:
        assert amap.workers == 2
        shares = [rng.uniform(-5, 5, 11), rng.uniform(-5, 5, 11)]
        amap.begin_step(_contribs(key, lay, shares))
        ys = [rng.uniform(-20, 20, 11), rng.uniform(-20, 20, 11), np.zeros(11)]
        for y in ys[:2]:
            assert _decode(key, lay, amap.apply(y)) == _exact(lay, M, y, shares)
        amap._remote[0].proc.kill()  # a worker dies between iterations
        amap._remote[0].proc.wait()
        for y in ys:
            assert _decode(key, lay, amap.apply(y)) == _exact(lay, M, y, shares)
        assert amap.workers == 1
    finally:
        amap.close()
    assert amap.workers == 0


def test_reusing_the_previous_products_is_exact_and_cheaper_for_small_moves():
    rng = np.random.default_rng(5)
    key, lay, M, cols = _setup([list(range(0, 6)), list(range(6, 11))], rng)
    part = ColumnPart([key.n2] * len(lay.blocks), cols, 6, digit_positions(lay.exponent_bits + 1, 6))
    fresh = ColumnPart([key.n2] * len(lay.blocks), cols, 6, digit_positions(lay.exponent_bits + 1, 6))
    y = rng.uniform(-20, 20, 11)
    part.partials(lay.quantize_y(y))
    first = part.last_multiplications
    y2 = y + rng.uniform(-1e-6, 1e-6, 11)  # a converging solve moves y a little
    k2 = lay.quantize_y(y2)
    got = part.partials(k2)
    assert part.last_multiplications < first / 2
    expect = ColumnPart([key.n2] * len(lay.blocks), cols, 6, digit_positions(lay.exponent_bits + 1, 6)).partials(k2)
    assert got == expect
    # back to zero: starting afresh (nothing) is cheaper than undoing every exponent
    assert part.partials([0] * 11) == fresh.partials([0] * 11) == [1] * len(lay.blocks)
    assert part.last_multiplications == 0


def test_window_fits_the_memory_budget():
    assert choose_window(92, 46, 2048) == 8
    assert choose_window(92, 46, 2048, budget_bytes=30 * 2**20) == 6
    assert choose_window(92, 46, 2048, budget_bytes=1) == 4  # the floor
    w = choose_window(250, 46, 2048)
    assert table_bytes(250, 46, 2048, w) <= 192 * 2**20 < table_bytes(250, 46, 2048, w + 1)


# --- the pipe codec ---------------------------------------------------------------
def test_codec_round_trips():
    cols = {(0, 3): 12345, (1, 0): (1 << 2000) + 7}
    moduli = ((1 << 1023) + 1, (1 << 1023) + 3)  # one per block: each under its owner's key
    init = decode_init(encode_init(6, 9, moduli, cols))
    assert (init.window, init.positions, init.moduli, init.columns) == (6, 9, moduli, cols)
    k = [0, -1, 1 << 47, -(1 << 62), 5]
    assert decode_exponents(encode_exponents(k)) == k
    assert decode_partials(encode_partials([1, 2 ** 2000], 256), 256, 2) == [1, 2 ** 2000]
    stream = io.BytesIO(encode_frame(b"abc") + encode_frame(b""))
    assert read_frame(stream) == b"abc" and read_frame(stream) == b""


@pytest.mark.parametrize("payload", [b"", b"X", b"I\x06", b"I" + bytes(8), b"K\x00\x02" + bytes(8),
                                     b"P\x00\x01" + bytes(3)])
def test_codec_rejects_malformed_frames(payload):
    with pytest.raises(PartWorkerError):
        if payload[:1] == b"K":
            decode_exponents(payload)
        elif payload[:1] == b"P":
            decode_partials(payload, 256, 1)
        else:
            decode_init(payload)


def test_codec_limits():
    with pytest.raises(PartWorkerError, match="64 bits"):
        encode_exponents([1 << 63])
    with pytest.raises(PartWorkerError, match="exceeds"):
        read_frame(io.BytesIO((MAX_FRAME + 1).to_bytes(4, "big")))
    with pytest.raises(PartWorkerError, match="closed"):
        read_frame(io.BytesIO(b"\x00\x00\x00\x09abc"))
    with pytest.raises(PartWorkerError, match="worker failed: boom"):
        decode_partials(b"Eboom", 256, 1)


@settings(max_examples=fuzz_examples(300), deadline=None)
@given(st.binary(max_size=300))
def test_codec_never_raises_anything_else(data):
    for fn in (decode_init, decode_exponents, lambda d: decode_partials(d, 8, 2),
               lambda d: read_frame(io.BytesIO(d))):
        try:
            fn(data)
        except PartWorkerError:
            pass


def test_serve_answers_errors_instead_of_dying():
    """In-process run of the worker loop: a bad exponent frame gets an ``E`` answer, then it goes on."""
    rng = np.random.default_rng(2)
    key, lay, M, cols = _setup([list(range(0, 4)), list(range(4, 8))], rng)
    frames = [encode_init(4, digit_positions(lay.exponent_bits + 1, 4), [int(key.n)] * 2, cols),
              b"K\x00\x01" + bytes(3), encode_exponents([3] * 8), b"Q"]
    out = io.BytesIO()
    assert serve(io.BytesIO(b"".join(map(encode_frame, frames))), out) == 0
    out.seek(0)
    assert read_frame(out) == b"R"
    assert read_frame(out)[:1] == b"E"
    got = decode_partials(read_frame(out), 2 * ((int(key.n).bit_length() + 7) // 8), 2)
    ref = ColumnPart([key.n2] * 2, cols, 4, digit_positions(lay.exponent_bits + 1, 4)).partials([3] * 8)
    assert got == [int(v) for v in ref]
