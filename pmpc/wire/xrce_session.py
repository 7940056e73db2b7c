"""Micro XRCE-DDS sessions over the CORE2's serial line: the agent and the client, sans-IO.

On the micro-ROS firmware the *board* is the XRCE client (rmw_microxrcedds
creates its participant, topics, publishers, subscribers, datawriters and
datareaders through it) and the robot's stack is the *agent*.
:class:`XrceAgent` is the stack's side: it accepts a session
(CREATE_CLIENT -> STATUS_AGENT), records every entity the client creates and
answers STATUS, answers pings (GET_INFO -> INFO) and time requests
(TIMESTAMP -> TIMESTAMP_REPLY), hands the samples the board writes to the
caller and delivers the caller's samples to the board's datareaders on the
stream their READ_DATA asked for. :class:`XrceClient` is the board's side,
for the simulator and the tests.

Streams (Micro-XRCE-DDS-Client ``stream/*.c``, commit 0840e720): stream 0 is
built in (session, pings, time, acknacks, heartbeats); 1..127 are
best-effort (a sample older than the last one is dropped); 128..255 are
reliable: sequence numbers start at 0, the sender keeps what is not yet
acknowledged and sends HEARTBEAT (first and last unacknowledged) until an
ACKNACK (first unacknowledged + bitmap of missing ones) clears them; the
receiver delivers in order. Sequence numbers are 16-bit serial numbers.

Everything is pure: ``receive(bytes, now)``, ``tick(now)`` and the send
methods return the bytes to write; ``events()`` drains what happened.
Malformed frames, messages and payloads are counted and skipped; an unknown
submessage id is logged once and ignored.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from pmpc.wire import xrce_messages as xm
from pmpc.wire.xrce_framing import FrameParser, encode_frame

__all__ = ["XrceAgent", "XrceClient", "Entity", "SessionCreated", "SampleReceived", "EntityCreated",
           "Pong", "CreateStatus", "SessionStatus", "DataReceived", "TimeReply", "seq_newer"]

_log = logging.getLogger(__name__)
_HISTORY = 16


def seq_newer(a: int, b: int) -> bool:
    """Whether 16-bit serial number ``a`` comes after ``b``."""
    d = (a - b) & 0xFFFF
    return 0 < d < 0x8000


# -- events ----------------------------------------------------------------------------

@dataclass(frozen=True)
class SessionCreated:
    client_key: bytes
    session_id: int


@dataclass(frozen=True)
class EntityCreated:
    entity: "Entity"


@dataclass(frozen=True)
class SampleReceived:
    topic_name: str
    type_name: str
    data: bytes


@dataclass(frozen=True)
class Pong:
    pass


@dataclass(frozen=True)
class SessionStatus:
    status: int


@dataclass(frozen=True)
class CreateStatus:
    request_id: int
    status: int


@dataclass(frozen=True)
class DataReceived:
    reader: xm.ObjectId
    data: bytes


@dataclass(frozen=True)
class TimeReply:
    reply: xm.TimestampReply
    now: float


@dataclass
class Entity:
    """One object the client created: its kind, parent and what its representation says."""

    object_id: xm.ObjectId
    parent: xm.ObjectId | None
    name: str = ""            # participant: node name; topic: DDS topic name
    type_name: str = ""       # topic
    topic: xm.ObjectId | None = None   # datawriter / datareader
    reliable: bool = False
    history_depth: int | None = None


# -- streams ---------------------------------------------------------------------------

class _ReliableOut:
    """Sent messages kept until acknowledged (at most ``_HISTORY``; older are given up)."""

    def __init__(self, stream_id: int):
        self.stream_id = stream_id
        self.next_seq = 0
        self.unacked: dict[int, bytes] = {}
        self.first_unacked = 0
        self.heartbeat_at = float("inf")

    def take_seq(self) -> int:
        seq = self.next_seq
        self.next_seq = (seq + 1) & 0xFFFF
        return seq

    def keep(self, seq: int, message: bytes, now: float, period: float) -> None:
        self.unacked[seq] = message
        while len(self.unacked) > _HISTORY:
            oldest = self.first_unacked
            self.unacked.pop(oldest, None)
            self.first_unacked = (oldest + 1) & 0xFFFF
        self.heartbeat_at = min(self.heartbeat_at, now + period)

    def on_acknack(self, first_unacked: int, bitmap: int) -> list[bytes]:
        while self.first_unacked != first_unacked and self.first_unacked != self.next_seq:
            self.unacked.pop(self.first_unacked, None)
            self.first_unacked = (self.first_unacked + 1) & 0xFFFF
        if not self.unacked:
            self.heartbeat_at = float("inf")
        return [self.unacked[(first_unacked + i) & 0xFFFF] for i in range(16)
                if bitmap >> i & 1 and (first_unacked + i) & 0xFFFF in self.unacked]

    def heartbeat(self, now: float, period: float) -> xm.Heartbeat | None:
        if not self.unacked or now < self.heartbeat_at:
            return None
        self.heartbeat_at = now + period
        return xm.Heartbeat(self.first_unacked, (self.next_seq - 1) & 0xFFFF, self.stream_id)


class _ReliableIn:
    """In-order delivery; out-of-order messages wait (up to ``_HISTORY`` ahead)."""

    def __init__(self, stream_id: int):
        self.stream_id = stream_id
        self.last = 0xFFFF
        self.announced = 0xFFFF
        self.pending: dict[int, bytes] = {}

    def receive(self, seq: int, body: bytes) -> list[bytes]:
        if not seq_newer(seq, self.last) or ((seq - self.last) & 0xFFFF) > _HISTORY:
            return []
        if seq_newer(seq, self.announced):
            self.announced = seq
        self.pending[seq] = body
        out = []
        while (nxt := (self.last + 1) & 0xFFFF) in self.pending:
            out.append(self.pending.pop(nxt))
            self.last = nxt
        return out

    def on_heartbeat(self, first: int, last: int) -> list[bytes]:
        """The sender gave up everything before ``first``: skip to it (delivering what waits)."""
        if seq_newer(last, self.announced):
            self.announced = last
        out = []
        if seq_newer(first, (self.last + 1) & 0xFFFF):
            for seq in sorted(self.pending, key=lambda s: (s - self.last) & 0xFFFF):
                if seq_newer(first, seq):
                    out.append(self.pending.pop(seq))
            self.last = (first - 1) & 0xFFFF
        while (nxt := (self.last + 1) & 0xFFFF) in self.pending:
            out.append(self.pending.pop(nxt))
            self.last = nxt
        return out

    def acknack(self) -> xm.AckNack:
        first = (self.last + 1) & 0xFFFF
        bitmap = 0
        for i in range(16):
            s = (first + i) & 0xFFFF
            if seq_newer(s, self.announced):
                break
            if s not in self.pending:
                bitmap |= 1 << i
        return xm.AckNack(first, bitmap, self.stream_id)


# -- the common endpoint ---------------------------------------------------------------

@dataclass
class Counters:
    messages: int = 0
    bad_messages: int = 0
    unknown_submessages: int = 0
    duplicates: int = 0
    resent: int = 0


class _Endpoint:
    """Framing, message headers and stream bookkeeping shared by both sides."""

    def __init__(self, heartbeat_s: float):
        self.parser = FrameParser()
        self.heartbeat_s = heartbeat_s
        self.counters = Counters()
        self.session_id = xm.SESSION_NO_KEY + 1
        self.client_key = b"\x00\x00\x00\x00"
        self._events: list[Any] = []
        self._unknown_logged: set[int] = set()
        self._reset_streams()

    def _reset_streams(self) -> None:
        self._out = {xm.STREAM_RELIABLE: _ReliableOut(xm.STREAM_RELIABLE)}
        self._in = {xm.STREAM_RELIABLE: _ReliableIn(xm.STREAM_RELIABLE)}
        self._be_out_seq = 0
        self._be_in_last: dict[int, int] = {}

    def events(self) -> list[Any]:
        out, self._events = self._events, []
        return out

    @property
    def has_events(self) -> bool:
        return bool(self._events)

    # -- writing
    def _message(self, stream_id: int, seq: int, subs: list[xm.Submessage], session_id: int | None = None) -> bytes:
        sid = self.session_id if session_id is None else session_id
        return xm.encode_message(xm.Message(sid, stream_id, seq, tuple(subs), self.client_key))

    def _send(self, stream_id: int, subs: list[xm.Submessage], now: float = 0.0) -> bytes:
        """Frame ``subs`` on ``stream_id`` (a reliable one keeps it for resending)."""
        if stream_id == xm.STREAM_NONE:
            return encode_frame(self._message(stream_id, 0, subs))
        if xm.is_reliable_stream(stream_id):
            out = self._out.setdefault(stream_id, _ReliableOut(stream_id))
            seq = out.take_seq()
            msg = self._message(stream_id, seq, subs)
            out.keep(seq, msg, now, self.heartbeat_s)
            return encode_frame(msg)
        seq, self._be_out_seq = self._be_out_seq, (self._be_out_seq + 1) & 0xFFFF
        return encode_frame(self._message(stream_id, seq, subs))

    def tick(self, now: float) -> bytes:
        """Heartbeats for reliable output that waits for an acknowledgement."""
        out = b""
        for stream in self._out.values():
            hb = stream.heartbeat(now, self.heartbeat_s)
            if hb is not None:
                out += self._send(xm.STREAM_NONE, [hb.submessage()])
        return out

    # -- reading
    def receive(self, data: bytes, now: float) -> bytes:
        out = []
        for _src, payload in self.parser.feed(data):
            try:
                msg = xm.decode_message(payload)
            except xm.XrceError as exc:
                self._bad(str(exc))
                continue
            self.counters.messages += 1
            out.append(self._on_message(msg, now))
        return b"".join(out)

    def _bad(self, why: str) -> None:
        self.counters.bad_messages += 1
        _log.debug("XRCE: dropped a malformed message: %s", why)

    def _on_message(self, msg: xm.Message, now: float) -> bytes:
        sid = msg.stream_id
        if sid == xm.STREAM_NONE:
            return self._on_submessages(msg, msg.submessages, now)
        if not xm.is_reliable_stream(sid):
            last = self._be_in_last.get(sid, 0xFFFF)
            if not seq_newer(msg.seq, last):
                self.counters.duplicates += 1
                return b""
            self._be_in_last[sid] = msg.seq
            return self._on_submessages(msg, msg.submessages, now)
        stream = self._in.setdefault(sid, _ReliableIn(sid))
        ready = stream.receive(msg.seq, xm.encode_message(msg))
        out = [self._on_submessages(m, m.submessages, now) for m in map(xm.decode_message, ready)]
        out.append(self._send(xm.STREAM_NONE, [stream.acknack().submessage()]))
        return b"".join(out)

    def _on_submessages(self, msg: xm.Message, subs, now: float) -> bytes:
        out = []
        for sm in subs:
            try:
                payload = xm.decode_payload(sm)
            except xm.XrceError as exc:
                self._bad(str(exc))
                continue
            if payload is None:
                self._unknown(sm.id)
                continue
            out.append(self._on_payload(msg, payload, now))
        return b"".join(out)

    def _unknown(self, sub_id: int) -> None:
        self.counters.unknown_submessages += 1
        if sub_id not in self._unknown_logged:
            self._unknown_logged.add(sub_id)
            _log.info("XRCE: submessage id %d is not used by this link: ignored", sub_id)

    def _on_payload(self, msg: xm.Message, p: Any, now: float) -> bytes:
        if isinstance(p, xm.AckNack):
            stream = self._out.get(p.stream_id)
            if stream is None:
                return b""
            resend = stream.on_acknack(p.first_unacked, p.nack_bitmap)
            self.counters.resent += len(resend)
            return b"".join(encode_frame(m) for m in resend)
        if isinstance(p, xm.Heartbeat):
            stream = self._in.setdefault(p.stream_id, _ReliableIn(p.stream_id))
            ready = stream.on_heartbeat(p.first_unacked, p.last_unacked)
            out = [self._on_submessages(m, m.submessages, now) for m in map(xm.decode_message, ready)]
            out.append(self._send(xm.STREAM_NONE, [stream.acknack().submessage()]))
            return b"".join(out)
        return self._on_other(msg, p, now)

    def _on_other(self, msg: xm.Message, p: Any, now: float) -> bytes:  # pragma: no cover - overridden
        return b""


# -- the agent (the robot's stack) -----------------------------------------------------

def _ros_time(now: float) -> tuple[int, int]:
    ns = int(round(now * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


class XrceAgent(_Endpoint):
    """The agent for one serial client; see the module docstring.

    ``clock_offset_s`` is added to ``now`` in TIMESTAMP_REPLY (the time the
    board's stamps then follow).
    """

    def __init__(self, heartbeat_s: float = 0.2, clock_offset_s: float = 0.0):
        super().__init__(heartbeat_s)
        self.clock_offset_s = clock_offset_s
        self.session_up = False
        self.entities: dict[xm.ObjectId, Entity] = {}
        self._reads: dict[xm.ObjectId, tuple[int, int]] = {}   # datareader -> (request id, stream)
        self.sessions = 0

    def topic_of(self, endpoint: Entity) -> Entity | None:
        return self.entities.get(endpoint.topic) if endpoint.topic is not None else None

    def writers(self) -> list[tuple[Entity, Entity]]:
        """(datawriter, topic) pairs the client created."""
        return self._endpoints(xm.Kind.DATAWRITER)

    def readers(self) -> list[tuple[Entity, Entity]]:
        return self._endpoints(xm.Kind.DATAREADER)

    def _endpoints(self, kind: int) -> list[tuple[Entity, Entity]]:
        out = []
        for e in self.entities.values():
            if e.object_id.kind == kind and (t := self.topic_of(e)) is not None:
                out.append((e, t))
        return out

    def publish(self, topic_name: str, data: bytes, now: float = 0.0) -> bytes:
        """``data`` (a sample's CDR) to every datareader of ``topic_name`` that asked to read."""
        out = []
        for reader, topic in self.readers():
            req = self._reads.get(reader.object_id)
            if topic.name != topic_name or req is None:
                continue
            request_id, stream = req
            sm = xm.Data(request_id, reader.object_id, data).submessage()
            out.append(self._send(stream, [sm], now))
        return b"".join(out)

    def can_publish(self, topic_name: str) -> bool:
        return any(t.name == topic_name and r.object_id in self._reads for r, t in self.readers())

    def _on_other(self, msg: xm.Message, p: Any, now: float) -> bytes:
        if isinstance(p, xm.CreateClient):
            return self._create_client(p)
        if isinstance(p, xm.GetInfo):
            return encode_frame(self._message(xm.STREAM_NONE, 0, [xm.Info(p.request_id, p.object_id).submessage()],
                                              session_id=msg.session_id))
        if not self.session_up:
            return b""
        if isinstance(p, xm.Timestamp):
            t = _ros_time(now + self.clock_offset_s)
            return self._send(xm.STREAM_NONE, [xm.TimestampReply(t, t, (p.sec, p.nanosec)).submessage()])
        if isinstance(p, xm.Create):
            return self._create(msg, p, now)
        if isinstance(p, xm.Delete):
            return self._delete(msg, p, now)
        if isinstance(p, xm.ReadData):
            self._reads[p.object_id] = (p.request_id, p.preferred_stream_id)
            return b""
        if isinstance(p, xm.WriteData) and not isinstance(p, xm.Data):
            self._sample(p)
        return b""

    def _create_client(self, p: xm.CreateClient) -> bytes:
        if p.cookie != xm.XRCE_COOKIE or p.version[0] != xm.XRCE_VERSION[0]:
            return b""
        self.client_key, self.session_id = p.client_key, p.session_id
        self._reset_streams()
        self.entities.clear()
        self._reads.clear()
        self.session_up = True
        self.sessions += 1
        self._events.append(SessionCreated(p.client_key, p.session_id))
        return self._send(xm.STREAM_NONE, [xm.StatusAgent().submessage()])

    def _create(self, msg: xm.Message, p: xm.Create, now: float) -> bytes:
        status = xm.STATUS_OK
        try:
            entity = self._entity(p)
        except ValueError as exc:   # CdrError and XrceError
            _log.debug("XRCE: CREATE of %s refused: %s", p.object_id, exc)
            entity, status = None, 0x85   # ERR_INVALID_DATA
        if entity is not None:
            self.entities[p.object_id] = entity
            self._events.append(EntityCreated(entity))
        reply = xm.Status(p.request_id, p.object_id, status).submessage()
        return self._send(msg.stream_id, [reply], now)   # STATUS on the request's stream

    def _entity(self, p: xm.Create) -> Entity:
        kind, rep = p.object_id.kind, p.representation
        e = Entity(p.object_id, p.parent)
        if not isinstance(rep, bytes):
            e.name = rep     # a reference: the agent's profile name (only recorded)
            return e
        if kind == xm.Kind.PARTICIPANT:
            e.name = xm.ParticipantBin.decode(rep).name or ""
        elif kind == xm.Kind.TOPIC:
            t = xm.TopicBin.decode(rep)
            e.name, e.type_name = t.topic_name, t.type_name or ""
        elif kind in (xm.Kind.PUBLISHER, xm.Kind.SUBSCRIBER):
            e.name = xm.PubSubBin.decode(rep).name or ""
        elif kind in (xm.Kind.DATAWRITER, xm.Kind.DATAREADER):
            b = xm.EndpointBin.decode(rep, writer=kind == xm.Kind.DATAWRITER)
            e.topic, e.reliable, e.history_depth = b.topic, b.reliable, b.history_depth
        return e

    def _delete(self, msg: xm.Message, p: xm.Delete, now: float) -> bytes:
        reply = xm.Status(p.request_id, p.object_id).submessage()
        if p.object_id == xm.OBJECTID_CLIENT:
            out = self._send(xm.STREAM_NONE, [reply])
            self.session_up = False
            self.entities.clear()
            self._reads.clear()
            return out
        self.entities.pop(p.object_id, None)
        self._reads.pop(p.object_id, None)
        return self._send(msg.stream_id, [reply], now)   # STATUS on the request's stream

    def _sample(self, p: xm.WriteData) -> None:
        writer = self.entities.get(p.object_id)
        topic = self.topic_of(writer) if writer is not None else None
        if topic is None:
            return
        self._events.append(SampleReceived(topic.name, topic.type_name, p.data))


# -- the client (the board) ------------------------------------------------------------

@dataclass
class _Created:
    entity: Entity
    request_id: int


class XrceClient(_Endpoint):
    """The board's side: what rmw_microxrcedds asks of its session, one call per step."""

    def __init__(self, client_key: bytes, session_id: int = 0x81, heartbeat_s: float = 0.2, mtu: int = 512):
        super().__init__(heartbeat_s)
        self.client_key = bytes(client_key)
        self.session_id = session_id
        self.mtu = mtu
        self.session_up = False
        self._request_id = 0x000F   # the client reserves the first ids (RESERVED_REQUESTS_ID)
        self.created: dict[int, Entity] = {}

    def _next_request(self) -> int:
        self._request_id = (self._request_id + 1) & 0xFFFF or 0x10
        return self._request_id

    def ping(self) -> bytes:
        sid = self.session_id if self.session_up else xm.SESSION_NO_KEY
        return encode_frame(self._message(xm.STREAM_NONE, 0, [xm.GetInfo().submessage()], session_id=sid))

    def create_session(self) -> bytes:
        self._reset_streams()
        self.session_up = False
        sm = xm.CreateClient(self.client_key, self.session_id, self.mtu).submessage()
        return encode_frame(self._message(xm.STREAM_NONE, 0, [sm], session_id=self.session_id & xm.SESSION_NO_KEY))

    def create(self, entity: Entity, representation: bytes, domain_id: int = 0, now: float = 0.0) -> tuple[int, bytes]:
        rid = self._next_request()
        self.created[rid] = entity
        p = xm.Create(rid, entity.object_id, representation, entity.parent, domain_id)
        return rid, self._send(xm.STREAM_RELIABLE, [p.submessage()], now)

    def read_data(self, reader: xm.ObjectId, stream_id: int, now: float = 0.0) -> bytes:
        p = xm.ReadData(self._next_request(), reader, stream_id)
        return self._send(xm.STREAM_RELIABLE, [p.submessage()], now)

    def write(self, writer: xm.ObjectId, data: bytes, reliable: bool, now: float = 0.0) -> bytes:
        stream = xm.STREAM_RELIABLE if reliable else xm.STREAM_BEST_EFFORT
        return self._send(stream, [xm.WriteData(self._next_request(), writer, data).submessage()], now)

    def request_time(self, now: float) -> bytes:
        sec, nsec = _ros_time(now)
        return self._send(xm.STREAM_NONE, [xm.Timestamp(sec, nsec).submessage()])

    def _on_other(self, msg: xm.Message, p: Any, now: float) -> bytes:
        if isinstance(p, xm.Info):
            self._events.append(Pong())
        elif isinstance(p, xm.StatusAgent):
            self.session_up = p.status == xm.STATUS_OK
            self._events.append(SessionStatus(p.status))
        elif isinstance(p, xm.Status):
            self._events.append(CreateStatus(p.request_id, p.status))
        elif isinstance(p, xm.Data):
            self._events.append(DataReceived(p.object_id, p.data))
        elif isinstance(p, xm.TimestampReply):
            self._events.append(TimeReply(p, now))
        return b""


