"""Corpus-seeded fuzzing of the two parsers that face the outside, and their memory bounds.

Adds to the generative fuzzers in ``test_wire_rosserial.py`` (100k hypothesis
cases) and ``test_wire_messages.py`` (20k): mutations of *real* frames from
the seed corpora in ``tests/corpus/`` (regenerate with
``python tests/corpus/make_corpus.py``), so the fuzzer lives near valid
input where the parsers branch most. Per parser: 100k seeded random
mutation cases (cheap, ``random.Random``) plus 10k hypothesis cases over
the same corpus (hypothesis's shrinking is what they add; the volume is the
mutation run's); ``PMPC_FUZZ_SCALE`` scales both.

Properties: the rosserial parser never raises, stays within its buffer
bound, and every frame it yields is a valid frame present in the input;
the message stream readers (coordinator and robot sides) raise nothing
but ``ProtocolError``. Memory: oversized length fields (rosserial's
uint16 and the coordinator framing's uint32, msgpack's array/bin/str
lengths) cost no allocation proportional to the claimed length
(``tracemalloc`` peaks).
"""

from __future__ import annotations

import random
import struct
import tracemalloc
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pmpc.wire import rosserial as rs
from pmpc.wire.messages import (CONNECTION_CLOSED, NEED_DATA, CoordinatorSide, ProtocolError,
                                RemoteProtocolError, RobotSide, decode_message)
from tests.conftest import fuzz_examples

CORPUS = Path(__file__).parent / "corpus"
ROS_SEEDS = [p.read_bytes() for p in sorted((CORPUS / "rosserial").glob("*.bin"))]
MSG_SEEDS = [p.read_bytes() for p in sorted((CORPUS / "messages").glob("*.bin"))]
MAX_PAYLOAD = 4096
ROS_LIMIT = rs.HEADER_SIZE + MAX_PAYLOAD + 1
COUNTS: dict[str, int] = {}


def _mutate(data: bytes, rng: random.Random, seeds: list[bytes], length_fmt: str) -> bytes:
    """1-5 mutations: bit flips, byte sets, inserts, deletes, duplication, splices, lying lengths."""
    buf = bytearray(data)
    for _ in range(rng.randint(1, 5)):
        pos = rng.randrange(len(buf) + 1)
        op = rng.randrange(9)
        if op == 0 and buf:
            buf[min(pos, len(buf) - 1)] ^= 1 << rng.randrange(8)
        elif op == 1 and buf:
            buf[min(pos, len(buf) - 1)] = rng.choice((0, 0xFF, 0xFE, 0x7F, 0x80, rng.randrange(256)))
        elif op == 2:
            buf[pos:pos] = rng.randbytes(rng.randint(1, 16))
        elif op == 3:
            del buf[pos:pos + rng.randint(1, 32)]
        elif op == 4:
            buf[pos:pos] = buf[pos:pos + rng.randint(1, 64)]
        elif op == 5:
            other = rng.choice(seeds)
            cut = rng.randrange(len(other) + 1)
            buf[pos:] = other[cut:]
        elif op == 6:
            del buf[pos:]
        elif op == 7:
            lie = rng.choice((0, 1, 0x7F, 0xFFFF, 2**16, 2**20, 2**20 + 1, 2**31, 2**32 - 1))
            buf[pos:pos] = struct.pack(length_fmt, lie % (1 << (8 * struct.calcsize(length_fmt))))
        else:
            buf[pos:pos] = rng.choice(seeds)
    return bytes(buf)


# --------------------------------------------------------------------------- rosserial

def _check_ros(data: bytes, split: int) -> None:
    p = rs.FrameParser(max_payload=MAX_PAYLOAD)
    got = []
    for part in (data[:split], data[split:]):
        p.feed(part)
        got += list(p.frames())
        assert p.buffered <= ROS_LIMIT
    for f in got:
        assert f.encode() in data  # only real, checksummed frames come out


def test_ros_corpus_seeds_parse_exactly() -> None:
    """Control: unmutated seeds are valid streams (so mutations start from real frames)."""
    assert len(ROS_SEEDS) >= 15
    for seed in ROS_SEEDS:
        p = rs.FrameParser(max_payload=MAX_PAYLOAD)
        p.feed(seed)
        frames = list(p.frames())
        assert frames and b"".join(f.encode() for f in frames) == seed
        assert p.stats.garbage_bytes == 0


@pytest.mark.slow
def test_ros_corpus_random_mutations() -> None:
    n = fuzz_examples(100_000)
    rng = random.Random(20260101)
    for _ in range(n):
        data = _mutate(rng.choice(ROS_SEEDS), rng, ROS_SEEDS, "<H")
        _check_ros(data, rng.randint(0, len(data)))
    COUNTS["rosserial corpus"] = n


@pytest.mark.slow
@settings(max_examples=fuzz_examples(10_000), database=None)
@given(seed=st.sampled_from(ROS_SEEDS), rnd=st.randoms(use_true_random=False), split=st.integers(0, 10**6))
def test_ros_corpus_hypothesis(seed: bytes, rnd: random.Random, split: int) -> None:
    data = _mutate(seed, rnd, ROS_SEEDS, "<H")
    _check_ros(data, split % (len(data) + 1))


def test_ros_oversized_lengths_cost_no_memory() -> None:
    """Headers claiming 0xFFFF bytes, over and over, plus 2 MB: the parser's peak stays small."""
    p = rs.FrameParser(max_payload=MAX_PAYLOAD)
    liar = b"\xff\xfe\xff\xff" + bytes([(255 - (0xFF + 0xFF) % 256)]) + b"\x65\x00"
    tracemalloc.start()
    try:
        for i in range(2000):
            p.feed(liar + bytes(1000) if i % 2 else bytes(1000))
            list(p.frames())
            assert p.buffered <= ROS_LIMIT
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 64 * 1024, peak
    assert p.stats.oversize >= 1000


# --------------------------------------------------------------------------- coordinator messages

def _read_stream(data: bytes, side, chunk: int) -> None:
    for i in range(0, len(data), chunk):
        side.receive_data(data[i:i + chunk])
        while (ev := side.next_event()) is not NEED_DATA:
            if ev is CONNECTION_CLOSED:
                return
    side.receive_data(b"")
    while side.next_event() not in (NEED_DATA, CONNECTION_CLOSED):
        pass


def _robot_expecting_welcome() -> RobotSide:
    from pmpc.wire.messages import Join

    robot = RobotSide()
    robot.send(Join(fleet_id="platoon2-robot", robot="r2", key_fingerprint=bytes(32)))
    return robot


def _check_msgs(data: bytes, chunk: int, to_coordinator: bool) -> None:
    side = CoordinatorSide() if to_coordinator else _robot_expecting_welcome()
    try:
        _read_stream(data, side, chunk)
    except ProtocolError:
        pass
    if len(data) > 4:  # the body decoder alone, too (what a middlebox or log tool would call)
        try:
            decode_message(data[4:])
        except RemoteProtocolError:
            pass


def test_message_corpus_seeds_are_valid() -> None:
    """Control: every seed is a run of valid frames holding valid messages (recorded from real
    state machines), so mutations start from input the decoder accepts."""
    from pmpc.wire.framing import FrameDecoder

    assert len(MSG_SEEDS) >= 30
    total = 0
    for seed in MSG_SEEDS:
        dec = FrameDecoder()
        dec.feed(seed)
        dec.feed(b"")
        while (body := dec.next_body()) is not None:
            decode_message(body)
            total += 1
    assert total >= 60


@pytest.mark.slow
def test_message_corpus_random_mutations() -> None:
    n = fuzz_examples(100_000)
    rng = random.Random(20260102)
    for _ in range(n):
        data = _mutate(rng.choice(MSG_SEEDS), rng, MSG_SEEDS, ">I")
        _check_msgs(data, rng.choice((1, 5, 64, 1 << 20)), rng.random() < 0.5)
    COUNTS["messages corpus"] = n


@pytest.mark.slow
@settings(max_examples=fuzz_examples(10_000), database=None)
@given(seed=st.sampled_from(MSG_SEEDS), rnd=st.randoms(use_true_random=False),
       chunk=st.sampled_from([1, 3, 64, 1 << 20]), to_coordinator=st.booleans())
def test_message_corpus_hypothesis(seed: bytes, rnd: random.Random, chunk: int, to_coordinator: bool) -> None:
    _check_msgs(_mutate(seed, rnd, MSG_SEEDS, ">I"), chunk, to_coordinator)


@pytest.mark.parametrize("body", [
    b"\xdd\xff\xff\xff\xff",                       # array32 of 4 G elements, nothing follows
    b"\x93\x01\x01\xdc\xff\xff",                   # [1, 1, array16 of 65535 ...]
    b"\x96\x01\x03\xae" + b"platoon2-robot" + b"\x00\x00\xc6\xff\xff\xff\xff",  # bin32 of 4 GiB
    b"\x94\x01\x01\xdb\xff\xff\xff\xff",           # str32 of 4 GiB
    b"\x91" * 100_000,                             # nesting 100k deep
])
def test_msgpack_lying_lengths_cost_no_memory(body: bytes) -> None:
    tracemalloc.start()
    try:
        with pytest.raises(RemoteProtocolError):
            decode_message(body)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 4 * len(body) + 256 * 1024, peak


def test_frame_decoder_oversized_length_costs_no_memory() -> None:
    side = CoordinatorSide()
    tracemalloc.start()
    try:
        side.receive_data(struct.pack(">I", 2**20 + 1))
        for _ in range(2000):
            side.receive_data(bytes(1000))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 64 * 1024
    with pytest.raises(RemoteProtocolError) as info:
        side.next_event()
    assert info.value.error_code == "oversized"


def test_report_case_counts() -> None:
    """Runs last in this file: the corpus case counts (printed with ``-s``)."""
    print(f"fuzz cases: {COUNTS}")
