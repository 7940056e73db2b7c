"""Micro XRCE-DDS wire layer: framing, CDR, ROS 2 messages, submessages, agent/client sessions.

Facts checked here and where they come from:
- CRC-16/ARC check value 0xBB3D for b"123456789" (the CRC catalogue's ARC entry;
  eProsima Micro-XRCE-DDS-Client 0840e720 stream_framing_protocol.c: table for 0x8005
  reflected, init 0);
- frame layout 0x7E, src, dst, len LE, payload, CRC LE, escaping 0x7D/0x7E as 0x7D, b^0x20
  (same file, uxr_write_framed_msg / uxr_add_next_octet);
- object id raw form id>>4, (id<<4)|kind (object_id.c); message header seq LE, client key
  only below session 0x80 (xrce_header.c); ping = GET_INFO request id 10 on the agent
  (util/ping.c).
"""

from __future__ import annotations

import math
import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pmpc.wire import ros2_msgs as r2
from pmpc.wire import xrce_messages as xm
from pmpc.wire import xrce_session as xs
from pmpc.wire.cdr import CdrError
from pmpc.wire.xrce_framing import FrameParser, crc16_arc, encode_frame
from tests.conftest import fuzz_examples


def test_crc16_arc_check_value():
    assert crc16_arc(b"123456789") == 0xBB3D


def test_frame_bytes_known_vector():
    # payload 7E 01: escaped in the body, CRC over the unescaped payload, little-endian
    crc = crc16_arc(b"\x7e\x01")
    assert 0x7E not in crc.to_bytes(2, "little") and 0x7D not in crc.to_bytes(2, "little")
    assert encode_frame(b"\x7e\x01") == b"\x7e\x00\x00\x02\x00\x7d\x5e\x01" + crc.to_bytes(2, "little")
    assert FrameParser().feed(encode_frame(b"\x7e\x01")) == [(0, b"\x7e\x01")]


@settings(max_examples=80, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=5), st.binary(max_size=40), st.integers(1, 50))
def test_frames_survive_garbage_and_any_split(payloads, garbage, chunk):
    stream = garbage.replace(b"\x7e", b"") + b"".join(encode_frame(p) for p in payloads)
    parser = FrameParser()
    out = []
    for i in range(0, len(stream), chunk):
        out += parser.feed(stream[i:i + chunk])
    assert [p for _, p in out] == payloads


def test_corrupt_frame_is_dropped_and_the_next_one_read():
    good = encode_frame(b"hello")
    bad = bytearray(encode_frame(b"world"))
    bad[6] ^= 0x01
    p = FrameParser()
    assert p.feed(bytes(bad) + good) == [(0, b"hello")]
    assert p.stats.bad_crc == 1


def test_frame_for_another_address_is_skipped():
    p = FrameParser(local_addr=0)
    assert p.feed(encode_frame(b"x", dst=5) + encode_frame(b"y")) == [(0, b"y")]
    assert p.stats.other_address == 1


def _js():
    return r2.JointState(r2.Header(r2.Time(3, 250_000_000), "wheels_state"),
                         ("rr_wheel_joint", "rl_wheel_joint", "fr_wheel_joint", "fl_wheel_joint"),
                         (1.5, -2.0, 1.5, -2.0), (0.1, 0.2, 0.3, 0.4), (0.0,) * 4)


def test_cdr_float32multiarray_known_bytes():
    # empty layout (dim count 0, data_offset 0), then 4 floats: XCDR1 little-endian
    data = r2.encode(r2.Float32MultiArray((1.0, -1.0, 0.5, 0.0)))
    assert data == bytes.fromhex("00000000" "00000000" "04000000" "0000803f" "000080bf" "0000003f" "00000000")


def test_cdr_range_known_bytes_and_alignment():
    data = r2.encode(r2.Range(r2.Header(r2.Time(1, 2), "fr_range"), 1, 0.26, 0.01, 0.9, 0.5))
    # sec, nanosec, string len 9 + "fr_range\0", u8 radiation, 2 pad bytes, 4 floats aligned to 4
    assert data[:8] == bytes.fromhex("0100000002000000")
    assert data[8:12] == (9).to_bytes(4, "little") and data[12:21] == b"fr_range\x00"
    assert data[21] == 1 and data[22:24] == b"\x00\x00" and len(data) == 40


def test_cdr_jointstate_doubles_aligned_to_8():
    data = r2.encode(_js())
    assert r2.decode(r2.JointState, data) == _js()
    w = r2.JointState(r2.Header(r2.Time(0, 0), "a"), ("b",), (1.0,))
    raw = r2.encode(w)
    # 8 stamp + 4+2 "a" -> 14, name count at 16, 4+2 "b" -> 26, position count at 28, double at 32
    assert raw[28:32] == (1).to_bytes(4, "little") and raw[32:40] == struct.pack("<d", 1.0)
    assert r2.decode(r2.JointState, raw).position == (1.0,)


@pytest.mark.parametrize("msg", [
    _js(), r2.Range(r2.Header(r2.Time(1, 2), "fl_range"), 1, 0.25, 0.0625, 0.875, math.inf),
    r2.BatteryState(r2.Header(r2.Time(5, 0), "battery"), voltage=11.5, power_supply_technology=2, present=True,
                    cell_voltage=(3.75, 4.0, 3.5)),
    r2.Imu(r2.Header(r2.Time(1, 1), "imu")), r2.Float32MultiArray((1.0, 2.0, 3.0, 4.0), (("w", 4, 4),)),
    r2.Bool(True)])
def test_ros2_round_trip(msg):
    back = r2.decode(type(msg), r2.encode(msg))
    assert r2.encode(back) == r2.encode(msg) and type(back) is type(msg)   # bytes: NaN fields compare unequal


def test_truncated_cdr_is_a_cdr_error():
    data = r2.encode(_js())
    for n in range(len(data) - 1):
        with pytest.raises(CdrError):
            r2.decode(r2.JointState, data[:n])


def test_object_id_raw_form():
    assert xm.ObjectId(0x123, xm.Kind.DATAWRITER).raw() == b"\x12\x35"
    assert xm.ObjectId.from_raw(b"\x12\x35") == xm.ObjectId(0x123, 5)


def test_message_header_key_only_below_0x80():
    m = xm.Message(0x81, 0x01, 0x1234, (xm.Heartbeat(1, 2, 0x80).submessage(),))
    raw = xm.encode_message(m)
    assert raw[:4] == b"\x81\x01\x34\x12"
    keyed = xm.encode_message(xm.Message(0x01, 0, 0, m.submessages, b"\x01\x02\x03\x04"))
    assert keyed[4:8] == b"\x01\x02\x03\x04"
    assert xm.decode_message(keyed).client_key == b"\x01\x02\x03\x04"


def test_ping_is_get_info_request_10_on_the_agent():
    c = xs.XrceClient(b"\x01\x02\x03\x04")
    (_, payload), = FrameParser().feed(c.ping())
    msg = xm.decode_message(payload)
    assert (msg.session_id, msg.stream_id) == (0x80, 0)
    p = xm.decode_payload(msg.submessages[0])
    assert isinstance(p, xm.GetInfo) and p.request_id == 10 and p.object_id.raw() == b"\xff\xfd"


def _pump(a: xs._Endpoint, b: xs._Endpoint, data: bytes, drop=lambda i: False) -> None:
    """Deliver ``data`` to b and replies back and forth until quiet (frames ``drop``ped by index)."""
    i = 0
    src, dst = a, b
    while data:
        frames = FrameParser().feed(data)
        kept = b"".join(encode_frame(p) for j, (_, p) in enumerate(frames) if not drop(i + j))
        i += len(frames)
        data = dst.receive(kept, 0.0)
        src, dst = dst, src


def _session(agent: xs.XrceAgent, client: xs.XrceClient) -> xs.Entity:
    _pump(client, agent, client.create_session())
    part = xs.Entity(xm.ObjectId(0, xm.Kind.PARTICIPANT), None)
    topic = xs.Entity(xm.ObjectId(0, xm.Kind.TOPIC), part.object_id)
    pub = xs.Entity(xm.ObjectId(0, xm.Kind.PUBLISHER), part.object_id)
    dw = xs.Entity(xm.ObjectId(0, xm.Kind.DATAWRITER), pub.object_id)
    for ent, rep in ((part, xm.ParticipantBin("rosbot_ros2_firmware").encode()),
                     (topic, xm.TopicBin("rt/_motors_response", r2.TYPE_NAMES[r2.JointState]).encode()),
                     (pub, xm.PubSubBin().encode()), (dw, xm.EndpointBin(topic.object_id, 2, 5).encode())):
        _pump(client, agent, client.create(ent, rep)[1])
    return dw


def test_agent_records_entities_and_samples():
    agent, client = xs.XrceAgent(), xs.XrceClient(b"\x0a\x0b\x0c\x0d")
    dw = _session(agent, client)
    assert agent.session_up and client.session_up
    (writer, topic), = agent.writers()
    assert (topic.name, topic.type_name, writer.reliable, writer.history_depth) == \
        ("rt/_motors_response", "sensor_msgs::msg::dds_::JointState_", False, 5)
    agent.events()
    agent.receive(client.write(dw.object_id, r2.encode(_js()), reliable=False), 0.0)
    ev = [e for e in agent.events() if isinstance(e, xs.SampleReceived)]
    assert r2.decode(r2.JointState, ev[0].data) == _js()


def test_reliable_stream_recovers_a_lost_message():
    agent, client = xs.XrceAgent(), xs.XrceClient(b"\x0a\x0b\x0c\x0e")
    dw = _session(agent, client)
    agent.events()
    lost = client.write(dw.object_id, b"\x00" * 8, reliable=True)        # never delivered
    assert lost
    nxt = client.write(dw.object_id, b"\x01" * 8, reliable=True)
    agent.receive(nxt, 0.0)                                               # its acknack names the gap ...
    assert not [e for e in agent.events() if isinstance(e, xs.SampleReceived)]   # ... and it waits
    _pump(client, agent, client.tick(10.0))                              # heartbeat -> acknack -> resend
    got = [e.data for e in agent.events() if isinstance(e, xs.SampleReceived)]
    assert got == [b"\x00" * 8, b"\x01" * 8]


def test_new_session_forgets_old_entities():
    agent, client = xs.XrceAgent(), xs.XrceClient(b"\x01\x01\x01\x01")
    _session(agent, client)
    assert agent.entities
    fresh = xs.XrceClient(b"\x02\x02\x02\x02")
    _pump(fresh, agent, fresh.create_session())
    assert agent.session_up and not agent.entities and agent.sessions == 2


def test_unknown_submessage_is_ignored_once_logged(caplog):
    agent = xs.XrceAgent()
    weird = xm.encode_message(xm.Message(0x80, 0, 0, (xm.Submessage(0x42, 1, b"abcd"),)))
    for _ in range(3):
        assert agent.receive(encode_frame(weird), 0.0) == b""
    assert agent.counters.unknown_submessages == 3
    assert sum("66" in r.getMessage() for r in caplog.records) <= 1


def _mutate(rng: random.Random, data: bytes) -> bytes:
    out = bytearray(data)
    for _ in range(rng.randrange(1, 4)):
        op = rng.randrange(3)
        if op == 0 and out:
            out[rng.randrange(len(out))] = rng.randrange(256)
        elif op == 1:
            at = rng.randrange(len(out) + 1)
            del out[at:at + rng.randrange(8)]
        else:
            at = rng.randrange(len(out) + 1)
            out[at:at] = bytes(rng.randrange(256) for _ in range(rng.randrange(6)))
    return bytes(out)


def _fuzz_inputs(n: int, seed: int):
    """Mutated XRCE messages, most re-framed with a good CRC (so they reach the message and
    session layers), the rest mutated after framing (the framing layer)."""
    rng = random.Random(seed)
    client = xs.XrceClient(b"\x0a\x0b\x0c\x0d")
    frames = [client.ping(), client.create_session()]
    part, topic = xm.ObjectId(0, xm.Kind.PARTICIPANT), xm.ObjectId(0, xm.Kind.TOPIC)
    reps = {xm.Kind.PARTICIPANT: xm.ParticipantBin("n").encode(),
            xm.Kind.TOPIC: xm.TopicBin("rt/_motors_cmd", r2.TYPE_NAMES[r2.Float32MultiArray]).encode(),
            xm.Kind.PUBLISHER: xm.PubSubBin().encode(), xm.Kind.SUBSCRIBER: xm.PubSubBin().encode(),
            xm.Kind.DATAWRITER: xm.EndpointBin(topic, 2, 5).encode(),
            xm.Kind.DATAREADER: xm.EndpointBin(topic, 3, 10, writer=False).encode()}
    for kind, rep in reps.items():
        frames.append(client.create(xs.Entity(xm.ObjectId(0, kind), part), rep)[1])
    frames += [client.read_data(xm.ObjectId(0, xm.Kind.DATAREADER), 1), client.request_time(1.0),
               client.write(xm.ObjectId(0, xm.Kind.DATAWRITER), r2.encode(_js()), False), client.tick(99.0)]
    messages = [p for f in frames for _, p in FrameParser().feed(f)]
    for _ in range(n):
        if rng.random() < 0.7:
            yield encode_frame(_mutate(rng, rng.choice(messages)))
        else:
            yield _mutate(rng, rng.choice(frames))


def test_fuzz_agent_never_raises():
    """>= 100k mutated messages and frames into one agent: it answers or counts, never raises."""
    n = fuzz_examples(100_000)
    agent = xs.XrceAgent()
    for i, data in enumerate(_fuzz_inputs(n, 23)):
        agent.receive(data, i * 1e-3)
        agent.tick(i * 1e-3)
    stats = agent.parser.stats
    assert stats.frames > n // 2 and agent.counters.bad_messages > 0 and agent.sessions > 0
    assert stats.bad_crc > 0


def test_fuzz_payload_decoders_raise_only_xrce_errors():
    """Every payload decoder on mutated bodies: a payload object, None or XrceError."""
    rng = random.Random(5)
    bodies = [(cls.ID, p.encode()) for cls, p in (
        (xm.CreateClient, xm.CreateClient(b"abcd", 0x81)), (xm.StatusAgent, xm.StatusAgent()),
        (xm.Create, xm.Create(16, xm.ObjectId(1, 2), xm.TopicBin("t", "x").encode(), xm.ObjectId(0, 1))),
        (xm.ReadData, xm.ReadData(3, xm.ObjectId(0, 6), 1)), (xm.AckNack, xm.AckNack(1, 3, 0x80)),
        (xm.TimestampReply, xm.TimestampReply((1, 2), (3, 4), (5, 6))), (xm.Info, xm.Info()))]
    for _ in range(fuzz_examples(20_000)):
        sid, body = rng.choice(bodies)
        try:
            xm.decode_payload(xm.Submessage(sid, 1 | rng.choice((0, 2, 4)), _mutate(rng, body)))
        except xm.XrceError:
            pass
