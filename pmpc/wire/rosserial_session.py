"""rosserial sessions, sans-IO: the board side and the host side of one link.

Behaviour follows rosserial_client ``ros/node_handle.h`` (the board) and
rosserial_python ``SerialClient.py`` (the host):

* The host sends a topic request (empty frame on id 0). The board answers a
  time request (id 10) and one TopicInfo per endpoint: publishers on id 0,
  subscribers on id 1, a service server on id 2 (its response publisher) and
  id 3 (its request subscriber); then it counts itself connected.
* Ids: the board numbers its subscribers 100, 101, ... and its publishers
  125, 126, ... (100 + MAX_SUBSCRIBERS); a service server takes one of each.
  The host publishes *on the id of the board's subscriber* of that name.
* While connected the board re-requests time every 2.5 s and drops the
  connection when no time answer came for 11 s, or on TX_STOP (id 11). Its
  user topics (ids >= 100) flow only while connected.

Names are compared as rosserial_python resolves them (:mod:`pmpc.wire.ros_names`):
a board announcing ``cmd_vel`` (firmware 0.10 and later) and one announcing
``/cmd_vel`` (earlier builds) offer the same topic to a host in the root
namespace, and either spelling finds it on both sides.

Both classes are pure state machines: ``receive(data)`` takes bytes from the
line, ``tick(now_s)`` advances timers, and every method that has something to
put on the line *returns those bytes* (possibly ``b""``) for the caller to
write. What happened is reported as frozen event objects via ``events()``.
Time only enters through ``now_s`` arguments.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Union

from pmpc.wire import ros_msgs as rm
from pmpc.wire.ros_names import resolve_name
from pmpc.wire.rosserial import (
    FIRST_USER_TOPIC,
    TOPIC_LOG,
    TOPIC_PUBLISHER,
    TOPIC_SERVICE_CLIENT,
    TOPIC_SERVICE_SERVER,
    TOPIC_SUBSCRIBER,
    TOPIC_TIME,
    TOPIC_TX_STOP,
    Frame,
    FrameParser,
    encode_frame,
    topic_request,
    tx_stop,
)

__all__ = [
    "SessionError",
    "KIND_PUBLISHER",
    "KIND_SUBSCRIBER",
    "KIND_SERVICE_RESPONSE",
    "KIND_SERVICE_REQUEST",
    "KIND_SERVICE_CLIENT_REQUEST",
    "KIND_SERVICE_CLIENT_RESPONSE",
    "KIND_BY_ID",
    "TopicsRequested",
    "Connected",
    "Disconnected",
    "TxStop",
    "TimeRequested",
    "TimeSynced",
    "TopicAnnounced",
    "Md5Mismatch",
    "MessageReceived",
    "DecodeFailed",
    "UnknownTopic",
    "ServiceRequest",
    "ServiceResponse",
    "ServiceTimeout",
    "LogReceived",
    "Event",
    "DeviceSession",
    "HostSession",
    "SYNC_INTERVAL_S",
    "SYNC_TIMEOUT_S",
]

#: The board re-requests time this often while connected (SYNC_SECONDS * 500 ms).
SYNC_INTERVAL_S = 2.5
#: ... and disconnects after this long without an answer (SYNC_SECONDS * 2200 ms).
SYNC_TIMEOUT_S = 11.0
MAX_SUBSCRIBERS = 25
MAX_PUBLISHERS = 25
DEFAULT_BUFFER_SIZE = 512

# Endpoint kinds, named after the TopicInfo frame id that announces them.
KIND_PUBLISHER = "publisher"  # id 0
KIND_SUBSCRIBER = "subscriber"  # id 1
KIND_SERVICE_RESPONSE = "service_server_publisher"  # id 2
KIND_SERVICE_REQUEST = "service_server_subscriber"  # id 3
KIND_SERVICE_CLIENT_REQUEST = "service_client_publisher"  # id 4
KIND_SERVICE_CLIENT_RESPONSE = "service_client_subscriber"  # id 5
KIND_BY_ID = {
    TOPIC_PUBLISHER: KIND_PUBLISHER,
    TOPIC_SUBSCRIBER: KIND_SUBSCRIBER,
    TOPIC_SERVICE_SERVER + TOPIC_PUBLISHER: KIND_SERVICE_RESPONSE,
    TOPIC_SERVICE_SERVER + TOPIC_SUBSCRIBER: KIND_SERVICE_REQUEST,
    TOPIC_SERVICE_CLIENT + TOPIC_PUBLISHER: KIND_SERVICE_CLIENT_REQUEST,
    TOPIC_SERVICE_CLIENT + TOPIC_SUBSCRIBER: KIND_SERVICE_CLIENT_RESPONSE,
}
_FRAME_ID_BY_KIND = {kind: frame_id for frame_id, kind in KIND_BY_ID.items()}


class SessionError(Exception):
    """A local misuse of a session (unknown topic name, service not ready, ...)."""


# --------------------------------------------------------------------------
# Events
# --------------------------------------------------------------------------

_ev = dataclass(frozen=True, slots=True)


@_ev
class TopicsRequested:
    """Board: the host asked for the topic list (the board announced everything)."""


@_ev
class Connected:
    """Board: announced and synced. Host: every required endpoint is matched."""


@_ev
class Disconnected:
    """The link is down: ``"sync timeout"``, ``"tx_stop"``, ``"silent"`` or ``"stopped"``."""

    reason: str


@_ev
class TxStop:
    """Board: the host sent TX_STOP."""


@_ev
class TimeRequested:
    """Host: the board asked for the time (answered automatically)."""

    answer: rm.Time


@_ev
class TimeSynced:
    """Board: the host's time answer arrived; ``time`` is what it said."""

    time: rm.Time


@_ev
class TopicAnnounced:
    """Host: the board announced an endpoint of ``kind`` (see KIND_*)."""

    kind: str
    info: rm.TopicInfo


@_ev
class Md5Mismatch:
    """Host: an endpoint's type/md5 is not what we expect.

    ``required`` True means the host needs that endpoint and will not use it
    (an error); False is a warning (an optional or unregistered topic).
    """

    kind: str
    info: rm.TopicInfo
    expected_type: str
    expected_md5s: tuple[str, ...]
    required: bool


@_ev
class MessageReceived:
    """A user-topic message; ``message`` is decoded if the type is known, else None."""

    topic_id: int
    topic_name: str
    payload: bytes
    message: Any = None


@_ev
class DecodeFailed:
    """A message on a known topic did not decode as its announced type."""

    topic_id: int
    topic_name: str
    reason: str


@_ev
class UnknownTopic:
    """A frame on a topic id nobody announced (dropped)."""

    topic_id: int


@_ev
class ServiceRequest:
    """Board: a call of service ``service``; answer with ``DeviceSession.respond``."""

    service: str
    payload: bytes
    request: Any = None


@_ev
class ServiceResponse:
    """Host: the answer to ``HostSession.call_service``."""

    service: str
    payload: bytes
    response: Any = None


@_ev
class ServiceTimeout:
    """Host: a service call got no answer in time (the call is abandoned)."""

    service: str


@_ev
class LogReceived:
    """Host: the board logged a line (rosserial_msgs/Log on id 7)."""

    level: int
    msg: str


Event = Union[
    TopicsRequested, Connected, Disconnected, TxStop, TimeRequested, TimeSynced,
    TopicAnnounced, Md5Mismatch, MessageReceived, DecodeFailed, UnknownTopic,
    ServiceRequest, ServiceResponse, ServiceTimeout, LogReceived,
]


# --------------------------------------------------------------------------
# Shared plumbing
# --------------------------------------------------------------------------


def _encode(msg: Any, md5: str | None) -> bytes:
    """Payload bytes of ``msg`` (raw bytes pass through)."""
    if isinstance(msg, (bytes, bytearray, memoryview)):
        return bytes(msg)
    return bytes(msg.serialize(md5))


def _decode(cls: type[rm.RosMessage] | None, payload: bytes, md5: str | None) -> tuple[Any, str | None]:
    """(message, None) or (None, reason); never raises."""
    if cls is None:
        return None, None
    try:
        return cls.deserialize(payload, md5), None
    except (rm.DecodeError, ValueError) as exc:
        return None, str(exc)


def _type_and_md5(cls: type[rm.RosMessage] | None, md5: str | None, message_type: str | None) -> tuple[str, str]:
    """The (type, md5) to announce: the class's unless given."""
    if cls is None and (md5 is None or message_type is None):
        raise SessionError("an endpoint without a message class needs message_type and md5")
    return message_type or cls.TYPE, md5 or cls.MD5  # type: ignore[union-attr]


class _Session:
    """Parser, event queue and clock common to both ends."""

    def __init__(self, max_payload: int) -> None:
        self.parser = FrameParser(max_payload)
        self._events: list[Event] = []
        self.now_s = 0.0

    def events(self) -> list[Event]:
        """Everything that happened since the last call, oldest first."""
        out, self._events = self._events, []
        return out

    @property
    def has_events(self) -> bool:
        """Whether ``events()`` would return anything (lets a hot loop skip the call)."""
        return bool(self._events)

    def receive(self, data: bytes, now_s: float | None = None) -> bytes:
        """Take bytes from the line; returns the bytes to send in reply."""
        if now_s is not None:
            self.now_s = now_s
        self.parser.feed(data)
        return b"".join(self._handle(frame) for frame in self.parser.frames())

    def _emit(self, event: Event) -> None:
        self._events.append(event)

    def _handle(self, frame: Frame) -> bytes:
        raise NotImplementedError


# --------------------------------------------------------------------------
# Board side
# --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Endpoint:
    topic_id: int
    name: str
    cls: type[rm.RosMessage] | None
    message_type: str
    md5: str
    kind: str


class DeviceSession(_Session):
    """The board's end (an emulated CORE2, or a test double of one).

    Register endpoints first (``advertise``, ``subscribe``,
    ``advertise_service``; the order fixes the ids as on the real board),
    then feed the line to ``receive`` and call ``tick`` regularly.
    """

    def __init__(self, buffer_size: int = DEFAULT_BUFFER_SIZE, input_size: int | None = None) -> None:
        """``buffer_size``: the node handle's OUTPUT_SIZE (what it can send, announced for its
        publishers); ``input_size``: its INPUT_SIZE (what it can receive, announced for its
        subscribers), the same unless given."""
        self.input_size = buffer_size if input_size is None else input_size
        super().__init__(max_payload=self.input_size)
        self.buffer_size = buffer_size
        self.connected = False
        self._pubs: list[_Endpoint] = []
        self._subs: list[_Endpoint] = []
        self._by_name: dict[str, _Endpoint] = {}
        self._services: dict[str, tuple[_Endpoint, _Endpoint]] = {}
        self._last_sync_request = 0.0
        self._last_sync_answer = 0.0
        self._time_offset: float | None = None

    # -- registration -------------------------------------------------------

    def advertise(self, topic: str, cls: type[rm.RosMessage] | None, md5: str | None = None,
                  message_type: str | None = None) -> int:
        """Register a publisher; returns its topic id (125, 126, ...).

        ``cls`` None announces a type we only name (``message_type`` and
        ``md5`` required): the real board announces endpoints, like its IMU,
        that an emulation never needs to fill.
        """
        mtype, mmd5 = _type_and_md5(cls, md5, message_type)
        ep = self._add_pub(topic, cls, mtype, mmd5, KIND_PUBLISHER)
        self._by_name[topic] = ep
        self._by_name.setdefault(resolve_name(topic), ep)
        return ep.topic_id

    def subscribe(self, topic: str, cls: type[rm.RosMessage] | None, md5: str | None = None,
                  message_type: str | None = None) -> int:
        """Register a subscriber; returns its topic id (100, 101, ...). ``cls`` None: as in advertise."""
        mtype, mmd5 = _type_and_md5(cls, md5, message_type)
        ep = self._add_sub(topic, cls, mtype, mmd5, KIND_SUBSCRIBER)
        return ep.topic_id

    def advertise_service(
        self, name: str, request_cls: type[rm.RosMessage], response_cls: type[rm.RosMessage]
    ) -> tuple[int, int]:
        """Register a service server; returns (request topic id, response topic id)."""
        service_type = getattr(request_cls, "SERVICE", request_cls.TYPE)
        resp = self._add_pub(name, response_cls, service_type, response_cls.MD5, KIND_SERVICE_RESPONSE)
        req = self._add_sub(name, request_cls, service_type, request_cls.MD5, KIND_SERVICE_REQUEST)
        self._services[name] = (req, resp)
        self._services.setdefault(resolve_name(name), (req, resp))
        return req.topic_id, resp.topic_id

    def _add_pub(self, name: str, cls: Any, mtype: str, md5: str, kind: str) -> _Endpoint:
        if len(self._pubs) >= MAX_PUBLISHERS:
            raise SessionError(f"more than {MAX_PUBLISHERS} publishers")
        if kind == KIND_PUBLISHER and (name in self._by_name or resolve_name(name) in self._by_name):
            raise SessionError(f"publisher {name!r} registered twice")
        ep = _Endpoint(FIRST_USER_TOPIC + MAX_SUBSCRIBERS + len(self._pubs), name, cls, mtype, md5, kind)
        self._pubs.append(ep)
        return ep

    def _add_sub(self, name: str, cls: Any, mtype: str, md5: str, kind: str) -> _Endpoint:
        if len(self._subs) >= MAX_SUBSCRIBERS:
            raise SessionError(f"more than {MAX_SUBSCRIBERS} subscribers")
        ep = _Endpoint(FIRST_USER_TOPIC + len(self._subs), name, cls, mtype, md5, kind)
        self._subs.append(ep)
        return ep

    # -- sending -------------------------------------------------------------

    def publish(self, topic: str, msg: Any) -> bytes:
        """Bytes for one message on ``topic``; ``b""`` while not connected."""
        ep = self._by_name.get(topic) or self._by_name.get(resolve_name(topic))
        if ep is None:
            raise SessionError(f"no publisher {topic!r} registered")
        return self._send(ep, msg)

    def publish_many(self, items: Iterable[tuple[str, Any]]) -> bytes:
        """Bytes for several ``(topic, message)`` in order, as one ``b""``-joined write.

        Same bytes as joining ``publish`` of each; a simulated board calls this
        once per firmware tick, so the per-message overhead matters.
        """
        by_name = self._by_name
        if not self.connected:
            for topic, _msg in items:  # same errors as publish() would raise
                if topic not in by_name and resolve_name(topic) not in by_name:
                    raise SessionError(f"no publisher {topic!r} registered")
            return b""
        out = []
        for topic, msg in items:
            ep = by_name.get(topic) or by_name.get(resolve_name(topic))
            if ep is None:
                raise SessionError(f"no publisher {topic!r} registered")
            out.append(self._send(ep, msg))
        return b"".join(out)

    def respond(self, service: str, response: Any) -> bytes:
        """Bytes answering the last ``ServiceRequest`` of ``service``."""
        pair = self._services.get(service) or self._services.get(resolve_name(service))
        if pair is None:
            raise SessionError(f"no service {service!r} registered")
        return self._send(pair[1], response)

    def log(self, level: int, text: str) -> bytes:
        """A rosserial_msgs/Log frame (sent even while disconnected, like the board)."""
        return encode_frame(TOPIC_LOG, rm.Log(level, text).serialize())

    def _send(self, ep: _Endpoint, msg: Any) -> bytes:
        if not self.connected:
            return b""
        payload = _encode(msg, ep.md5)
        if len(payload) + 8 > self.buffer_size:  # the board drops and logs
            return self.log(rm.Log.ERROR, "Message from device dropped: message larger than buffer.")
        return encode_frame(ep.topic_id, payload)

    def time_request(self) -> bytes:
        """An (empty) std_msgs/Time on id 10: "what time is it?"."""
        self._last_sync_request = self.now_s
        return encode_frame(TOPIC_TIME, rm.Time().serialize())

    def now(self) -> rm.Time:
        """ROS time by the last sync (for message stamps); local time before any sync."""
        return rm.Time.from_sec(max(0.0, self.now_s + (self._time_offset or 0.0)))

    # -- timers ----------------------------------------------------------------

    def tick(self, now_s: float) -> bytes:
        """Advance the clock: re-request time every 2.5 s, drop after 11 s silence."""
        self.now_s = now_s
        if not self.connected:
            return b""
        if now_s - self._last_sync_answer > SYNC_TIMEOUT_S:
            self._disconnect("sync timeout")
            return b""
        if now_s - self._last_sync_request > SYNC_INTERVAL_S:
            return self.time_request()
        return b""

    def _disconnect(self, reason: str) -> None:
        if self.connected:
            self.connected = False
            self._emit(Disconnected(reason))

    # -- receiving -------------------------------------------------------------

    def _handle(self, frame: Frame) -> bytes:
        tid = frame.topic_id
        if tid == TOPIC_PUBLISHER:
            return self._negotiate()
        if tid == TOPIC_TIME:
            self._sync_time(frame.payload)
        elif tid == TOPIC_TX_STOP:
            self._emit(TxStop())
            self._disconnect("tx_stop")
        elif FIRST_USER_TOPIC <= tid < FIRST_USER_TOPIC + len(self._subs):
            self._deliver(self._subs[tid - FIRST_USER_TOPIC], frame.payload)
        else:
            self._emit(UnknownTopic(tid))
        return b""

    def _negotiate(self) -> bytes:
        """Answer a topic request like negotiateTopics(): time request, then TopicInfos."""
        self._emit(TopicsRequested())
        out = [self.time_request()]
        for eps, size in ((self._pubs, self.buffer_size), (self._subs, self.input_size)):
            for ep in eps:
                info = rm.TopicInfo(ep.topic_id, ep.name, ep.message_type, ep.md5, size)
                out.append(encode_frame(_FRAME_ID_BY_KIND[ep.kind], info.serialize()))
        self._last_sync_answer = self.now_s
        if not self.connected:
            self.connected = True
            self._emit(Connected())
        return b"".join(out)

    def _sync_time(self, payload: bytes) -> None:
        try:
            t = rm.Time.deserialize(payload)
        except rm.DecodeError as exc:
            self._emit(DecodeFailed(TOPIC_TIME, "time", str(exc)))
            return
        # Like syncTime(): assume the answer is as old as the round trip.
        self._time_offset = t.to_sec() + (self.now_s - self._last_sync_request) - self.now_s
        self._last_sync_answer = self.now_s
        self._emit(TimeSynced(t))

    def _deliver(self, ep: _Endpoint, payload: bytes) -> None:
        msg, err = _decode(ep.cls, payload, ep.md5)
        if err is not None:
            self._emit(DecodeFailed(ep.topic_id, ep.name, err))
        elif ep.kind == KIND_SERVICE_REQUEST:
            self._emit(ServiceRequest(ep.name, payload, msg))
        else:
            self._emit(MessageReceived(ep.topic_id, ep.name, payload, msg))


# --------------------------------------------------------------------------
# Host side
# --------------------------------------------------------------------------


@dataclass(slots=True)
class _Want:
    """Something the host expects the board to offer."""

    name: str
    cls: type[rm.RosMessage]
    expected_type: str
    md5s: tuple[str, ...]
    required: bool
    topic_id: int | None = None
    md5: str | None = None


@dataclass(slots=True)
class _WantService:
    name: str
    request: _Want
    response: _Want
    required: bool
    pending_since: float | None = None


@dataclass(frozen=True, slots=True)
class _Route:
    name: str
    cls: type[rm.RosMessage] | None
    md5: str | None
    service: str | None = None


class HostSession(_Session):
    """The host's end (the robot's onboard computer).

    Declare what you need (``subscribe`` to board publishers, ``advertise``
    your publishers, ``use_service``), then ``connect(now_s)`` and write the
    returned topic request. ``Connected`` is emitted once every required
    endpoint has been announced with the right type and md5. Time requests are
    answered with ``now_s + time_offset_s`` (pass wall time as ``now_s``, or
    set the offset). If the board stays silent for ``silence_timeout_s`` the
    host requests topics again (from ``tick``).
    """

    def __init__(
        self,
        max_payload: int = 4096,
        silence_timeout_s: float = 5.0,
        service_timeout_s: float = 2.0,
        time_offset_s: float = 0.0,
    ) -> None:
        super().__init__(max_payload)
        self.silence_timeout_s = silence_timeout_s
        self.service_timeout_s = service_timeout_s
        self.time_offset_s = time_offset_s
        self.connected = False
        #: Every endpoint the board announced, by (kind, topic id).
        self.announced: dict[tuple[str, int], rm.TopicInfo] = {}
        self._subs: dict[str, _Want] = {}
        self._pubs: dict[str, _Want] = {}
        self._services: dict[str, _WantService] = {}
        self._routes: dict[int, _Route] = {}
        self._last_rx = 0.0
        self._last_request: float | None = None

    # -- declarations ------------------------------------------------------------

    def subscribe(self, topic: str, cls: type[rm.RosMessage], required: bool = True) -> None:
        """Expect the board to publish ``topic`` as ``cls`` (any spelling that resolves the same)."""
        self._subs[resolve_name(topic)] = _Want(topic, cls, cls.TYPE, rm.accepted_md5s(cls), required)

    def advertise(self, topic: str, cls: type[rm.RosMessage], required: bool = True) -> None:
        """We publish ``topic``; it is matched to the board's subscriber of that (resolved) name."""
        self._pubs[resolve_name(topic)] = _Want(topic, cls, cls.TYPE, rm.accepted_md5s(cls), required)

    def use_service(
        self, name: str, request_cls: type[rm.RosMessage], response_cls: type[rm.RosMessage],
        required: bool = True,
    ) -> None:
        """Expect the board to serve ``name`` (request on id-3 topic, response on id-2)."""
        stype = getattr(request_cls, "SERVICE", request_cls.TYPE)
        req = _Want(name, request_cls, stype, (request_cls.MD5,), required)
        resp = _Want(name, response_cls, stype, (response_cls.MD5,), required)
        self._services[resolve_name(name)] = _WantService(name, req, resp, required)

    # -- sending -------------------------------------------------------------------

    def connect(self, now_s: float | None = None) -> bytes:
        """Start (or restart) negotiation: the topic request bytes."""
        return self.request_topics(now_s)

    def request_topics(self, now_s: float | None = None) -> bytes:
        """The topic request frame (id 0, empty)."""
        if now_s is not None:
            self.now_s = now_s
        self._last_request = self.now_s
        return topic_request()

    def stop(self) -> bytes:
        """TX_STOP: tell the board we are going away (no automatic reconnection)."""
        self._set_connected(False, "stopped")
        self._last_request = None
        return tx_stop()

    def can_publish(self, topic: str) -> bool:
        """True once the board's subscriber for ``topic`` is matched."""
        want = self._pubs.get(resolve_name(topic))
        return want is not None and want.topic_id is not None

    def publish(self, topic: str, msg: Any) -> bytes:
        """Bytes for ``msg`` on the board's subscriber id; ``b""`` until matched."""
        want = self._pubs.get(resolve_name(topic))
        if want is None:
            raise SessionError(f"no publisher {topic!r} declared (call advertise first)")
        if want.topic_id is None:
            return b""
        return encode_frame(want.topic_id, _encode(msg, want.md5))

    def service_ready(self, name: str) -> bool:
        """True once both sides of service ``name`` are matched."""
        srv = self._services.get(resolve_name(name))
        return srv is not None and srv.request.topic_id is not None and srv.response.topic_id is not None

    def call_service(self, name: str, request: Any) -> bytes:
        """Bytes calling ``name``; the answer comes as ServiceResponse (one call at a time)."""
        srv = self._services.get(resolve_name(name))
        if srv is None:
            raise SessionError(f"no service {name!r} declared (call use_service first)")
        if not self.service_ready(name):
            raise SessionError(f"service {name!r} is not announced by the board yet")
        if srv.pending_since is not None:
            raise SessionError(f"a call of {name!r} is still pending")
        srv.pending_since = self.now_s
        assert srv.request.topic_id is not None
        return encode_frame(srv.request.topic_id, _encode(request, srv.request.md5))

    def time_answer(self) -> bytes:
        """A std_msgs/Time frame with the host's time (also sent automatically)."""
        return encode_frame(TOPIC_TIME, self._host_time().serialize())

    def _host_time(self) -> rm.Time:
        return rm.Time.from_sec(max(0.0, self.now_s + self.time_offset_s))

    # -- timers ----------------------------------------------------------------------

    def tick(self, now_s: float) -> bytes:
        """Advance the clock: re-request topics after silence, expire service calls."""
        self.now_s = now_s
        for srv in self._services.values():
            if srv.pending_since is not None and now_s - srv.pending_since > self.service_timeout_s:
                srv.pending_since = None
                self._emit(ServiceTimeout(srv.name))
        if self._last_request is None:
            return b""
        quiet_since = max(self._last_rx, self._last_request)
        if now_s - quiet_since > self.silence_timeout_s:
            self._set_connected(False, "silent")
            return self.request_topics()
        return b""

    # -- receiving -------------------------------------------------------------------

    def _handle(self, frame: Frame) -> bytes:
        self._last_rx = self.now_s
        tid = frame.topic_id
        if tid in KIND_BY_ID:
            self._announce(KIND_BY_ID[tid], frame.payload)
        elif tid == TOPIC_TIME:
            answer = self._host_time()
            self._emit(TimeRequested(answer))
            return encode_frame(TOPIC_TIME, answer.serialize())
        elif tid == TOPIC_LOG:
            log, err = _decode(rm.Log, frame.payload, None)
            if log is not None:
                self._emit(LogReceived(log.level, log.msg))
            else:
                self._emit(DecodeFailed(tid, "log", err or ""))
        elif tid in self._routes:
            self._deliver(tid, self._routes[tid], frame.payload)
        else:
            self._emit(UnknownTopic(tid))
            # SerialClient re-requests topics when the board talks on ids we do
            # not know (it was reset, or we missed the announcement); once a second.
            if tid >= FIRST_USER_TOPIC and (
                self._last_request is None or self.now_s - self._last_request >= 1.0
            ):
                return self.request_topics()
        return b""

    def _announce(self, kind: str, payload: bytes) -> None:
        info, err = _decode(rm.TopicInfo, payload, None)
        if info is None:
            self._emit(DecodeFailed(TOPIC_PUBLISHER, kind, err or ""))
            return
        self.announced[(kind, info.topic_id)] = info
        self._emit(TopicAnnounced(kind, info))
        want = self._want_for(kind, info.topic_name)
        if want is None:
            self._bind_unrequested(kind, info)
        elif info.message_type != want.expected_type or info.md5sum not in want.md5s:
            self._emit(Md5Mismatch(kind, info, want.expected_type, want.md5s, want.required))
            want.topic_id = None
        else:
            want.topic_id, want.md5 = info.topic_id, info.md5sum
            self._route(kind, info, want)
        self._check_connected()

    def _want_for(self, kind: str, announced: str) -> _Want | None:
        """What we declared under the name the board announced, resolved as rosserial_python does."""
        name = resolve_name(announced)
        if kind == KIND_PUBLISHER:
            return self._subs.get(name)
        if kind == KIND_SUBSCRIBER:
            return self._pubs.get(name)
        srv = self._services.get(name)
        if srv is None:
            return None
        if kind == KIND_SERVICE_REQUEST:
            return srv.request
        if kind == KIND_SERVICE_RESPONSE:
            return srv.response
        return None

    def _route(self, kind: str, info: rm.TopicInfo, want: _Want) -> None:
        if kind == KIND_PUBLISHER:
            self._routes[info.topic_id] = _Route(want.name, want.cls, info.md5sum)
        elif kind == KIND_SERVICE_RESPONSE:
            self._routes[info.topic_id] = _Route(want.name, want.cls, info.md5sum, service=want.name)

    def _bind_unrequested(self, kind: str, info: rm.TopicInfo) -> None:
        """A board publisher we did not ask for: decode it if we know the type."""
        if kind != KIND_PUBLISHER:
            return
        cls = rm.BY_TYPE.get(info.message_type)
        if cls is not None and info.md5sum not in rm.accepted_md5s(cls):
            self._emit(Md5Mismatch(kind, info, cls.TYPE, rm.accepted_md5s(cls), False))
            cls = None
        self._routes[info.topic_id] = _Route(resolve_name(info.topic_name), cls, info.md5sum)

    def _deliver(self, tid: int, route: _Route, payload: bytes) -> None:
        msg, err = _decode(route.cls, payload, route.md5)
        if err is not None:
            self._emit(DecodeFailed(tid, route.name, err))
        elif route.service is not None:
            srv = self._services[resolve_name(route.service)]
            srv.pending_since = None
            self._emit(ServiceResponse(route.service, payload, msg))
        else:
            self._emit(MessageReceived(tid, route.name, payload, msg))

    def _required(self) -> list[_Want]:
        wants = [w for w in (*self._subs.values(), *self._pubs.values()) if w.required]
        for srv in self._services.values():
            if srv.required:
                wants += [srv.request, srv.response]
        return wants

    def _check_connected(self) -> None:
        if all(w.topic_id is not None for w in self._required()):
            self._set_connected(True)

    def _set_connected(self, up: bool, reason: str = "") -> None:
        if up and not self.connected:
            self.connected = True
            self._emit(Connected())
        elif not up:
            self._forget()
            if self.connected:
                self.connected = False
                self._emit(Disconnected(reason))

    def _forget(self) -> None:
        """Drop every match: after silence the board may come back with new ids."""
        self._routes.clear()
        self.announced.clear()
        wants = [*self._subs.values(), *self._pubs.values()]
        for srv in self._services.values():
            wants += [srv.request, srv.response]
            srv.pending_since = None
        for want in wants:
            want.topic_id = want.md5 = None
