"""Coordinator protocol: codec round trips, framing, ordering rules, fuzzing."""

from __future__ import annotations

import math
import struct
import tracemalloc

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pmpc.wire.framing import MAX_FRAME, FrameDecoder, encode_frame
from pmpc.wire.messages import (
    CONNECTION_CLOSED, NEED_DATA, PROTOCOL_VERSION, TRANSITIONS, Bye, Contribution,
    CoordinatorSide, Error, Join, KeyUpdate, Late, LocalProtocolError, MAX_KEY_STATEMENT, Message, ProtocolError,
    RemoteProtocolError, RobotSide, RoundAnswer, RoundRequest, State, StepResult, Welcome,
    SEALED_OVERHEAD, ciphertext_width, decode_message, encode_message, error_frame, sealed_blob_size,
)
from tests.conftest import fuzz_examples

FLEET = "platoon4"
V = PROTOCOL_VERSION
FP = bytes(range(32))
WIDTH = 64  # a toy n**2 of 512 bits keeps frames small; the codec does not care
SLOTS = (10, 9, 9, 9)


def welcome(index: int = 1, next_step: int = 0) -> Welcome:
    return Welcome(fleet_id=FLEET, robot_index=index, slot_counts=SLOTS, ciphertext_width=WIDTH,
                   ciphertexts_per_contribution=1, step_period_ms=100, step_budget_ms=80,
                   max_iter_per_step=6, next_step=next_step, keys=(b"statement",))


def contribution(step: int) -> Contribution:
    return Contribution(fleet_id=FLEET, step=step, width=WIDTH, ciphertexts=(step * 7 + 3,))


def request(step: int, rnd: int) -> RoundRequest:
    return RoundRequest(fleet_id=FLEET, step=step, round=rnd, width=WIDTH, ciphertexts=(2**500 + rnd,),
                        y=(0.5,) * SLOTS[1], deadline_ms=60)


def answer(step: int, rnd: int, converged: bool = False) -> RoundAnswer:
    return RoundAnswer(fleet_id=FLEET, step=step, round=rnd, mu_plus=(0.25,) * SLOTS[1], s=-1e-3,
                       converged=converged)


def result(step: int, status: str = "ok", rounds: int = 2) -> StepResult:
    return StepResult(fleet_id=FLEET, step=step, mu=(0.125,) * sum(SLOTS), rounds=rounds, status=status,
                      modes=("pmpc", "fallback", "brake", "absent"))


class Pair:
    """A robot and a coordinator side linked in memory (h11's ConnectionPair)."""

    def __init__(self) -> None:
        self.robot, self.coord = RobotSide(), CoordinatorSide()

    def r2c(self, msg: Message) -> object:
        self.coord.receive_data(self.robot.send(msg))
        return self.coord.next_event()

    def c2r(self, msg: Message) -> object:
        self.robot.receive_data(self.coord.send(msg))
        return self.robot.next_event()

    def joined(self) -> "Pair":
        assert self.r2c(Join(fleet_id=FLEET, robot="r1", key_fingerprint=FP)) == Join(
            fleet_id=FLEET, robot="r1", key_fingerprint=FP)
        assert self.c2r(welcome()) == welcome()
        return self


# --------------------------------------------------------------------------- strategies

idents = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}", fullmatch=True)
texts = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=256)
finite = st.floats(allow_nan=False, allow_infinity=False)
steps = st.integers(0, 2**63 - 1)
rounds = st.integers(1, 65535)
floats_list = st.lists(finite, max_size=40).map(tuple)


@st.composite
def cts(draw: st.DrawFn) -> tuple[int, tuple[int, ...]]:
    width = draw(st.integers(1, 600))
    values = draw(st.lists(st.integers(0, 2 ** (8 * width) - 1), min_size=1, max_size=5))
    return width, tuple(values)


@st.composite
def welcomes(draw: st.DrawFn) -> Welcome:
    counts = tuple(draw(st.lists(st.integers(0, 50), min_size=1, max_size=20)))
    return Welcome(fleet_id=draw(idents), robot_index=draw(st.integers(0, len(counts) - 1)),
                   slot_counts=counts, ciphertext_width=draw(st.integers(1, 2048)),
                   ciphertexts_per_contribution=draw(st.integers(1, 256)),
                   step_period_ms=draw(st.integers(1, 3_600_000)), step_budget_ms=draw(st.integers(0, 10**6)),
                   max_iter_per_step=draw(st.integers(0, 65535)), next_step=draw(steps),
                   keys=tuple(draw(st.lists(st.binary(min_size=1, max_size=64), min_size=1, max_size=4))),
                   key_epoch=draw(st.integers(0, 2**31 - 1)))


@st.composite
def with_cts(draw: st.DrawFn, cls: type) -> Message:
    width, values = draw(cts())
    blob = st.sampled_from([b"", bytes(sealed_blob_size(width))]) | st.binary(
        min_size=sealed_blob_size(width), max_size=sealed_blob_size(width))
    if cls is RoundRequest:
        rnd = draw(rounds)
        extra = dict(round=rnd, y=draw(floats_list), deadline_ms=draw(st.integers(0, 3_600_000)),
                     sealed=tuple(draw(st.lists(blob, max_size=4))) if rnd == 1 else ())
    else:
        extra = dict(sealed=tuple(draw(blob) for _ in values))
    return cls(fleet_id=draw(idents), step=draw(steps), width=width, ciphertexts=values, **extra)


messages = st.one_of(
    st.builds(Join, fleet_id=idents, robot=idents, key_fingerprint=st.binary(min_size=32, max_size=32),
              protocol_version=st.integers(0, 65535)),
    welcomes(),
    with_cts(Contribution),
    with_cts(RoundRequest),
    st.builds(RoundAnswer, fleet_id=idents, step=steps, round=rounds, mu_plus=floats_list, s=finite,
              converged=st.booleans()),
    st.builds(StepResult, fleet_id=idents, step=steps, mu=floats_list, rounds=st.integers(0, 65535),
              status=st.sampled_from(["ok", "cut", "late", "degraded"]), reason=texts),
    st.builds(Error, code=st.from_regex(r"[a-z][a-z0-9_]{0,31}", fullmatch=True), message=texts),
    st.builds(Bye, reason=texts),
    st.builds(KeyUpdate, fleet_id=idents, keys=st.lists(st.binary(min_size=1, max_size=64), min_size=1,
                                                        max_size=4).map(tuple),
              key_epoch=st.integers(0, 2**31 - 1)),
)


# --------------------------------------------------------------------------- codec

@settings(max_examples=fuzz_examples(2000))
@given(messages)
def test_every_message_round_trips(msg: Message) -> None:
    body = encode_message(msg)
    assert decode_message(body) == msg
    decoder = FrameDecoder()
    decoder.feed(encode_frame(body))
    assert decoder.next_body() == body and decoder.next_body() is None


def test_body_layout_matches_spec() -> None:
    """docs/protocol.md: body = msgpack [version, type, fields in order]; ciphertexts fixed width."""
    blob = bytes(range(32))  # width 4: 28 + 4 bytes
    msg = Contribution(fleet_id="f", step=5, width=4, ciphertexts=(1, 0x01020304), mode="brake",
                       sealed=(b"", blob))
    frame = encode_frame(encode_message(msg))
    body = msgpack.packb([5, 3, "f", 5, 4, [b"\x00\x00\x00\x01", b"\x01\x02\x03\x04"], "brake", [b"", blob], 0],
                         use_bin_type=True)
    assert frame == struct.pack(">I", len(body)) + body
    # No sealed blobs given: one empty entry per ciphertext on the wire.
    assert encode_message(Contribution(fleet_id="f", step=5, width=4, ciphertexts=(1,))) == msgpack.packb(
        [5, 3, "f", 5, 4, [b"\x00\x00\x00\x01"], "pmpc", [b""], 0], use_bin_type=True)
    req = RoundRequest(fleet_id="f", step=5, round=1, width=4, ciphertexts=(1,), y=(0.5,), deadline_ms=9,
                       sealed=(blob,))
    assert encode_message(req) == msgpack.packb([5, 4, "f", 5, 1, 4, [b"\x00\x00\x00\x01"], [0.5], 9, [blob]],
                                                use_bin_type=True)
    res = StepResult(fleet_id="f", step=5, mu=(0.5,), rounds=1, status="ok", reason="", modes=("pmpc", "absent"))
    body = msgpack.packb([5, 6, "f", 5, [0.5], 1, "ok", "", ["pmpc", "absent"]], use_bin_type=True)
    assert encode_message(res) == body


def test_sealed_blob_size_is_the_spec_and_the_crypto_layer_s() -> None:
    from pmpc.crypto.sealed import NONCE_BYTES, TAG_BYTES, payload_size, sealed_size

    assert SEALED_OVERHEAD == NONCE_BYTES + TAG_BYTES == 28
    assert sealed_blob_size(512) == 540 == sealed_size(512) == 28 + payload_size(512)
    assert sealed_blob_size(256) == 284 and sealed_blob_size(3) == 31
    for bits in (512, 1023, 1024, 2047, 2048, 3072, 4096):  # the payload holds any value below n^2
        n = (1 << bits) - 1
        assert 8 * payload_size(ciphertext_width(n)) >= 2 * bits


@pytest.mark.parametrize("sealed, why", [
    ((b"",), "one entry per ciphertext"),                        # 1 blob for 2 ciphertexts
    ((b"", b"", b""), "one entry per ciphertext"),
    ((b"", bytes(31)), "exactly 32 bytes"),                      # one byte short
    ((b"", bytes(33)), "exactly 32 bytes"),
    ((b"", "x" * 32), "exactly 32 bytes"),                       # str, not bytes
    ((b"", bytearray(32)), "exactly 32 bytes"),
    (b"", "list"),
    ((b"",) * 257, "at most 256"),
])
def test_contribution_blobs_are_validated(sealed, why) -> None:
    with pytest.raises(LocalProtocolError, match="sealed") as info:
        Contribution(fleet_id="f", step=0, width=4, ciphertexts=(1, 2), sealed=sealed)
    assert why in str(info.value) and info.value.error_code == "invalid_field"


def test_round_request_blobs_are_validated_and_only_in_round_one() -> None:
    ok = dict(fleet_id="f", step=0, width=4, ciphertexts=(1,), y=(0.0,), deadline_ms=1)
    assert RoundRequest(round=1, sealed=[bytes(32), b""], **ok).sealed == (bytes(32), b"")
    assert RoundRequest(round=2, **ok).sealed == ()
    for rnd, bad in ((1, (bytes(33),)), (1, (None,)), (1, (bytes(32),) * 257), (2, (bytes(32),))):
        with pytest.raises(LocalProtocolError, match="sealed"):
            RoundRequest(round=rnd, sealed=bad, **ok)



@pytest.mark.parametrize("bad", ["plan", "absent", "", "PMPC", 1, None, b"pmpc"])
def test_a_contribution_states_one_of_the_drive_modes(bad) -> None:
    with pytest.raises(LocalProtocolError, match="mode"):
        Contribution(fleet_id="f", step=0, width=2, ciphertexts=(1,), mode=bad)


@pytest.mark.parametrize("bad", [(), ("pmpc", "plan"), "pmpc", ("pmpc",) * 257, (None,)])
def test_relayed_modes_are_validated(bad) -> None:
    with pytest.raises(LocalProtocolError, match="modes"):
        StepResult(fleet_id="f", step=0, mu=(0.0,), rounds=0, status="ok", modes=bad)


def test_a_step_result_relays_one_mode_per_robot() -> None:
    pair = Pair()
    pair.r2c(Join(fleet_id=FLEET, robot="r2", key_fingerprint=FP))
    pair.c2r(welcome())
    pair.r2c(contribution(0))
    short = StepResult(fleet_id=FLEET, step=0, mu=(0.0,) * sum(SLOTS), rounds=0, status="ok",
                       modes=("pmpc",) * (len(SLOTS) - 1))
    with pytest.raises(LocalProtocolError, match="one per robot"):
        pair.coord.send(short)


def test_ciphertext_width_is_byte_length_of_n_squared() -> None:
    assert ciphertext_width(255) == 2          # 255**2 = 65025 < 2**16
    assert ciphertext_width(256) == 3          # 256**2 = 2**16
    n = (1 << 2047) + 12345                    # a 2048-bit modulus
    assert ciphertext_width(n) == 512


@pytest.mark.parametrize("bad", [
    dict(s=math.nan), dict(s=math.inf), dict(mu_plus=(0.0, -math.inf)), dict(round=0),
    dict(fleet_id="bad fleet"), dict(fleet_id="é"), dict(converged=1), dict(step=-1), dict(step=2**63),
    dict(mu_plus=(0.0,) * 5000), dict(s=10**400), dict(step=True),
])
def test_constructor_rejects_bad_fields(bad: dict) -> None:
    fields = dict(fleet_id=FLEET, step=1, round=1, mu_plus=(0.0,), s=0.0, converged=False) | bad
    with pytest.raises(LocalProtocolError) as info:
        RoundAnswer(**fields)
    assert info.value.error_code == "invalid_field"


def test_ciphertexts_must_fit_width_and_be_nonempty() -> None:
    with pytest.raises(LocalProtocolError):
        Contribution(fleet_id=FLEET, step=0, width=2, ciphertexts=(65536,))
    with pytest.raises(LocalProtocolError):
        Contribution(fleet_id=FLEET, step=0, width=2, ciphertexts=())
    assert Contribution(fleet_id=FLEET, step=0, width=2, ciphertexts=[65535]).ciphertexts == (65535,)


@pytest.mark.parametrize("body, code", [
    ([V, 5, FLEET, 1, 1, [0.0], float("nan"), False], "invalid_field"),    # NaN on the wire
    ([V, 5, FLEET, 1, 1, [float("inf")], 0.0, False], "invalid_field"),
    ([PROTOCOL_VERSION + 1, 8, ""], "version"),
    ([1, 8, ""], "version"),                                                # version 1 robots
    ([True, 8, ""], "version"),
    ([V, 99, ""], "unknown_type"),
    ([V, 8], "malformed"),                                                  # missing field
    ([V, 8, "", "extra"], "malformed"),
    ([V, 3, FLEET, 0, 4, [b"\x00\x01\x02"], "pmpc", [b""], 0], "invalid_field"),      # short ciphertext
    ([V, 3, FLEET, 0, 4, [b"\x00\x01\x02\x03\x04"], "pmpc", [b""], 0], "invalid_field"),  # long ciphertext
    ([V, 3, FLEET, 0, 4, ["abcd"], "pmpc", [b""], 0], "invalid_field"),               # str, not bytes
    ([V, 3, FLEET, 0, 4, [b"\x00\x01\x02\x03"]], "malformed"),              # version 2 contribution
    ([V, 3, FLEET, 0, 4, [b"\x00\x01\x02\x03"], "pmpc"], "malformed"),      # version 3 contribution
    ([V, 3, FLEET, 0, 4, [b"\x00\x01\x02\x03"], "cruise", [b""], 0], "invalid_field"),  # unknown mode
    ([V, 3, FLEET, 0, 4, [b"\x00\x01\x02\x03"], "pmpc", None, 0], "invalid_field"),  # nil is not "no blobs"
    ([V, 3, FLEET, 0, 4, [b"\x00\x01\x02\x03"], "pmpc", [], 0], "invalid_field"),    # one per ciphertext
    ([V, 3, FLEET, 0, 4, [b"\x00\x01\x02\x03"], "pmpc", [bytes(31)], 0], "invalid_field"),  # blob size
    ([V, 3, FLEET, 0, 4, [b"\x00\x01\x02\x03"], "pmpc", [bytes(32), b""], 0], "invalid_field"),
    ([V, 3, FLEET, 0, 4, [b"\x00\x01\x02\x03"], "pmpc", [b""]], "malformed"),  # version 4 contribution
    ([V, 3, FLEET, 0, 4, [b"\x00\x01\x02\x03"], "pmpc", [b""], -1], "invalid_field"),  # key epoch
    ([V, 4, FLEET, 0, 1, 4, [b"\x00\x01\x02\x03"], [0.0], 5], "malformed"),  # version 3 request
    ([V, 4, FLEET, 0, 2, 4, [b"\x00\x01\x02\x03"], [0.0], 5, [bytes(32)]], "invalid_field"),  # round 2
    ([V, 4, FLEET, 0, 1, 4, [b"\x00\x01\x02\x03"], [0.0], 5, ["x" * 32]], "invalid_field"),
    ([V, 4, FLEET, 0, 1, 4, [b"\x00\x01\x02\x03"], [0.0], 5, [bytes(32)] * 257], "invalid_field"),
    ([3, 8, ""], "version"),                                                # version 3 peers
    ([4, 8, ""], "version"),                                                # version 4: one shared key
    ([V, 6, FLEET, 0, [], 0, "fine", "", ["pmpc"]], "invalid_field"),       # unknown status
    ([V, 6, FLEET, 0, [], 0, "ok", "", ["gone"]], "invalid_field"),         # unknown relayed mode
    ([V, 7, "x", "caf\u00e9"], "invalid_field"),                            # non-ASCII text
    ({"v": 1}, "malformed"),
])
def test_decoder_rejects_bad_bodies(body: object, code: str) -> None:
    with pytest.raises(RemoteProtocolError) as info:
        decode_message(msgpack.packb(body, use_bin_type=True))
    assert info.value.error_code == code


def test_decoder_maps_raw_garbage() -> None:
    for raw in (b"\xc1", b"\x93\x01", b"\xd9", b"\x91" * 5000 + b"\x01", msgpack.packb([V, 8, ""]) + b"\x00",
                b"\xd4\x01\x00", b"\xa3\xff\xfe\xfd"):
        with pytest.raises(RemoteProtocolError):
            decode_message(raw)


# --------------------------------------------------------------------------- framing

def full_exchange_bytes() -> tuple[bytes, list[Message]]:
    """Robot-to-coordinator bytes of a join and two steps, plus the messages."""
    pair = Pair()
    sent: list[bytes] = []
    msgs: list[Message] = []

    def r2c(msg: Message) -> None:
        sent.append(pair.robot.send(msg))
        msgs.append(msg)
        pair.coord.receive_data(sent[-1])
        assert pair.coord.next_event() == msg

    r2c(Join(fleet_id=FLEET, robot="r1", key_fingerprint=FP))
    pair.c2r(welcome())
    for step in (0, 1):
        r2c(contribution(step))
        pair.c2r(request(step, 1))
        r2c(answer(step, 1))
        pair.c2r(result(step))
    return b"".join(sent), msgs


def coordinator_reading(chunks: list[bytes]) -> list[object]:
    """Feed ``chunks`` to a coordinator that answers as the protocol expects."""
    coord = CoordinatorSide()
    events: list[object] = []
    for chunk in chunks:
        coord.receive_data(chunk)
        while (ev := coord.next_event()) not in (NEED_DATA, CONNECTION_CLOSED):
            events.append(ev)
            _react(coord, ev)
        if ev is CONNECTION_CLOSED:
            events.append(ev)
            break
    return events


def _react(coord: CoordinatorSide, ev: object) -> None:
    if isinstance(ev, Join):
        coord.send(welcome_for(ev.fleet_id))
    elif isinstance(ev, Contribution):
        coord.send(RoundRequest(fleet_id=ev.fleet_id, step=ev.step, round=1, width=WIDTH,
                                ciphertexts=(5,), y=(0.0,) * SLOTS[1], deadline_ms=50))
    elif isinstance(ev, RoundAnswer):
        coord.send(StepResult(fleet_id=ev.fleet_id, step=ev.step, mu=(0.0,) * sum(SLOTS), rounds=1,
                              status="ok", modes=("pmpc",) * len(SLOTS)))


def welcome_for(fleet: str) -> Welcome:
    return Welcome(fleet_id=fleet, robot_index=1, slot_counts=SLOTS, ciphertext_width=WIDTH,
                   ciphertexts_per_contribution=1, step_period_ms=100, step_budget_ms=80,
                   max_iter_per_step=6, next_step=0, keys=(b"statement",))


def test_stream_whole_byte_by_byte_and_with_trailing_bytes() -> None:
    data, msgs = full_exchange_bytes()
    assert coordinator_reading([data]) == msgs
    assert coordinator_reading([data[i:i + 1] for i in range(len(data))]) == msgs
    # trailing partial frame: NEED_DATA first, then "truncated" at end of stream
    coord = CoordinatorSide()
    coord.receive_data(data + b"\x00\x00\x01")
    events = []
    while (ev := coord.next_event()) is not NEED_DATA:
        events.append(ev)
        _react(coord, ev)
    assert events == msgs
    coord.receive_data(b"")
    with pytest.raises(RemoteProtocolError) as info:
        coord.next_event()
    assert info.value.error_code == "truncated" and coord.state is State.ERROR


def test_clean_end_of_stream_is_connection_closed() -> None:
    data, msgs = full_exchange_bytes()
    assert coordinator_reading([data, b""]) == msgs + [CONNECTION_CLOSED]


def test_huge_length_prefix_is_rejected_before_buffering() -> None:
    coord = CoordinatorSide()
    tracemalloc.start()
    try:
        coord.receive_data(b"\xff\xff\xff\xff")
        for _ in range(2000):                      # 2 MB more that must not be kept
            coord.receive_data(b"\x00" * 1000)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert coord._decoder.buffered == 0
    assert peak < 64 * 1024
    with pytest.raises(RemoteProtocolError) as info:
        coord.next_event()
    assert info.value.error_code == "oversized" and coord.state is State.ERROR
    with pytest.raises(RemoteProtocolError):
        coord.next_event()                         # stays in ERROR


def test_length_cap_is_exact_and_unread_buffer_is_capped() -> None:
    decoder = FrameDecoder(max_frame=10)
    decoder.feed(struct.pack(">I", 10) + b"x" * 10)
    assert decoder.next_body() == b"x" * 10
    decoder.feed(struct.pack(">I", 11))
    with pytest.raises(Exception) as info:
        decoder.next_body()
    assert info.value.error_code == "oversized"
    many = FrameDecoder(max_frame=10)
    many.feed((struct.pack(">I", 1) + b"a") * 100)  # 500 bytes unread > 4 * 14
    assert many.buffered == 0
    with pytest.raises(Exception):
        many.next_body()
    with pytest.raises(Exception):
        encode_frame(b"y" * (MAX_FRAME + 1))


# --------------------------------------------------------------------------- ordering

def test_full_step_exchange_in_memory() -> None:
    pair = Pair().joined()
    for step in range(3):
        assert pair.r2c(contribution(step)) == contribution(step)
        assert pair.coord.step == step and pair.robot.state is State.IN_STEP
        for rnd in (1, 2, 3):
            assert pair.c2r(request(step, rnd)) == request(step, rnd)
            assert pair.coord.state is State.IN_ROUND
            assert pair.r2c(answer(step, rnd, rnd == 3)) == answer(step, rnd, rnd == 3)
        assert pair.c2r(result(step, rounds=3)) == result(step, rounds=3)
        assert pair.robot.state is State.READY is pair.coord.state
        assert pair.robot.last_closed_step == step
    assert pair.r2c(Bye()) == Bye()
    assert pair.robot.state is State.CLOSED is pair.coord.state


def rejected(side: RobotSide | CoordinatorSide, frame: bytes, code: str) -> None:
    side.receive_data(frame)
    with pytest.raises(RemoteProtocolError) as info:
        side.next_event()
    assert info.value.error_code == code
    assert side.state is State.ERROR


def frame(msg: Message) -> bytes:
    return encode_frame(encode_message(msg))


def test_replayed_contribution_is_rejected() -> None:
    pair = Pair().joined()
    pair.r2c(contribution(0))
    pair.c2r(request(0, 1))
    pair.r2c(answer(0, 1))
    pair.c2r(result(0))
    rejected(pair.coord, frame(contribution(0)), "replay")


def test_step_numbers_must_increase() -> None:
    pair = Pair().joined()
    for step in (0, 1):
        pair.r2c(contribution(step * 5))
        pair.c2r(result(step * 5))
    rejected(pair.coord, frame(contribution(3)), "replay")


def test_replayed_and_reordered_rounds_are_rejected() -> None:
    pair = Pair().joined()
    pair.r2c(contribution(0))
    pair.c2r(request(0, 1))
    pair.r2c(answer(0, 1))
    rejected(pair.robot, frame(request(0, 1)), "replay")      # same round again
    pair = Pair().joined()
    pair.r2c(contribution(4))
    pair.c2r(request(4, 2))
    rejected(pair.coord, frame(answer(4, 1)), "replay")        # answer to an older round
    pair = Pair().joined()
    pair.r2c(contribution(4))
    pair.c2r(request(4, 2))
    rejected(pair.coord, frame(answer(5, 2)), "out_of_order")  # answer for a future step
    pair = Pair().joined()
    pair.r2c(contribution(4))
    rejected(pair.coord, frame(answer(4, 1)), "unexpected")    # answer without a request


def test_wrong_fleet_width_or_count_is_rejected() -> None:
    pair = Pair().joined()
    rejected(pair.coord, frame(Contribution(fleet_id="other", step=0, width=WIDTH, ciphertexts=(1,))),
             "bad_fleet")
    pair = Pair().joined()
    rejected(pair.coord, frame(Contribution(fleet_id=FLEET, step=0, width=WIDTH + 1, ciphertexts=(1,))),
             "invalid_field")
    pair = Pair().joined()
    rejected(pair.coord, frame(Contribution(fleet_id=FLEET, step=0, width=WIDTH, ciphertexts=(1, 2))),
             "invalid_field")
    pair = Pair().joined()
    pair.r2c(contribution(0))
    pair.c2r(request(0, 1))
    bad = RoundAnswer(fleet_id=FLEET, step=0, round=1, mu_plus=(0.0,), s=0.0, converged=True)
    rejected(pair.coord, frame(bad), "invalid_field")


def test_messages_before_join_and_after_bye_are_rejected() -> None:
    rejected(CoordinatorSide(), frame(contribution(0)), "unexpected")
    rejected(RobotSide(), frame(welcome()), "unexpected")
    pair = Pair().joined()
    pair.r2c(Bye())
    rejected(pair.coord, frame(contribution(0)), "closed")
    pair = Pair()
    rejected(pair.coord, frame(Join(fleet_id=FLEET, robot="r1", key_fingerprint=FP, protocol_version=7)),
             "version")


def test_contribution_before_next_step_is_rejected() -> None:
    pair = Pair()
    pair.r2c(Join(fleet_id=FLEET, robot="r1", key_fingerprint=FP))
    pair.c2r(welcome(next_step=10))
    rejected(pair.coord, frame(contribution(9)), "replay")


def test_answer_crossing_a_deadline_result_is_late_not_an_error() -> None:
    pair = Pair().joined()
    pair.r2c(contribution(0))
    pair.c2r(request(0, 1))
    late_answer = pair.robot.send(answer(0, 1))   # robot answers ...
    cut = pair.coord.send(result(0, "late"))       # ... while the coordinator cuts the step
    pair.robot.receive_data(cut)
    assert pair.robot.next_event() == result(0, "late")
    pair.coord.receive_data(late_answer)
    assert pair.coord.next_event() == Late(answer(0, 1))
    assert pair.coord.state is State.READY
    rejected(pair.coord, frame(answer(0, 1)), "replay")   # but only once


def test_result_of_a_skipped_step_crossing_a_later_contribution_is_late() -> None:
    pair = Pair().joined()
    ahead = pair.robot.send(contribution(1))       # the robot skips step 0 (its clock moved on) ...
    skipped = pair.coord.send(result(0, "degraded"))  # ... while step 0 closes without it
    pair.robot.receive_data(skipped)
    assert pair.robot.next_event() == Late(result(0, "degraded"))
    assert pair.robot.state is State.IN_STEP and pair.robot.step == 1
    pair.coord.receive_data(ahead)
    assert pair.coord.next_event() == contribution(1)
    with pytest.raises(LocalProtocolError):   # the same result again: refused
        pair.coord.send(result(0, "degraded"))


def test_contribution_crossing_a_degraded_result_is_late() -> None:
    pair = Pair().joined()
    late = pair.robot.send(contribution(0))
    pair.robot.receive_data(pair.coord.send(result(0, "degraded")))
    assert pair.robot.next_event() == result(0, "degraded")
    pair.coord.receive_data(late)
    assert pair.coord.next_event() == Late(contribution(0))
    assert pair.r2c(contribution(1)) == contribution(1)


def test_local_violation_raises_local_error_and_sets_error() -> None:
    robot = RobotSide()
    with pytest.raises(LocalProtocolError):
        robot.send(contribution(0))
    assert robot.state is State.ERROR
    with pytest.raises(LocalProtocolError):
        robot.send(Bye())


def test_error_message_closes_and_error_frame_is_decodable() -> None:
    pair = Pair().joined()
    assert pair.c2r(Error(code="bad_fleet", message="no")) == Error(code="bad_fleet", message="no")
    assert pair.robot.state is State.CLOSED
    msg = decode_message(error_frame(RemoteProtocolError("caf\u00e9 \n bad", "replay"))[4:])
    assert msg == Error(code="replay", message="caf? ? bad")


def test_transition_table_has_no_exit_from_error_or_closed() -> None:
    assert not [k for k in TRANSITIONS if k[1] in (State.ERROR, State.CLOSED)]


# --------------------------------------------------------------------------- key updates (version 5)

def key_update(epoch: int, fleet_id: str = FLEET, keys: tuple = (b"statement-2",)) -> KeyUpdate:
    return KeyUpdate(fleet_id=fleet_id, keys=keys, key_epoch=epoch)


def test_key_update_round_trips_and_has_the_documented_body() -> None:
    msg = key_update(3, keys=(b"a", bytes(MAX_KEY_STATEMENT)))
    assert decode_message(encode_message(msg)) == msg
    assert encode_message(key_update(7, keys=[b"a", b"bc"])) == msgpack.packb(
        [5, 9, FLEET, [b"a", b"bc"], 7], use_bin_type=True)
    assert key_update(1, keys=[b"a"]).keys == (b"a",)


def test_key_update_is_allowed_from_the_coordinator_in_ready_in_step_and_in_round() -> None:
    pair = Pair().joined()
    assert pair.c2r(key_update(1)) == key_update(1)                  # READY
    assert pair.robot.state is State.READY is pair.coord.state
    pair.r2c(contribution(0))
    assert pair.c2r(key_update(2)) == key_update(2)                  # IN_STEP
    assert pair.robot.state is State.IN_STEP is pair.coord.state
    pair.c2r(request(0, 1))
    assert pair.c2r(key_update(5)) == key_update(5)                  # IN_ROUND: epochs may skip
    assert pair.robot.state is State.IN_ROUND is pair.coord.state
    assert pair.r2c(answer(0, 1)) == answer(0, 1)                    # the step goes on
    assert pair.c2r(result(0)) == result(0)


def test_key_update_before_welcome_is_refused() -> None:
    rejected(RobotSide(), frame(key_update(1)), "unexpected")        # IDLE
    robot = RobotSide()
    robot.send(Join(fleet_id=FLEET, robot="r1", key_fingerprint=FP))
    rejected(robot, frame(key_update(1)), "unexpected")              # JOINING
    coord = CoordinatorSide()
    coord.receive_data(frame(Join(fleet_id=FLEET, robot="r1", key_fingerprint=FP)))
    coord.next_event()
    with pytest.raises(LocalProtocolError) as info:
        coord.send(key_update(1))
    assert info.value.error_code == "unexpected" and coord.state is State.ERROR


def test_key_update_from_a_robot_is_refused() -> None:
    pair = Pair().joined()
    rejected(pair.coord, frame(key_update(1)), "unexpected")
    pair = Pair().joined()
    with pytest.raises(LocalProtocolError) as info:
        pair.robot.send(key_update(1))
    assert info.value.error_code == "unexpected" and pair.robot.state is State.ERROR


def test_key_update_epoch_must_grow() -> None:
    pair = Pair().joined()                                           # Welcome's key_epoch is 0
    rejected(pair.robot, frame(key_update(0)), "replay")
    pair = Pair().joined()
    pair.c2r(key_update(3))
    rejected(pair.robot, frame(key_update(3)), "replay")             # the same epoch again
    pair = Pair().joined()
    pair.c2r(key_update(3))
    rejected(pair.robot, frame(key_update(2)), "replay")             # an older one
    pair = Pair()
    pair.r2c(Join(fleet_id=FLEET, robot="r1", key_fingerprint=FP))
    pair.c2r(Welcome(**{f: getattr(welcome(), f) for f in Welcome.__dataclass_fields__} | {"key_epoch": 4}))
    rejected(pair.robot, frame(key_update(4)), "replay")             # not after the Welcome's epoch
    pair = Pair().joined()
    with pytest.raises(LocalProtocolError) as info:
        pair.coord.send(key_update(0))                               # nor may the coordinator send one
    assert info.value.error_code == "replay"


def test_key_update_for_another_fleet_is_refused() -> None:
    pair = Pair().joined()
    rejected(pair.robot, frame(key_update(1, fleet_id="other")), "bad_fleet")


@pytest.mark.parametrize("bad", [
    dict(keys=()), dict(keys=[]), dict(keys=(bytes(MAX_KEY_STATEMENT + 1),)), dict(keys=(b"",)),
    dict(keys=("statement",)), dict(keys=(bytearray(b"s"),)), dict(keys=(None,)), dict(keys=b"statement"),
    dict(keys=(b"s",) * 257), dict(key_epoch=-1), dict(key_epoch=2**31), dict(key_epoch=True),
    dict(fleet_id="bad fleet"),
])
def test_key_update_fields_are_validated(bad: dict) -> None:
    fields = dict(fleet_id=FLEET, keys=(b"s",), key_epoch=1) | bad
    with pytest.raises(LocalProtocolError) as info:
        KeyUpdate(**fields)
    assert info.value.error_code == "invalid_field"


@pytest.mark.parametrize("keys", [[], [bytes(MAX_KEY_STATEMENT + 1)], ["statement"], [b""], [1]])
def test_key_update_with_bad_keys_on_the_wire_is_invalid_field(keys: list) -> None:
    body = msgpack.packb([V, 9, FLEET, keys, 1], use_bin_type=True)
    with pytest.raises(RemoteProtocolError) as info:
        decode_message(body)
    assert info.value.error_code == "invalid_field"


# --------------------------------------------------------------------------- fuzz

VALID_R2C, _ = full_exchange_bytes()


def _robot_stream_after_join() -> bytes:
    """Coordinator-to-robot bytes: welcome, one round, a result."""
    coord = CoordinatorSide()
    coord.receive_data(frame(Join(fleet_id=FLEET, robot="r1", key_fingerprint=FP)))
    coord.next_event()
    out = coord.send(welcome())
    coord.receive_data(frame(contribution(0)))
    coord.next_event()
    out += coord.send(request(0, 1))
    coord.receive_data(frame(answer(0, 1)))
    coord.next_event()
    out += coord.send(result(0))
    return out


VALID_C2R = _robot_stream_after_join()


@st.composite
def mutated(draw: st.DrawFn, base: bytes) -> bytes:
    data = bytearray(base)
    for _ in range(draw(st.integers(1, 6))):
        kind = draw(st.sampled_from(["flip", "insert", "delete", "truncate", "prefix", "random"]))
        pos = draw(st.integers(0, max(0, len(data) - 1)))
        if kind == "flip" and data:
            data[pos] ^= 1 << draw(st.integers(0, 7))
        elif kind == "insert":
            data[pos:pos] = draw(st.binary(min_size=1, max_size=8))
        elif kind == "delete":
            del data[pos:pos + draw(st.integers(1, 8))]
        elif kind == "truncate":
            del data[pos:]
        elif kind == "prefix":
            data[pos:pos] = struct.pack(">I", draw(st.sampled_from([0, 1, 2**20, 2**20 + 1, 2**32 - 1])))
        else:
            return draw(st.binary(max_size=300))
    return bytes(data)


def _robot_reading(data: bytes, chunk: int) -> None:
    robot = RobotSide()
    robot.send(Join(fleet_id=FLEET, robot="r1", key_fingerprint=FP))
    for i in range(0, len(data), chunk):
        robot.receive_data(data[i:i + chunk])
        while (ev := robot.next_event()) is not NEED_DATA:
            if isinstance(ev, Welcome):
                robot.send(Contribution(fleet_id=ev.fleet_id, step=ev.next_step, width=ev.ciphertext_width,
                                        ciphertexts=(1,) * ev.ciphertexts_per_contribution))
            elif isinstance(ev, RoundRequest):
                own = robot.welcome.slot_counts[robot.welcome.robot_index]
                robot.send(RoundAnswer(fleet_id=ev.fleet_id, step=ev.step, round=ev.round,
                                       mu_plus=(0.0,) * own, s=0.0, converged=True))
            if ev is CONNECTION_CLOSED or robot.state is State.CLOSED:
                return
    robot.receive_data(b"")
    while robot.next_event() not in (NEED_DATA, CONNECTION_CLOSED):
        pass


@pytest.mark.slow
@settings(max_examples=fuzz_examples(20_000))
@given(data=st.one_of(mutated(VALID_R2C), mutated(VALID_C2R), st.binary(max_size=200)),
       chunk=st.sampled_from([1, 3, 7, 64, 100_000]), to_coordinator=st.booleans())
def test_fuzz_only_protocol_errors_escape(data: bytes, chunk: int, to_coordinator: bool) -> None:
    try:
        if to_coordinator:
            coordinator_reading([data[i:i + chunk] for i in range(0, len(data), chunk)] + [b""])
        else:
            _robot_reading(data, chunk)
    except ProtocolError:
        pass


def test_valid_streams_used_by_the_fuzzer_are_accepted() -> None:
    """Guards the fuzz test against fuzzing only garbage."""
    assert len(coordinator_reading([VALID_R2C, b""])) == 6
    _robot_reading(VALID_C2R, 5)
    assert decode_message(VALID_C2R[4:4 + struct.unpack(">I", VALID_C2R[:4])[0]]) == welcome()
    assert PROTOCOL_VERSION == 5


@pytest.mark.parametrize("values", [
    [1.0, -2.5], [1e308, 1e308], [1, 2.5], [], [float("nan")], [1.0, float("inf"), -float("inf")],
    [True, 1.0], [2 ** 2000, 1.0], ["1.0"], [1.0, None],
])
def test_float_lists_get_the_item_by_item_verdict(values):
    """The list check's fast path accepts and refuses exactly what checking each item does."""
    from pmpc.wire.messages import ProtocolError, _float, _floats

    def verdict(fn):
        try:
            return fn()
        except ProtocolError:
            return "refused"

    assert verdict(lambda: _floats(values, "y", None)) == verdict(lambda: tuple(_float(v, "y", None) for v in values))
