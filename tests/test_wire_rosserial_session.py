"""A host and a board session talking in memory through a whole rosserial life."""

from __future__ import annotations

from typing import Any

import pytest

from pmpc.wire import ros_msgs as m
from pmpc.wire import rosserial as rs
from pmpc.wire import rosserial_session as s


def make_board() -> s.DeviceSession:
    """Endpoints in the stock firmware's order (main.cpp: service, subs, pubs)."""
    d = s.DeviceSession()
    assert d.advertise_service("config", m.ConfigurationRequest, m.ConfigurationResponse) == (100, 125)
    assert d.subscribe("cmd_vel", m.Twist) == 101
    assert d.advertise("battery", m.BatteryState, md5=m.BatteryState.MD5_ALT) == 126
    assert d.advertise("pose", m.PoseStamped) == 127
    assert d.advertise("velocity", m.Twist) == 128
    for name in ("range/fr", "range/fl", "range/rr", "range/rl"):
        d.advertise(name, m.Range)
    assert d.advertise("joint_states", m.JointState) == 133
    return d


def make_host() -> s.HostSession:
    h = s.HostSession()
    h.subscribe("velocity", m.Twist)
    h.subscribe("pose", m.PoseStamped)
    h.subscribe("battery", m.BatteryState, required=False)
    h.subscribe("joint_states", m.JointState, required=False)
    h.advertise("cmd_vel", m.Twist)
    h.use_service("config", m.ConfigurationRequest, m.ConfigurationResponse)
    return h


class Link:
    """Carries bytes both ways until both sides are quiet; collects events."""

    def __init__(self, host: s.HostSession, board: s.DeviceSession) -> None:
        self.host, self.board = host, board
        self.host_events: list[Any] = []
        self.board_events: list[Any] = []

    def to_board(self, data: bytes) -> None:
        self.pump(data, b"")

    def to_host(self, data: bytes) -> None:
        self.pump(b"", data)

    def pump(self, to_board: bytes, to_host: bytes) -> None:
        while to_board or to_host:
            replies_host = self.board.receive(to_board) if to_board else b""
            replies_board = self.host.receive(to_host) if to_host else b""
            to_board, to_host = replies_board, replies_host
        self.host_events += self.host.events()
        self.board_events += self.board.events()

    def tick(self, now: float) -> None:
        self.pump(self.host.tick(now), self.board.tick(now))

    def take(self) -> tuple[list[Any], list[Any]]:
        out = (self.host_events, self.board_events)
        self.host_events, self.board_events = [], []
        return out


def of(kind: type, events: list[Any]) -> list[Any]:
    return [e for e in events if isinstance(e, kind)]


@pytest.fixture
def link() -> Link:
    lk = Link(make_host(), make_board())
    lk.tick(0.0)
    lk.to_board(lk.host.connect(0.0))
    return lk


def test_handshake(link: Link) -> None:
    host_ev, board_ev = link.take()
    assert of(s.TopicsRequested, board_ev) and of(s.Connected, board_ev)
    assert link.board.connected and link.host.connected
    assert len(of(s.Connected, host_ev)) == 1
    assert not of(s.Md5Mismatch, host_ev)
    kinds = {(e.kind, e.info.topic_name, e.info.topic_id) for e in of(s.TopicAnnounced, host_ev)}
    assert (s.KIND_SERVICE_REQUEST, "config", 100) in kinds
    assert (s.KIND_SERVICE_RESPONSE, "config", 125) in kinds
    assert (s.KIND_SUBSCRIBER, "cmd_vel", 101) in kinds
    assert (s.KIND_PUBLISHER, "battery", 126) in kinds
    assert len(kinds) == 11  # 2 service sides, cmd_vel, 8 publishers
    # The board's time request came with the announcement and was answered.
    assert of(s.TimeRequested, host_ev) and of(s.TimeSynced, board_ev)
    # Board announced the service with per-side md5s, as rosserial does.
    info = link.host.announced[(s.KIND_SERVICE_REQUEST, 100)]
    assert (info.message_type, info.md5sum) == ("rosbot_ekf/Configuration", m.ConfigurationRequest.MD5)


def test_topics_flow_and_cmd_vel_uses_board_subscriber_id(link: Link) -> None:
    link.take()
    cmd = m.Twist(m.Vector3(0.3, 0, 0), m.Vector3(0, 0, -0.5))
    data = link.host.publish("cmd_vel", cmd)
    assert _frames(data) == [rs.Frame(101, cmd.serialize())]
    link.to_board(data)
    _, board_ev = link.take()
    assert of(s.MessageReceived, board_ev) == [s.MessageReceived(101, "cmd_vel", cmd.serialize(), cmd)]

    pose = m.PoseStamped(m.Header(1, link.board.now(), "odom"))
    bat = m.BatteryState(voltage=11.25, cell_voltage=(3.75,))
    link.to_host(link.board.publish("pose", pose) + link.board.publish("battery", bat))
    host_ev, _ = link.take()
    got = of(s.MessageReceived, host_ev)
    assert [g.topic_name for g in got] == ["pose", "battery"]
    assert got[0].message == pose
    assert got[1].message.voltage == 11.25  # legacy layout decoded by the announced md5
    assert got[1].payload == bat.serialize(m.BatteryState.MD5_ALT)


def test_config_service_call(link: Link) -> None:
    link.take()
    assert link.host.service_ready("config")
    link.to_board(link.host.call_service("config", m.ConfigurationRequest("EJSM", "1")))
    _, board_ev = link.take()
    (req,) = of(s.ServiceRequest, board_ev)
    assert (req.service, req.request) == ("config", m.ConfigurationRequest("EJSM", "1"))
    link.to_host(link.board.respond("config", m.ConfigurationResponse("", m.ConfigurationResponse.SUCCESS)))
    host_ev, _ = link.take()
    assert of(s.ServiceResponse, host_ev) == [
        s.ServiceResponse("config", m.ConfigurationResponse("", 0).serialize(), m.ConfigurationResponse("", 0))
    ]
    # One call at a time; a lost answer times out.
    link.host.call_service("config", m.ConfigurationRequest("EJSM", "0"))
    with pytest.raises(s.SessionError):
        link.host.call_service("config", m.ConfigurationRequest("EJSM", "0"))
    link.tick(2.5)
    host_ev, _ = link.take()
    assert of(s.ServiceTimeout, host_ev) == [s.ServiceTimeout("config")]


def test_periodic_time_sync_keeps_link_up(link: Link) -> None:
    link.take()
    for k in range(1, 60):  # 30 s in 0.5 s steps
        link.tick(k * 0.5)
    host_ev, board_ev = link.take()
    assert link.board.connected and link.host.connected
    assert not of(s.Disconnected, board_ev + host_ev)
    # A request every 2.5 s (strictly more than 2.5 s after the last one).
    assert 9 <= len(of(s.TimeSynced, board_ev)) <= 12
    assert link.board.now().to_sec() == pytest.approx(29.5, abs=1e-6)


def test_time_answer_uses_supplied_clock() -> None:
    h = s.HostSession(time_offset_s=1_600_000_000.0)
    h.tick(2.5)
    reply = h.receive(rs.encode_frame(rs.TOPIC_TIME, bytes(8)))
    (frame,) = list(_frames(reply))
    assert m.Time.deserialize(frame.payload) == m.Time(1_600_000_002, 500_000_000)


def _frames(data: bytes) -> list[rs.Frame]:
    p = rs.FrameParser()
    p.feed(data)
    return list(p.frames())


def test_sync_timeout_after_11_s_then_reconnect(link: Link) -> None:
    link.take()
    # The host stops answering (e.g. the onboard process hangs): feed the board
    # only ticks and drop what it sends.
    t = 0.0
    while t < 11.0:
        t += 0.5
        link.board.tick(t)
        assert link.board.connected, t
    link.board.tick(11.01)
    assert not link.board.connected
    assert of(s.Disconnected, link.board.events()) == [s.Disconnected("sync timeout")]
    # User topics stop flowing while disconnected.
    assert link.board.publish("velocity", m.Twist()) == b""
    # The host notices the silence and re-requests topics; the link comes back.
    link.host.events()
    link.tick(11.5)
    host_ev, board_ev = link.take()
    assert of(s.Disconnected, host_ev) == [s.Disconnected("silent")]
    assert of(s.Connected, board_ev) and of(s.Connected, host_ev)
    assert link.board.connected and link.host.connected
    assert link.board.publish("velocity", m.Twist()) != b""


def test_tx_stop_then_reconnect(link: Link) -> None:
    link.take()
    link.to_board(link.host.stop())
    host_ev, board_ev = link.take()
    assert of(s.TxStop, board_ev) and of(s.Disconnected, board_ev) == [s.Disconnected("tx_stop")]
    assert of(s.Disconnected, host_ev) == [s.Disconnected("stopped")]
    assert not link.board.connected and not link.host.connected
    assert link.host.publish("cmd_vel", m.Twist()) == b""  # unmatched until re-announced
    link.tick(30.0)  # a stopped host does not reconnect by itself
    assert not link.host.connected
    link.to_board(link.host.connect(30.0))
    host_ev, board_ev = link.take()
    assert link.board.connected and link.host.connected
    assert link.host.publish("cmd_vel", m.Twist())[5:7] == b"\x65\x00"


def test_md5_mismatch_on_required_topic_is_an_error() -> None:
    d = s.DeviceSession()
    d.subscribe("cmd_vel", m.Twist, md5="0" * 32)
    d.advertise("mystery", m.Twist, md5="1" * 32)  # unrequested but a known type
    d.advertise("battery", m.BatteryState)  # Noetic md5: fine too
    h = s.HostSession()
    h.advertise("cmd_vel", m.Twist)
    h.subscribe("battery", m.BatteryState)
    lk = Link(h, d)
    lk.to_board(h.connect(0.0))
    host_ev, _ = lk.take()
    mism = {(e.info.topic_name, e.required) for e in of(s.Md5Mismatch, host_ev)}
    assert mism == {("cmd_vel", True), ("mystery", False)}
    assert not h.connected and not h.can_publish("cmd_vel")
    assert h.publish("cmd_vel", m.Twist()) == b""


def test_unknown_topic_triggers_topic_request() -> None:
    h = s.HostSession()
    reply = h.receive(rs.encode_frame(130, b"x"), now_s=3.0)
    assert reply == rs.topic_request()
    assert of(s.UnknownTopic, h.events()) == [s.UnknownTopic(130)]
    assert h.receive(rs.encode_frame(130, b"x"), now_s=3.5) == b""  # rate limited


def test_board_log_and_decode_failure_reported(link: Link) -> None:
    link.take()
    link.to_host(link.board.log(m.Log.WARN, "low battery"))
    link.to_host(rs.encode_frame(127, b"\x00"))  # truncated PoseStamped
    host_ev, _ = link.take()
    assert of(s.LogReceived, host_ev) == [s.LogReceived(m.Log.WARN, "low battery")]
    assert [(e.topic_id, e.topic_name) for e in of(s.DecodeFailed, host_ev)] == [(127, "pose")]


def test_misuse_raises_session_error() -> None:
    h = make_host()
    with pytest.raises(s.SessionError):
        h.publish("nope", m.Twist())
    with pytest.raises(s.SessionError):
        h.call_service("config", m.ConfigurationRequest())  # not announced yet
    d = s.DeviceSession()
    with pytest.raises(s.SessionError):
        d.publish("nope", m.Twist())
    for i in range(25):
        d.subscribe(f"t{i}", m.Twist)
    with pytest.raises(s.SessionError):
        d.subscribe("one too many", m.Twist)


def test_garbage_on_the_line_does_not_break_the_session(link: Link) -> None:
    link.take()
    cmd = m.Twist(m.Vector3(0.1, 0, 0))
    link.to_board(b"\xff\x00\xfe\xff" + link.host.publish("cmd_vel", cmd) + b"\x13\x37")
    _, board_ev = link.take()
    assert [e.message for e in of(s.MessageReceived, board_ev)] == [cmd]
    assert link.board.parser.stats.garbage_bytes == 6
