"""Robot <-> coordinator message protocol, sans-IO (h11 style).

Three layers, each defined once:

* **Messages**: frozen, slotted, keyword-only dataclasses that validate and
  normalise their fields in ``__init__`` (a message that exists is valid).
  Each class lists its fields with a checker in ``_SPEC``; the same list
  drives encoding and decoding, so pack and unpack cannot drift apart.
* **Codec**: :func:`encode_message` / :func:`decode_message` turn a message
  into a msgpack body ``[version, type, field, ...]`` and back; framing
  (4-byte big-endian length, 1 MiB cap) lives in :mod:`pmpc.wire.framing`.
* **State machine**: :class:`RobotSide` and :class:`CoordinatorSide` keep
  one view of the conversation each. Legal moves are the table
  :data:`TRANSITIONS` keyed by (sender role, state, message type); guards
  enforce fleet id, step and round ordering. Every bad frame raises
  :class:`RemoteProtocolError` (nothing else escapes ``next_event``) and
  leaves the side in :attr:`State.ERROR`.

Ciphertexts travel as big-endian byte strings of one fixed width (the byte
length of ``n**2``). Only the width is checked here; range, gcd and key
fingerprint checks belong to the crypto layer, which gets the integers and
the width from :class:`Contribution` / :class:`RoundRequest`.

The layout is specified in ``docs/protocol.md``.
"""

from __future__ import annotations

import enum
import math
import re
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Union

import msgpack

from pmpc.wire.framing import MAX_FRAME, FrameDecoder, FrameError, encode_frame

__all__ = [
    "PROTOCOL_VERSION", "MAX_ROBOTS", "MAX_DUALS", "MAX_CIPHERTEXTS", "MAX_CT_WIDTH",
    "SEALED_OVERHEAD", "sealed_blob_size",
    "MAX_STEP", "MAX_ROUND", "MAX_TEXT", "STATUSES", "DRIVE_MODES", "RELAYED_MODES",
    "ProtocolError", "LocalProtocolError", "RemoteProtocolError",
    "Message", "Join", "Welcome", "Contribution", "RoundRequest", "RoundAnswer",
    "StepResult", "Error", "Bye", "KeyUpdate", "Late", "MESSAGE_TYPES", "MAX_KEY_STATEMENT",
    "Sentinel", "NEED_DATA", "CONNECTION_CLOSED",
    "Role", "State", "TRANSITIONS",
    "encode_message", "decode_message", "error_frame", "ciphertext_width",
    "RobotSide", "CoordinatorSide",
]

PROTOCOL_VERSION = 5
MAX_ROBOTS = 256
MAX_DUALS = 4096          # floats in one vector (a whole fleet's mu)
MAX_CIPHERTEXTS = 256     # ciphertexts in one message
MAX_CT_WIDTH = 2048       # bytes: n**2 of an 8192-bit key
MAX_STEP = 2**63 - 1
MAX_ROUND = 65535
MAX_MS = 3_600_000
MAX_TEXT = 256
#: A sealed blob: 12-byte nonce and 16-byte tag around ``width`` bytes (version 5; 4 had
#: ``ceil(width / 2)``: with one key per robot the sender knows its randomness mod ``n^2`` only).
SEALED_OVERHEAD = 28
#: Bytes of one signed key statement (:mod:`pmpc.crypto.key_statement`; ~0.9 KB at 2048 bits).
MAX_KEY_STATEMENT = 4096
MAX_KEY_EPOCH = 2**31 - 1
STATUSES = ("ok", "cut", "late", "degraded")
#: What a robot says it drives this period (its supervisor's mode): the joint
#: plan, its AUTOTRAC fallback, or a stop (version 3).
DRIVE_MODES = ("pmpc", "fallback", "brake")
#: What the coordinator relays per robot: a drive mode, or ``absent`` for a
#: robot that did not contribute to the step.
RELAYED_MODES = DRIVE_MODES + ("absent",)

_IDENT = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
_CODE = re.compile(r"[a-z][a-z0-9_]{0,31}")
_TEXT = re.compile(r"[\x20-\x7e]*")


# --------------------------------------------------------------------------- errors

class ProtocolError(Exception):
    """Base of all protocol errors; ``error_code`` is the hint for an :class:`Error` reply."""

    def __init__(self, message: str, error_code: str = "malformed") -> None:
        super().__init__(message)
        self.error_code = error_code


class LocalProtocolError(ProtocolError):
    """This side tried something the protocol forbids (bad field, wrong state)."""


class RemoteProtocolError(ProtocolError):
    """The peer sent something the protocol forbids."""


# --------------------------------------------------------------------------- field checkers

Checker = Callable[[Any, str, Any], Any]


def _fail(name: str, reason: str) -> LocalProtocolError:
    return LocalProtocolError(f"field {name}: {reason}", "invalid_field")


def _ident(value: Any, name: str, _msg: Any) -> str:
    if type(value) is str and value in _IDENTS_SEEN:  # a fleet's few ids recur in every message
        return value
    if not isinstance(value, str) or not _IDENT.fullmatch(value):
        raise _fail(name, "must be 1-64 characters of [A-Za-z0-9._-], starting alphanumeric")
    if type(value) is str and len(_IDENTS_SEEN) < _IDENTS_KEPT:
        _IDENTS_SEEN.add(value)
    return value


#: Identifiers that passed :func:`_ident` (bounded: a peer cannot grow it past this).
_IDENTS_SEEN: set[str] = set()
_IDENTS_KEPT = 4096


def _code(value: Any, name: str, _msg: Any) -> str:
    if not isinstance(value, str) or not _CODE.fullmatch(value):
        raise _fail(name, "must be a lower-case identifier of at most 32 characters")
    return value


def _text(value: Any, name: str, _msg: Any) -> str:
    if not isinstance(value, str) or len(value) > MAX_TEXT or not _TEXT.fullmatch(value):
        raise _fail(name, f"must be printable ASCII of at most {MAX_TEXT} characters")
    return value


def _uint(lo: int, hi: int) -> Checker:
    def check(value: Any, name: str, _msg: Any) -> int:
        if type(value) is not int or not lo <= value <= hi:
            raise _fail(name, f"must be an integer in [{lo}, {hi}]")
        return value
    return check


def _float(value: Any, name: str, _msg: Any) -> float:
    if type(value) not in (int, float):
        raise _fail(name, "must be a finite number")
    try:
        number = float(value)
    except OverflowError:
        raise _fail(name, "must be a finite number") from None
    if not math.isfinite(number):
        raise _fail(name, "must be a finite number")
    return number


def _floats(value: Any, name: str, msg: Any) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) > MAX_DUALS:
        raise _fail(name, f"must be a list of at most {MAX_DUALS} finite numbers")
    # Fast path, the same verdict: every item a float and their sum finite means none is
    # inf or nan (either would make the sum inf or nan). A sum that overflows, or any
    # other type, takes the item-by-item check.
    if _FLOAT_ONLY.issuperset(map(type, value)) and math.isfinite(sum(value)):
        return tuple(value)
    return tuple(_float(v, name, msg) for v in value)


_FLOAT_ONLY = frozenset((float,))


def _counts(value: Any, name: str, msg: Any) -> tuple[int, ...]:
    if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= MAX_ROBOTS:
        raise _fail(name, f"must be a list of 1-{MAX_ROBOTS} integers")
    return tuple(_uint(0, MAX_DUALS)(v, name, msg) for v in value)


def _bool(value: Any, name: str, _msg: Any) -> bool:
    if type(value) is not bool:
        raise _fail(name, "must be true or false")
    return value


def _fingerprint(value: Any, name: str, _msg: Any) -> bytes:
    if type(value) is not bytes or len(value) != 32:
        raise _fail(name, "must be 32 bytes (SHA-256)")
    return value


def _status(value: Any, name: str, _msg: Any) -> str:
    if value not in STATUSES or type(value) is not str:
        raise _fail(name, f"must be one of {', '.join(STATUSES)}")
    return value


def _drive_mode(value: Any, name: str, _msg: Any) -> str:
    if type(value) is not str or value not in DRIVE_MODES:
        raise _fail(name, f"must be one of {', '.join(DRIVE_MODES)}")
    return value


def _relayed_modes(value: Any, name: str, _msg: Any) -> tuple[str, ...]:
    if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= MAX_ROBOTS:
        raise _fail(name, f"must be a list of 1-{MAX_ROBOTS} modes")
    for v in value:
        if type(v) is not str or v not in RELAYED_MODES:
            raise _fail(name, f"every mode must be one of {', '.join(RELAYED_MODES)}")
    return tuple(value)


def _ciphertexts(value: Any, name: str, msg: Any) -> tuple[int, ...]:
    """Integers that fit the message's width; the crypto layer checks the rest."""
    if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= MAX_CIPHERTEXTS:
        raise _fail(name, f"must be a list of 1-{MAX_CIPHERTEXTS} ciphertexts")
    bound = 1 << (8 * msg.width)
    for c in value:
        if type(c) is not int or not 0 <= c < bound:
            raise _fail(name, f"every ciphertext must be an integer of at most {msg.width} bytes")
    return tuple(value)


def sealed_blob_size(width: int) -> int:
    """Bytes of one sealed blob for ciphertext width ``width`` (540 for a 2048-bit key)."""
    return SEALED_OVERHEAD + width


def _key_statements(value: Any, name: str, _msg: Any) -> tuple[bytes, ...]:
    """Opaque signed key statements (the robot verifies them against its fleet CA)."""
    if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= MAX_ROBOTS:
        raise _fail(name, f"must be a list of 1-{MAX_ROBOTS} key statements")
    for blob in value:
        if type(blob) is not bytes or not 1 <= len(blob) <= MAX_KEY_STATEMENT:
            raise _fail(name, f"every key statement must be 1-{MAX_KEY_STATEMENT} bytes")
    return tuple(value)


def _blobs(value: Any, name: str, msg: Any) -> tuple[bytes, ...]:
    """Opaque sealed blobs: each empty or exactly :func:`sealed_blob_size` of the message's width."""
    if not isinstance(value, (list, tuple)) or len(value) > MAX_CIPHERTEXTS:
        raise _fail(name, f"must be a list of at most {MAX_CIPHERTEXTS} byte strings")
    size = sealed_blob_size(msg.width)
    for blob in value:
        if type(blob) is not bytes or len(blob) not in (0, size):
            raise _fail(name, f"every sealed blob must be empty or exactly {size} bytes")
    return tuple(value)


def _contribution_blobs(value: Any, name: str, msg: Any) -> tuple[bytes, ...]:
    """One blob per ciphertext (``None``, the constructor's default: all empty)."""
    if value is None:
        return (b"",) * len(msg.ciphertexts)
    blobs = _blobs(value, name, msg)
    if len(blobs) != len(msg.ciphertexts):
        raise _fail(name, "must have one entry per ciphertext")
    return blobs


_STEP = _uint(0, MAX_STEP)
_ROUND = _uint(1, MAX_ROUND)
_MS = _uint(0, MAX_MS)
_WIDTH = _uint(1, MAX_CT_WIDTH)
_EPOCH = _uint(0, MAX_KEY_EPOCH)


# --------------------------------------------------------------------------- messages

class Message:
    """Base of wire messages: validates every field listed in ``_SPEC`` when built."""

    __slots__ = ()
    TYPE: ClassVar[int]
    _SPEC: ClassVar[tuple[tuple[str, Checker], ...]]
    _NAMES: ClassVar[tuple[str, ...]]

    # Each message type's __init__ is generated from its _SPEC (_checked_init): every
    # field is checked, and stored in its checked form, before the message exists.

    def _cross_check(self) -> None:
        """Rules between fields; the default has none."""


def _checked_init(cls: type, spec: tuple[tuple[str, Checker], ...]) -> Callable[..., None]:
    """The ``__init__`` of one message type: set and check each field, in ``spec`` order.

    Why generated: every message is built twice per hop (by the sender, and
    by the receiver's decoder), tens of times per control step and fleet, and
    a frozen dataclass's own ``__init__`` followed by a checking loop cost
    about as much again as the checks. This sets each field once, after its
    check, with the same checks in the same order and the same errors; a
    check may read the fields before it (a ciphertext's bound reads
    ``width``), which are set by then. Keyword-only, with the class's
    defaults, like the dataclass's. Field names are the class's own
    identifiers (checked here).
    """
    names = [name for name, _ in spec]
    if set(names) != set(cls.__annotations__) or len(set(names)) != len(names):
        raise TypeError(f"{cls.__name__}: _SPEC must list each field once")
    env: dict[str, Any] = {"_set": object.__setattr__}
    params, body = [], []
    for i, (name, check) in enumerate(spec):
        if not name.isidentifier() or name == "self":
            raise ValueError(f"field name {name!r} is not an identifier")
        env[f"_check{i}"] = check
        if name in cls.__dict__:
            env[f"_default{i}"] = cls.__dict__[name]
            params.append(f"{name}=_default{i}")
        else:
            params.append(name)
        body.append(f"    _set(self, {name!r}, _check{i}({name}, {name!r}, self))")
    src = f"def __init__(self, *, {', '.join(params)}):\n" + "\n".join(body) + "\n    self._cross_check()\n"
    exec(src, env)  # noqa: S102 - generated from this module's own field lists
    return env["__init__"]


def _message(type_id: int, spec: tuple[tuple[str, Checker], ...]):  # type: ignore[no-untyped-def]
    def wrap(cls):  # type: ignore[no-untyped-def]
        cls.TYPE = type_id
        cls._SPEC = spec
        cls._NAMES = tuple(name for name, _ in spec)
        cls.__init__ = _checked_init(cls, spec)
        return dataclass(frozen=True, slots=True, kw_only=True, init=False)(cls)
    return wrap


@_message(1, (("fleet_id", _ident), ("robot", _ident), ("key_fingerprint", _fingerprint),
              ("protocol_version", _uint(0, 65535))))
class Join(Message):
    """Robot -> coordinator, first message. ``robot`` is a claim; TLS decides identity."""

    fleet_id: str
    robot: str
    key_fingerprint: bytes
    protocol_version: int = PROTOCOL_VERSION


@_message(2, (("fleet_id", _ident), ("robot_index", _uint(0, MAX_ROBOTS - 1)),
              ("slot_counts", _counts), ("ciphertext_width", _WIDTH),
              ("ciphertexts_per_contribution", _uint(1, MAX_CIPHERTEXTS)),
              ("step_period_ms", _uint(1, MAX_MS)), ("step_budget_ms", _MS),
              ("max_iter_per_step", _uint(0, MAX_ROUND)), ("next_step", _STEP),
              ("keys", _key_statements), ("key_epoch", _EPOCH)))
class Welcome(Message):
    """Coordinator -> robot: the robot's index and the public slot layout.

    ``slot_counts[i]`` is the number of duals robot i owns (its ``mu_i``
    length); ``max_iter_per_step`` 0 means no iteration budget. ``keys``
    (version 5): the fleet owner's signed statements of the current public
    keys of the robots this one exchanges ciphertexts or sealed blobs with
    (itself included); ``key_epoch``: the fleet's key-set version they belong to.
    """

    fleet_id: str
    robot_index: int
    slot_counts: tuple[int, ...]
    ciphertext_width: int
    ciphertexts_per_contribution: int
    step_period_ms: int
    step_budget_ms: int
    max_iter_per_step: int
    next_step: int
    keys: tuple[bytes, ...]
    key_epoch: int = 0

    def _cross_check(self) -> None:
        if self.robot_index >= len(self.slot_counts):
            raise _fail("robot_index", "must be below the number of robots (len(slot_counts))")
        if sum(self.slot_counts) > MAX_DUALS:
            raise _fail("slot_counts", f"more than {MAX_DUALS} duals in total")


@_message(3, (("fleet_id", _ident), ("step", _STEP), ("width", _WIDTH),
              ("ciphertexts", _ciphertexts), ("mode", _drive_mode), ("sealed", _contribution_blobs),
              ("key_epoch", _EPOCH)))
class Contribution(Message):
    """Robot -> coordinator: fresh encryption(s) of the robot's share of ``eta c_mu``,
    and what the robot drives this period (``mode``, public: the others must
    know whether its motion follows the joint plan).

    ``sealed`` (version 4): one opaque blob per ciphertext, the
    contribution's randomness sealed for the owner of its block (empty for
    the sender's own blocks); the coordinator relays them in round 1.
    ``key_epoch`` (version 5): the key set the ciphertexts are under (each
    under its block owner's key), so a contribution that crossed a re-key
    on the wire is dropped as stale instead of refused.
    """

    fleet_id: str
    step: int
    width: int
    ciphertexts: tuple[int, ...]
    mode: str = "pmpc"
    sealed: tuple[bytes, ...] | None = None
    key_epoch: int = 0


@_message(4, (("fleet_id", _ident), ("step", _STEP), ("round", _ROUND), ("width", _WIDTH),
              ("ciphertexts", _ciphertexts), ("y", _floats), ("deadline_ms", _MS), ("sealed", _blobs)))
class RoundRequest(Message):
    """Coordinator -> robot: ``[[mu~_i]]`` of one round.

    ``y`` is the whole public point the round was evaluated at (public
    anyway): the robot needs its own slice for the stop test and the
    restart partial, and the entries of its blocks' columns to check and
    decrypt the result by tracking its randomness (version 2; version 1 sent
    the robot's slice only). ``deadline_ms`` is the time left in the step
    when the request was sent. ``sealed`` (version 4, round 1 only): the
    blobs the other contributors to the robot's blocks sealed for it, as
    relayed from their contributions.
    """

    fleet_id: str
    step: int
    round: int
    width: int
    ciphertexts: tuple[int, ...]
    y: tuple[float, ...]
    deadline_ms: int
    sealed: tuple[bytes, ...] = ()

    def _cross_check(self) -> None:
        if self.round != 1 and self.sealed:
            raise _fail("sealed", "only round 1 carries sealed blobs")


@_message(5, (("fleet_id", _ident), ("step", _STEP), ("round", _ROUND), ("mu_plus", _floats),
              ("s", _float), ("converged", _bool)))
class RoundAnswer(Message):
    """Robot -> coordinator: projected ``mu_plus_i`` (public), restart partial ``s_i``, stop flag."""

    fleet_id: str
    step: int
    round: int
    mu_plus: tuple[float, ...]
    s: float
    converged: bool


@_message(6, (("fleet_id", _ident), ("step", _STEP), ("mu", _floats), ("rounds", _uint(0, MAX_ROUND)),
              ("status", _status), ("reason", _text), ("modes", _relayed_modes)))
class StepResult(Message):
    """Coordinator -> robot: the step's final (public) ``mu``, how the step ended, and
    every robot's mode as its contribution stated it (``absent``: none came)."""

    fleet_id: str
    step: int
    mu: tuple[float, ...]
    rounds: int
    status: str
    reason: str = ""
    modes: tuple[str, ...] = ("pmpc",)


@_message(7, (("code", _code), ("message", _text)))
class Error(Message):
    """Either direction: the sender gives up on the connection, and says why."""

    code: str
    message: str = ""


@_message(8, (("reason", _text),))
class Bye(Message):
    """Either direction: orderly end of the conversation."""

    reason: str = ""


@_message(9, (("fleet_id", _ident), ("keys", _key_statements), ("key_epoch", _EPOCH)))
class KeyUpdate(Message):
    """Coordinator -> robot, at any time after Welcome (version 5): a robot was re-keyed.

    ``keys``: the new signed statements of the robots this one exchanges
    ciphertexts with; ``key_epoch`` must grow. The robot verifies every
    statement against its fleet CA before it uses a key.
    """

    fleet_id: str
    keys: tuple[bytes, ...]
    key_epoch: int


MESSAGE_TYPES: dict[int, type[Message]] = {
    cls.TYPE: cls for cls in (Join, Welcome, Contribution, RoundRequest, RoundAnswer, StepResult, Error, Bye,
                              KeyUpdate)
}


@dataclass(frozen=True, slots=True)
class Late:
    """Event (not a wire message): an answer or contribution for a step that this
    side had already closed when the peer sent it: the two crossed on the wire.
    It is harmless and is reported so the service can count it."""

    message: Union[Contribution, RoundAnswer]


class Sentinel(enum.Enum):
    """Non-message results of :meth:`next_event`."""

    NEED_DATA = "NEED_DATA"
    CONNECTION_CLOSED = "CONNECTION_CLOSED"


NEED_DATA = Sentinel.NEED_DATA
CONNECTION_CLOSED = Sentinel.CONNECTION_CLOSED

Event = Union[Message, Late, Sentinel]


# --------------------------------------------------------------------------- codec

def ciphertext_width(n: int) -> int:
    """Wire width in bytes of a ciphertext modulo ``n**2``."""
    return ((n * n).bit_length() + 7) // 8


def _to_wire(msg: Message, name: str) -> Any:
    value = getattr(msg, name)
    if name == "ciphertexts":
        return [c.to_bytes(msg.width, "big") for c in value]  # type: ignore[attr-defined]
    if isinstance(value, tuple):
        return list(value)
    return value


def encode_message(msg: Message) -> bytes:
    """The msgpack body ``[version, type, fields...]`` of ``msg`` (no length prefix).

    The body of the last message encoded is kept: the coordinator sends one
    StepResult object to every robot of a fleet, and messages are frozen, so
    the same object always has the same body.
    """
    if not isinstance(msg, Message):
        raise LocalProtocolError(f"not a protocol message: {type(msg).__name__}", "invalid_field")
    last_msg, last_body = _last_encoded[0]   # one tuple, read at once: safe between threads
    if last_msg is msg:
        return last_body
    fields = [_to_wire(msg, name) for name in msg._NAMES]
    body = msgpack.packb([PROTOCOL_VERSION, msg.TYPE, *fields], use_bin_type=True)
    _last_encoded[0] = (msg, body)
    return body


_last_encoded: list[tuple[Any, bytes]] = [(None, b"")]   # (message object, its body)


_UNPACK_ERRORS = (ValueError, TypeError, OverflowError, RecursionError, msgpack.UnpackException)


def _unpack(body: bytes) -> list[Any]:
    try:
        obj = msgpack.unpackb(body, raw=False, use_list=True, strict_map_key=True,
                              max_ext_len=0, max_map_len=0)
    except _UNPACK_ERRORS as exc:
        raise RemoteProtocolError(f"body is not valid msgpack ({type(exc).__name__})", "malformed") from None
    if not isinstance(obj, list) or len(obj) < 2:
        raise RemoteProtocolError("body must be an array [version, type, fields...]", "malformed")
    return obj


def _cts_from_wire(raw: Any, width: Any) -> Any:
    """Wire ciphertexts -> ints, checking only that each has exactly ``width`` bytes."""
    if type(width) is not int or not isinstance(raw, list):
        return raw  # the constructor reports the bad field
    for item in raw:
        if type(item) is not bytes or len(item) != width:
            raise RemoteProtocolError(f"every ciphertext must be exactly {width} bytes", "invalid_field")
    return [int.from_bytes(item, "big") for item in raw]


def decode_message(body: bytes) -> Message:
    """Parse one frame body; any defect raises :class:`RemoteProtocolError`."""
    obj = _unpack(body)
    version, type_id, fields = obj[0], obj[1], obj[2:]
    if version != PROTOCOL_VERSION or type(version) is not int:
        raise RemoteProtocolError(f"protocol version {version!r} is not {PROTOCOL_VERSION}", "version")
    cls = MESSAGE_TYPES.get(type_id) if type(type_id) is int else None
    if cls is None:
        raise RemoteProtocolError(f"unknown message type {type_id!r}", "unknown_type")
    if len(fields) != len(cls._SPEC):
        raise RemoteProtocolError(
            f"{cls.__name__} needs {len(cls._SPEC)} fields, got {len(fields)}", "malformed")
    if None in fields:  # nil is no field's kind (and would mean a default)
        raise RemoteProtocolError(f"{cls.__name__}: a field is nil", "invalid_field")
    kwargs = dict(zip(cls._NAMES, fields))
    if "ciphertexts" in kwargs:
        kwargs["ciphertexts"] = _cts_from_wire(kwargs["ciphertexts"], kwargs["width"])
    try:
        return cls(**kwargs)
    except LocalProtocolError as exc:
        raise RemoteProtocolError(f"{cls.__name__}: {exc}", exc.error_code) from None


def error_frame(exc: ProtocolError | str, message: str = "") -> bytes:
    """A framed :class:`Error` built outside any state machine, to tell a peer
    why it is being dropped (e.g. after :class:`RemoteProtocolError`)."""
    if isinstance(exc, ProtocolError):
        code, text = exc.error_code, str(exc)
    else:
        code, text = exc, message
    text = "".join(ch if " " <= ch <= "~" else "?" for ch in text)[:MAX_TEXT]
    code = code if _CODE.fullmatch(code) else "error"
    return encode_frame(encode_message(Error(code=code, message=text)))


# --------------------------------------------------------------------------- state machine

class Role(enum.Enum):
    """Who sent a message."""

    ROBOT = "robot"
    COORDINATOR = "coordinator"
    # Members are singletons compared by identity: hash them by identity too, in C
    # (Enum's own hash is a Python call, and every message looks up its transition).
    __hash__ = object.__hash__


class State(enum.Enum):
    """The conversation's state, as one side sees it."""

    IDLE = "IDLE"            # nothing yet: the robot must Join
    JOINING = "JOINING"      # Join seen, Welcome pending
    READY = "READY"          # between steps: the robot contributes next
    IN_STEP = "IN_STEP"      # contribution in; rounds or the result follow
    IN_ROUND = "IN_ROUND"    # a RoundRequest is waiting for its RoundAnswer
    CLOSED = "CLOSED"        # Bye, Error or end of stream
    ERROR = "ERROR"          # a protocol violation; nothing more is accepted
    __hash__ = object.__hash__  # as Role's


R, C, S = Role.ROBOT, Role.COORDINATOR, State

#: (sender role, state, message type) -> next state. Anything absent is refused.
TRANSITIONS: dict[tuple[Role, State, type[Message]], State] = {
    (R, S.IDLE, Join): S.JOINING,
    (C, S.JOINING, Welcome): S.READY,
    (R, S.READY, Contribution): S.IN_STEP,
    (C, S.IN_STEP, RoundRequest): S.IN_ROUND,
    (R, S.IN_ROUND, RoundAnswer): S.IN_STEP,
    (C, S.IN_STEP, StepResult): S.READY,
    (C, S.IN_ROUND, StepResult): S.READY,   # cut by the deadline while the robot works
    (C, S.READY, StepResult): S.READY,      # step closed without this robot (degraded)
    (R, S.READY, RoundAnswer): S.READY,     # only as Late (guard decides)
    (C, S.READY, KeyUpdate): S.READY,       # a re-key: between steps or during one
    (C, S.IN_STEP, KeyUpdate): S.IN_STEP,
    (C, S.IN_ROUND, KeyUpdate): S.IN_ROUND,
}
for _role in Role:
    for _state in (S.IDLE, S.JOINING, S.READY, S.IN_STEP, S.IN_ROUND):
        TRANSITIONS[(_role, _state, Bye)] = S.CLOSED
        TRANSITIONS[(_role, _state, Error)] = S.CLOSED
del _role, _state


class _Conversation:
    """Ordering facts both sides track; guards read and update them."""

    def __init__(self) -> None:
        self.state = State.IDLE
        self.join: Join | None = None
        self.welcome: Welcome | None = None
        self.step: int | None = None        # step in progress
        self.round = 0                      # last round requested in this step
        self.pending: int | None = None     # round awaiting its answer
        self.closed = -1                    # last closed step
        self.late_contribution = False      # closed step may still get a (late) contribution
        self.late_round: int | None = None  # closed step may still get this round's answer
        self.key_epoch = 0                  # key set in force (Welcome, then KeyUpdates)

    def apply(self, role: Role, msg: Message) -> Late | None:
        """Check ``msg`` from ``role`` against the table and guards; update state."""
        key = (role, self.state, type(msg))
        if key not in TRANSITIONS:
            raise LocalProtocolError(
                f"{type(msg).__name__} from the {role.value} is not allowed in state {self.state.value}",
                "closed" if self.state is State.CLOSED else "unexpected")
        guard = _GUARDS.get(type(msg))
        late = guard(self, msg) if guard else False
        if late:
            return Late(msg)  # type: ignore[arg-type]
        self.state = TRANSITIONS[key]
        return None

    # -- guards: return True for a harmless late message, raise on a violation

    def _fleet(self, msg: Any) -> None:
        assert self.join is not None  # the table only lets fleet messages in after Join
        if msg.fleet_id != self.join.fleet_id:
            raise LocalProtocolError(f"fleet id {msg.fleet_id!r} is not {self.join.fleet_id!r}", "bad_fleet")

    def _join(self, msg: Join) -> bool:
        if msg.protocol_version != PROTOCOL_VERSION:
            raise LocalProtocolError(f"protocol version {msg.protocol_version} is not {PROTOCOL_VERSION}", "version")
        self.join = msg
        return False

    def _welcome(self, msg: Welcome) -> bool:
        self._fleet(msg)
        self.welcome = msg
        self.closed = msg.next_step - 1
        self.key_epoch = msg.key_epoch
        return False

    def _key_update(self, msg: KeyUpdate) -> bool:
        self._fleet(msg)
        if msg.key_epoch <= self.key_epoch:
            raise LocalProtocolError(f"key epoch {msg.key_epoch} is not after {self.key_epoch}", "replay")
        self.key_epoch = msg.key_epoch
        return False

    def _width(self, msg: Contribution | RoundRequest) -> None:
        assert self.welcome is not None
        if msg.width != self.welcome.ciphertext_width:
            raise LocalProtocolError(
                f"ciphertext width {msg.width} is not {self.welcome.ciphertext_width}", "invalid_field")

    def _contribution(self, msg: Contribution) -> bool:
        self._fleet(msg)
        self._width(msg)
        assert self.welcome is not None
        if len(msg.ciphertexts) != self.welcome.ciphertexts_per_contribution:
            raise LocalProtocolError(
                f"{len(msg.ciphertexts)} ciphertexts, expected {self.welcome.ciphertexts_per_contribution}",
                "invalid_field")
        if msg.step == self.closed and self.late_contribution:
            self.late_contribution = False
            return True
        if msg.step <= self.closed:
            raise LocalProtocolError(f"step {msg.step} is not after step {self.closed}", "replay")
        self.step, self.round, self.pending = msg.step, 0, None
        return False

    def _current_step(self, msg: Any) -> None:
        if msg.step != self.step:
            code = "replay" if self.step is not None and msg.step < self.step else "out_of_order"
            raise LocalProtocolError(f"step {msg.step} is not the current step {self.step}", code)

    def _request(self, msg: RoundRequest) -> bool:
        self._fleet(msg)
        self._width(msg)
        self._current_step(msg)
        if msg.round <= self.round:
            raise LocalProtocolError(f"round {msg.round} is not after round {self.round}", "replay")
        self.round = self.pending = msg.round
        return False

    def _answer(self, msg: RoundAnswer) -> bool:
        self._fleet(msg)
        assert self.welcome is not None
        own = self.welcome.slot_counts[self.welcome.robot_index]
        if len(msg.mu_plus) != own:
            raise LocalProtocolError(f"mu_plus has {len(msg.mu_plus)} entries, expected {own}", "invalid_field")
        if self.state is State.READY:
            if msg.step == self.closed and msg.round == self.late_round:
                self.late_round = None
                return True
            raise LocalProtocolError(f"answer for step {msg.step} round {msg.round} is stale", "replay")
        self._current_step(msg)
        if msg.round != self.pending:
            code = "replay" if msg.round < (self.pending or 0) else "out_of_order"
            raise LocalProtocolError(f"answer for round {msg.round}, awaited round {self.pending}", code)
        self.pending = None
        return False

    def _result(self, msg: StepResult) -> bool:
        self._fleet(msg)
        assert self.welcome is not None
        total = sum(self.welcome.slot_counts)
        if len(msg.mu) != total:
            raise LocalProtocolError(f"mu has {len(msg.mu)} entries, expected {total}", "invalid_field")
        if len(msg.modes) != len(self.welcome.slot_counts):
            raise LocalProtocolError(f"modes has {len(msg.modes)} entries, expected one per robot "
                                     f"({len(self.welcome.slot_counts)})", "invalid_field")
        if self.state is State.READY:
            if msg.step <= self.closed:
                raise LocalProtocolError(f"result for step {msg.step} is not after step {self.closed}", "replay")
            self.late_contribution, self.late_round = True, None
        else:
            if self.step is not None and self.closed < msg.step < self.step:
                # A step the robot skipped (it did not contribute) closed while the robot's
                # contribution to a later step was on the wire: harmless, late.
                self.closed = msg.step
                return True
            self._current_step(msg)
            self.late_contribution, self.late_round = False, self.pending
        self.closed, self.step, self.pending = msg.step, None, None
        return False


_GUARDS: dict[type[Message], Callable[[_Conversation, Any], bool]] = {
    Join: _Conversation._join,
    Welcome: _Conversation._welcome,
    Contribution: _Conversation._contribution,
    RoundRequest: _Conversation._request,
    RoundAnswer: _Conversation._answer,
    StepResult: _Conversation._result,
    KeyUpdate: _Conversation._key_update,
}


class _Side:
    """One end of a connection: bytes in, events out; messages in, bytes out."""

    our_role: ClassVar[Role]
    their_role: ClassVar[Role]

    def __init__(self, max_frame: int = MAX_FRAME) -> None:
        self._decoder = FrameDecoder(max_frame)
        self._conv = _Conversation()
        self.max_frame = max_frame

    @property
    def state(self) -> State:
        """The conversation state as this side sees it."""
        return self._conv.state

    @property
    def fleet_id(self) -> str | None:
        """Fleet id from the Join, once seen."""
        return self._conv.join.fleet_id if self._conv.join else None

    @property
    def welcome(self) -> Welcome | None:
        """The Welcome, once seen (slot layout, width, budgets)."""
        return self._conv.welcome

    @property
    def step(self) -> int | None:
        """The step in progress, or None between steps."""
        return self._conv.step

    @property
    def last_closed_step(self) -> int:
        """The last step whose StepResult was seen (-1 before any)."""
        return self._conv.closed

    def receive_data(self, data: bytes) -> None:
        """Buffer bytes from the peer (``b""`` = end of stream). Only buffers."""
        self._decoder.feed(bytes(data))

    def next_event(self) -> Event:
        """The next message, a :class:`Late` event, NEED_DATA or CONNECTION_CLOSED."""
        if self._conv.state is State.ERROR:
            raise RemoteProtocolError("connection is in ERROR state", "closed")
        try:
            body = self._decoder.next_body()
            if body is None:
                return self._no_body()
            msg = decode_message(body)
            return self._conv.apply(self.their_role, msg) or msg
        except (FrameError, ProtocolError) as exc:
            self._conv.state = State.ERROR
            raise RemoteProtocolError(str(exc), exc.error_code) from None

    def _no_body(self) -> Event:
        if not self._decoder.eof:
            return NEED_DATA
        self._conv.state = State.CLOSED
        return CONNECTION_CLOSED

    def send(self, msg: Message) -> bytes:
        """Frame ``msg`` after checking this side may send it now."""
        if self._conv.state is State.ERROR:
            raise LocalProtocolError("connection is in ERROR state", "closed")
        try:
            body = encode_message(msg)
            frame = encode_frame(body, self.max_frame)
            self._conv.apply(self.our_role, msg)  # a Late send is legal: the peer drops it
        except FrameError as exc:
            self._conv.state = State.ERROR
            raise LocalProtocolError(str(exc), exc.error_code) from None
        except LocalProtocolError:
            self._conv.state = State.ERROR
            raise
        return frame


class RobotSide(_Side):
    """The robot's end: sends Join, Contribution, RoundAnswer; receives the rest."""

    our_role = Role.ROBOT
    their_role = Role.COORDINATOR


class CoordinatorSide(_Side):
    """The coordinator's end of one robot connection."""

    our_role = Role.COORDINATOR
    their_role = Role.ROBOT
