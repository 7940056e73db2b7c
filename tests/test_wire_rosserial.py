"""rosserial framing: hand-worked frames from the spec, and the parser under abuse.

Expected bytes are worked out by hand from the protocol description
(rosserial_client node_handle.h): ``ff fe len_lo len_hi (255-(lo+hi)%256)
topic_lo topic_hi payload (255-(topic_lo+topic_hi+sum(payload))%256)``.
"""

from __future__ import annotations

import random

import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

from pmpc.wire import rosserial as rs
from tests.conftest import fuzz_examples

# Twist(linear.x=0.5, angular.z=1.0): 48 bytes of float64 LE.
TWIST_PAYLOAD = bytes(6) + b"\xe0\x3f" + bytes(32) + bytes(6) + b"\xf0\x3f"
# len 48 = 0x30, len chk 255-48 = 0xcf; id 101 = 0x65;
# chk 255 - (0x65 + 0xe0 + 0x3f + 0xf0 + 0x3f) % 256 = 255 - 691 % 256 = 0x4c.
TWIST_FRAME = bytes.fromhex("fffe3000cf6500") + TWIST_PAYLOAD + b"\x4c"

# TopicInfo(101, "cmd_vel", "geometry_msgs/Twist", md5, 512) announced on id 1.
TOPICINFO_PAYLOAD = (
    b"\x65\x00"
    + b"\x07\x00\x00\x00cmd_vel"
    + b"\x13\x00\x00\x00geometry_msgs/Twist"
    + b"\x20\x00\x00\x009f195f881246fdfa2798d1d3eebca84a"
    + b"\x00\x02\x00\x00"
)
# len 76 = 0x4c, len chk 255-76 = 0xb3; chk (over id 1 + payload) = 0x7f.
TOPICINFO_FRAME = bytes.fromhex("fffe4c00b30100") + TOPICINFO_PAYLOAD + b"\x7f"


def parse_all(data: bytes, max_payload: int = 4096) -> tuple[list[rs.Frame], rs.FrameParser]:
    p = rs.FrameParser(max_payload)
    p.feed(data)
    return list(p.frames()), p


# ---------------------------------------------------------------- encoding


def test_topic_request_bytes() -> None:
    assert rs.topic_request() == bytes.fromhex("fffe0000ff0000ff")


def test_tx_stop_bytes_match_serialclient() -> None:
    # SerialClient.txStopRequest writes exactly these bytes.
    assert rs.tx_stop() == b"\xff\xfe\x00\x00\xff\x0b\x00\xf4"


def test_time_request_bytes() -> None:
    # 8 zero bytes on id 10: len chk 255-8 = 0xf7, chk 255-10 = 0xf5.
    assert rs.encode_frame(rs.TOPIC_TIME, bytes(8)) == bytes.fromhex("fffe0800f70a00") + bytes(8) + b"\xf5"


def test_twist_frame_bytes() -> None:
    assert rs.encode_frame(101, TWIST_PAYLOAD) == TWIST_FRAME
    assert rs.Frame(101, TWIST_PAYLOAD).encode() == TWIST_FRAME


def test_topicinfo_frame_bytes() -> None:
    assert rs.encode_frame(rs.TOPIC_SUBSCRIBER, TOPICINFO_PAYLOAD) == TOPICINFO_FRAME


def test_high_topic_id_and_length_bytes() -> None:
    # id 0x1234 and a 300-byte (0x012c) payload of 0x01: len chk 255-(0x2c+1) = 0xd2,
    # chk 255 - (0x34 + 0x12 + 300) % 256 = 255 - 114 = 0x8d.
    frame = rs.encode_frame(0x1234, b"\x01" * 300)
    assert frame[:7] == bytes.fromhex("fffe2c01d23412")
    assert frame[-1] == 0x8D


def test_constants() -> None:
    assert (rs.TOPIC_PUBLISHER, rs.TOPIC_SUBSCRIBER, rs.TOPIC_SERVICE_SERVER) == (0, 1, 2)
    assert (rs.TOPIC_SERVICE_CLIENT, rs.TOPIC_PARAMETER_REQUEST, rs.TOPIC_LOG) == (4, 6, 7)
    assert (rs.TOPIC_TIME, rs.TOPIC_TX_STOP) == (10, 11)
    assert rs.HEADER_SIZE == 7


@pytest.mark.parametrize("topic_id", [-1, 65536, 1.0, None])
def test_encode_rejects_bad_topic_id(topic_id: object) -> None:
    with pytest.raises(ValueError):
        rs.encode_frame(topic_id, b"")  # type: ignore[arg-type]


def test_encode_rejects_oversize_payload() -> None:
    with pytest.raises(ValueError):
        rs.encode_frame(100, bytes(65536))


def test_frame_is_frozen_and_validated() -> None:
    f = rs.Frame(5, bytearray(b"ab"))
    assert f.payload == b"ab" and isinstance(f.payload, bytes)
    with pytest.raises(AttributeError):
        f.topic_id = 6  # type: ignore[misc]
    with pytest.raises(ValueError):
        rs.Frame(70000, b"")


# ---------------------------------------------------------------- parsing

STREAM = rs.topic_request() + TWIST_FRAME + TOPICINFO_FRAME + rs.tx_stop()
EXPECTED = [
    rs.Frame(0, b""),
    rs.Frame(101, TWIST_PAYLOAD),
    rs.Frame(1, TOPICINFO_PAYLOAD),
    rs.Frame(11, b""),
]


def test_parse_whole_stream() -> None:
    frames, p = parse_all(STREAM)
    assert frames == EXPECTED
    assert p.stats.frames == 4 and p.stats.garbage_bytes == 0
    assert p.buffered == 0


def test_parse_byte_by_byte() -> None:
    p = rs.FrameParser()
    got = []
    for i in range(len(STREAM)):
        p.feed(STREAM[i : i + 1])
        got.extend(p.frames())
    assert got == EXPECTED


def test_parse_split_at_every_offset() -> None:
    for cut in range(len(STREAM) + 1):
        p = rs.FrameParser()
        p.feed(STREAM[:cut])
        got = list(p.frames())
        p.feed(STREAM[cut:])
        got.extend(p.frames())
        assert got == EXPECTED, cut


def test_next_frame_returns_none_when_incomplete() -> None:
    p = rs.FrameParser()
    p.feed(TWIST_FRAME[:-1])
    assert p.next_frame() is None
    p.feed(TWIST_FRAME[-1:])
    assert p.next_frame() == rs.Frame(101, TWIST_PAYLOAD)
    assert p.next_frame() is None


def test_garbage_before_between_and_after() -> None:
    noise = b"\x00\xff\x13\xfe\xff\xff\x01"
    data = noise + TWIST_FRAME + noise + TOPICINFO_FRAME + noise
    frames, p = parse_all(data)
    assert frames == [rs.Frame(101, TWIST_PAYLOAD), rs.Frame(1, TOPICINFO_PAYLOAD)]
    assert p.stats.frames == 2
    # Everything but the two frames is garbage, except a trailing 0xff kept as a
    # possible sync start... the noise ends in 0x01, so nothing is kept.
    assert p.stats.garbage_bytes == 3 * len(noise)
    assert p.buffered == 0


def test_trailing_ff_is_kept_as_possible_sync() -> None:
    p = rs.FrameParser()
    p.feed(b"\x00\x00\xff")
    assert p.buffered == 1 and p.stats.garbage_bytes == 2
    p.feed(TWIST_FRAME[1:])
    assert list(p.frames()) == [rs.Frame(101, TWIST_PAYLOAD)]


def test_corrupted_checksum_skipped_and_next_found() -> None:
    bad = TWIST_FRAME[:-1] + bytes([TWIST_FRAME[-1] ^ 0x01])
    frames, p = parse_all(bad + TOPICINFO_FRAME)
    assert frames == [rs.Frame(1, TOPICINFO_PAYLOAD)]
    assert p.stats.bad_checksum == 1
    assert p.stats.frames == 1


def test_corrupted_payload_byte_detected() -> None:
    bad = bytearray(TWIST_FRAME)
    bad[20] ^= 0x40
    frames, p = parse_all(bytes(bad) + rs.topic_request())
    assert frames == [rs.Frame(0, b"")]
    assert p.stats.bad_checksum == 1


def test_bad_length_checksum_skipped() -> None:
    bad = bytearray(TWIST_FRAME)
    bad[4] ^= 0xFF
    frames, p = parse_all(bytes(bad) + TOPICINFO_FRAME)
    assert frames == [rs.Frame(1, TOPICINFO_PAYLOAD)]
    assert p.stats.bad_length_checksum == 1


def test_oversize_length_rejected_without_waiting() -> None:
    # A valid header claiming 4097 bytes: rejected at once, not buffered.
    big = rs.encode_frame(100, bytes(4097))
    frames, p = parse_all(big[:7] + TWIST_FRAME, max_payload=4096)
    assert frames == [rs.Frame(101, TWIST_PAYLOAD)]
    assert p.stats.oversize == 1


def test_frame_inside_a_truncated_frame_is_found() -> None:
    # A header promising 48 bytes, then the real frame: after the checksum
    # fails, resync must find the frame that started inside the bogus one.
    frames, p = parse_all(TWIST_FRAME[:7] + b"\x00" * 3 + TWIST_FRAME + bytes(48))
    assert rs.Frame(101, TWIST_PAYLOAD) in frames
    assert p.stats.bad_checksum >= 1


def test_max_payload_boundary() -> None:
    ok = rs.encode_frame(100, bytes(range(16)))
    frames, p = parse_all(ok, max_payload=16)
    assert frames == [rs.Frame(100, bytes(range(16)))]
    frames, p = parse_all(rs.encode_frame(100, bytes(17)), max_payload=16)
    assert frames == [] and p.stats.oversize == 1


def test_memory_bounded_under_a_flood() -> None:
    p = rs.FrameParser(max_payload=64)
    limit = rs.HEADER_SIZE + 64 + 1
    rng = random.Random(1)
    for _ in range(200):
        chunk = bytes(rng.choice((0xFF, 0xFE, 0x00, 0x40)) for _ in range(rng.randint(1, 500)))
        p.feed(chunk)
        assert p.buffered <= limit
        list(p.frames())
    # A header that claims the maximum and never completes stays within bounds.
    p.feed(rs.encode_frame(100, bytes(64))[:-1])
    assert p.buffered <= limit


def test_reset_drops_partial_frame() -> None:
    p = rs.FrameParser()
    p.feed(TWIST_FRAME[:10])
    p.reset()
    assert p.buffered == 0 and p.stats.garbage_bytes == 10
    p.feed(TWIST_FRAME)
    assert list(p.frames()) == [rs.Frame(101, TWIST_PAYLOAD)]


def test_stats_dict_access() -> None:
    _, p = parse_all(STREAM)
    assert p.stats["frames"] == 4
    assert p.stats.as_dict() == {
        "frames": 4, "bad_length_checksum": 0, "bad_checksum": 0, "garbage_bytes": 0, "oversize": 0,
    }
    with pytest.raises(KeyError):
        p.stats["nope"]


def test_bad_max_payload_rejected() -> None:
    with pytest.raises(ValueError):
        rs.FrameParser(-1)


# ---------------------------------------------------------------- fuzz

def _embed(noise: bytes, rng: random.Random) -> tuple[bytes, list[rs.Frame]]:
    """Interleave noise (0xFE removed, so it cannot fake a sync on its own; it
    may still end in 0xFF right before a real sync) with up to 3 valid frames."""
    noise = noise.replace(b"\xfe", b"\xfd")
    cuts = sorted(rng.randint(0, len(noise)) for _ in range(rng.randint(0, 3)))
    parts, want, last = [], [], 0
    for cut in cuts:
        frame = rs.Frame(rng.choice((0, 1, 10, 101, 125, rng.randrange(0x10000))),
                         rng.randbytes(rng.randint(0, 32)))
        parts += [noise[last:cut], frame.encode()]
        want.append(frame)
        last = cut
    parts.append(noise[last:])
    return b"".join(parts), want


# No explain phase: its tracing costs ~30% per example and it only helps on failure.
# Hypothesis drawing a 48-byte blob costs ~1.8 ms, the parser a few microseconds
# per stream: each example also checks RNG_STREAMS streams drawn from its seed,
# so 10k examples run 10k x (1 + RNG_STREAMS) x 5 >= 100k parser inputs (550k),
# in a tenth of the time 100k hypothesis examples took (182 s of the suite).
RNG_STREAMS = 10
_FUZZ = settings(max_examples=fuzz_examples(10_000), database=None,
                 phases=(Phase.explicit, Phase.reuse, Phase.generate, Phase.shrink))


def _check_stream(noise: bytes, rng: random.Random) -> None:
    """Random bytes never raise and stay bounded; frames embedded in noise are all found,
    exactly and in order, wherever the stream is split (four embeddings per noise)."""
    limit = rs.HEADER_SIZE + 32 + 1
    p = rs.FrameParser(max_payload=32)
    p.feed(noise)
    for f in p.frames():
        assert f.encode() in noise
    assert p.buffered <= limit
    for _ in range(4):
        data, want = _embed(noise, rng)
        cut = rng.randint(0, len(data))
        p = rs.FrameParser(max_payload=32)
        p.feed(data[:cut])
        got = list(p.frames())
        p.feed(data[cut:])
        got.extend(p.frames())
        assert got == want
        assert p.buffered <= limit


@pytest.mark.slow
@_FUZZ
@given(noise=st.binary(max_size=48), seed=st.integers(0, 2**32 - 1))
def test_fuzz_parser(noise: bytes, seed: int) -> None:
    """The hypothesis-drawn noise (shrunk on failure) and RNG_STREAMS more from its seed."""
    rng = random.Random(seed)
    _check_stream(noise, rng)
    for _ in range(RNG_STREAMS):
        _check_stream(rng.randbytes(rng.randint(0, 48)), rng)
