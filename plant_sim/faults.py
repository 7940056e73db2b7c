"""Sensor and serial fault injection in the simulator, driven by a schedule.

Why here: a fault must look to the onboard stack exactly as it would on a
robot, so it is injected where the real one happens, below the rosserial
link: in the messages a board publishes (a range sensor stuck or frozen,
encoder glitches) and in the bytes on its pty (garbage, bad checksums, a
board that goes silent, the serial device unplugged and plugged back in).
The onboard stack is never told.

A schedule is a small JSON or YAML file (JSON is YAML)::

    faults:
      - {t: 5.0, robot: r3, kind: range_failed, duration: 2.0, sensor: fl}
      - {t: 9.0, robot: r2, kind: serial_garbage, duration: 1.0, rate: 0.5}

``t`` and ``duration`` are simulated seconds. Kinds (:data:`KINDS`):

- ``range_failed`` / ``range_no_target``: the sensor (``sensor``: fl, fr,
  rl, rr or ``front`` for fl and fr) reads -1 (failed read) / its no-target
  code (8.19 m) at every publication;
- ``range_frozen``: the sensor repeats its last reading before the fault;
- ``encoder_glitch``: each ``joint_states`` message, with probability
  ``rate`` (default 0.3), has one wheel angle off by ``magnitude`` rad
  (default 1.0; a single bad reading, the next one is right again);
- ``serial_garbage``: each write to the pty, with probability ``rate``
  (default 0.5), gets 1..``size`` (default 32) random bytes inserted at a
  random position (inside a frame, too);
- ``serial_bad_checksum``: each frame written, with probability ``rate``
  (default 0.2), has its checksum byte inverted;
- ``board_silent``: nothing at all leaves the board (a firmware hang),
  though it still obeys ``cmd_vel``;
- ``pty_reopen``: the pty disappears (device unplugged: the host gets an I/O
  error, the link path is gone) and a fresh pty appears at the same link
  path ``duration`` later;
- ``board_reset``: the board reboots at ``t`` (as the micro-ROS firmware
  does when its agent goes silent): it starts again from its boot, and the
  host must take up the new session (``duration`` is not used).

Everything random comes from one generator seeded by the schedule's
``seed`` (default 0), so a faulty run is as repeatable as a clean one.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from pmpc.wire import ros_msgs as rm

__all__ = ["KINDS", "Fault", "FaultError", "load_schedule", "parse_schedule", "FaultInjector"]

KINDS = ("range_failed", "range_no_target", "range_frozen", "encoder_glitch", "serial_garbage",
         "serial_bad_checksum", "board_silent", "pty_reopen", "board_reset")
_SENSORS = {"fl": ("fl",), "fr": ("fr",), "rl": ("rl",), "rr": ("rr",), "front": ("fl", "fr")}
_DEFAULTS = {"rate": {"encoder_glitch": 0.3, "serial_garbage": 0.5, "serial_bad_checksum": 0.2},
             "magnitude": 1.0, "size": 32}
_KEYS = {"t", "robot", "kind", "duration", "sensor", "rate", "magnitude", "size"}


class FaultError(ValueError):
    """A schedule that cannot be run (one clear line: where and what)."""


@dataclass(frozen=True)
class Fault:
    """One scheduled fault (see the module docstring for the kinds and their parameters)."""

    t_s: float
    robot: str
    kind: str
    duration_s: float
    sensor: str = "fl"
    rate: float = 1.0
    magnitude: float = 1.0
    size: int = 32

    @property
    def end_s(self) -> float:
        return self.t_s + self.duration_s

    @property
    def sensors(self) -> tuple[str, ...]:
        return _SENSORS[self.sensor]


def _number(entry: dict, key: str, where: str, default: float | None = None) -> float:
    value = entry.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FaultError(f"{where}: {key} must be a finite number, got {value!r}")
    return float(value)


def _fault(entry: Any, where: str, robots: Sequence[str] | None) -> Fault:
    if not isinstance(entry, dict):
        raise FaultError(f"{where}: must be a mapping with t, robot, kind, duration")
    unknown = sorted(set(map(str, entry)) - _KEYS)
    if unknown:
        raise FaultError(f"{where}: unknown key(s) {', '.join(unknown)}")
    kind = entry.get("kind")
    if kind not in KINDS:
        raise FaultError(f"{where}: kind must be one of {', '.join(KINDS)}, got {kind!r}")
    robot = entry.get("robot")
    if not isinstance(robot, str) or (robots is not None and robot not in robots):
        raise FaultError(f"{where}: robot {robot!r} is not in the fleet")
    t, duration = _number(entry, "t", where), _number(entry, "duration", where)
    if t < 0 or duration <= 0:
        raise FaultError(f"{where}: need t >= 0 and duration > 0")
    sensor = entry.get("sensor", "fl")
    if sensor not in _SENSORS:
        raise FaultError(f"{where}: sensor must be one of {', '.join(_SENSORS)}, got {sensor!r}")
    rate = _number(entry, "rate", where, _DEFAULTS["rate"].get(kind, 1.0))
    magnitude = _number(entry, "magnitude", where, _DEFAULTS["magnitude"])
    size = _number(entry, "size", where, _DEFAULTS["size"])
    if not 0 <= rate <= 1 or not 1 <= size <= 4096 or size != int(size):
        raise FaultError(f"{where}: need 0 <= rate <= 1 and size a whole number 1..4096")
    return Fault(t, robot, kind, duration, sensor, rate, magnitude, int(size))


def parse_schedule(doc: Any, robots: Sequence[str] | None = None, where: str = "faults") -> tuple[list[Fault], int]:
    """``(faults sorted by t, seed)`` from a loaded document; :class:`FaultError` on anything wrong."""
    if not isinstance(doc, dict) or not isinstance(doc.get("faults"), list):
        raise FaultError(f"{where}: must be a mapping with a list 'faults'")
    extra = sorted(set(map(str, doc)) - {"faults", "seed"})
    if extra:
        raise FaultError(f"{where}: unknown key(s) {', '.join(extra)}")
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise FaultError(f"{where}: seed must be a non-negative integer")
    faults = [_fault(e, f"{where}: faults[{i}]", robots) for i, e in enumerate(doc["faults"])]
    return sorted(faults, key=lambda f: f.t_s), seed


def load_schedule(path: str | Path, robots: Sequence[str] | None = None) -> tuple[list[Fault], int]:
    """Read a schedule file (JSON or YAML, safe loader, size-capped)."""
    import yaml

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise FaultError(f"{p}: cannot read: {exc}") from None
    if len(text) > 1 << 20:
        raise FaultError(f"{p}: larger than 1 MiB")
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise FaultError(f"{p}: not JSON/YAML: {str(exc).splitlines()[0]}") from None
    return parse_schedule(doc, robots, str(p))


def _frame_ends(data: bytes) -> list[int]:
    """Index of the checksum byte of every whole rosserial frame in ``data`` (sync ff fe)."""
    out, i, n = [], 0, len(data)
    while i + 7 <= n:
        if data[i] != 0xFF or data[i + 1] != 0xFE:
            i += 1
            continue
        end = i + 7 + (data[i + 2] | data[i + 3] << 8)
        if end >= n:
            break
        out.append(end)
        i = end + 1
    return out


@dataclass
class _BoardFaults:
    """The faults active on one board right now, and what they remember."""

    active: list[Fault] = field(default_factory=list)
    frozen: dict[str, float] = field(default_factory=dict)
    last_range: dict[str, float] = field(default_factory=dict)

    def of(self, *kinds: str) -> list[Fault]:
        return [f for f in self.active if f.kind in kinds]


class FaultInjector:
    """Applies a schedule to a :class:`plant_sim.runner.Simulator` (see the module docstring).

    ``attach`` wraps each board's ``send`` and installs its message hook;
    ``tick(t_ms)`` (the runner calls it before each firmware loop) starts and
    ends faults; ``reopen_link(name)`` is how a ``pty_reopen`` is carried out
    (the simulator supplies it, since it owns the ptys and their loop).
    """

    def __init__(self, faults: Sequence[Fault], seed: int = 0,
                 record: Callable[..., None] = lambda **kw: None) -> None:
        self.pending = sorted(faults, key=lambda f: f.t_s)
        self.rng = np.random.default_rng(seed)
        self.record = record
        self.state: dict[str, _BoardFaults] = {}
        self.close_link: Callable[[str], None] = lambda name: None
        self.open_link: Callable[[str], None] = lambda name: None
        self.reset_board: Callable[[str], None] = lambda name: None
        self.injected = 0

    def attach(self, boards: Sequence[Any]) -> None:
        for board in boards:
            st = self.state.setdefault(board.name, _BoardFaults())
            inner = board.send
            board.send = lambda data, _st=st, _inner=inner: self._send(_st, _inner, data)
            board.message_hook = lambda t_ms, due, _st=st: self._messages(_st, due)

    # -- schedule ------------------------------------------------------------
    def tick(self, t_ms: int) -> None:
        """Start the faults due at ``t_ms``, end the ones whose time is over."""
        t = t_ms / 1000.0 + 1e-9
        for name, st in self.state.items():
            for f in [f for f in st.active if f.end_s <= t]:
                st.active.remove(f)
                self._end(name, st, f)
        while self.pending and self.pending[0].t_s <= t:
            f = self.pending.pop(0)
            st = self.state.get(f.robot)
            if st is None:
                continue
            st.active.append(f)
            self._start(f.robot, st, f)

    def _start(self, name: str, st: _BoardFaults, f: Fault) -> None:
        self.record(robot=name, what="fault_start", detail=f"{f.kind} {f.sensor if 'range' in f.kind else ''}".strip())
        if f.kind == "range_frozen":
            for s in f.sensors:
                st.frozen[s] = st.last_range.get(s, rm.Range().range)
        elif f.kind == "pty_reopen":
            self.close_link(name)
        elif f.kind == "board_reset":
            self.reset_board(name)

    def _end(self, name: str, st: _BoardFaults, f: Fault) -> None:
        self.record(robot=name, what="fault_end", detail=f.kind)
        if f.kind == "range_frozen":
            for s in f.sensors:
                st.frozen.pop(s, None)
        elif f.kind == "pty_reopen":
            self.open_link(name)

    # -- messages (what the board measured) ------------------------------------
    def _messages(self, st: _BoardFaults, due: list[tuple[str, Any]]) -> list[tuple[str, Any]]:
        if not st.active:
            for key, msg in due:
                if key.startswith("range/"):
                    st.last_range[key[6:]] = msg.range
            return due
        out = []
        for key, msg in due:
            if key.startswith("range/"):
                msg = self._range(st, key[6:], msg)
            elif key == "joint_states":
                msg = self._encoders(st, msg)
            out.append((key, msg))
        return out

    def _range(self, st: _BoardFaults, sensor: str, msg: Any) -> Any:
        value = msg.range
        for f in st.active:
            if sensor not in f.sensors:
                continue
            if f.kind == "range_failed":
                value = -1.0
            elif f.kind == "range_no_target":
                value = 8.19
            elif f.kind == "range_frozen":
                value = st.frozen.get(sensor, value)
        if value == msg.range:
            st.last_range[sensor] = value
            return msg
        self.injected += 1
        return dataclasses.replace(msg, range=value)

    def _encoders(self, st: _BoardFaults, msg: Any) -> Any:
        pos = list(msg.position)
        hit = False
        for f in st.of("encoder_glitch"):
            if pos and self.rng.random() < f.rate:
                wheel = int(self.rng.integers(len(pos)))
                pos[wheel] += f.magnitude * (1 if self.rng.random() < 0.5 else -1)
                hit = True
        if not hit:
            return msg
        self.injected += 1
        return dataclasses.replace(msg, position=tuple(pos))

    # -- bytes (what the line carried) ------------------------------------------
    def _send(self, st: _BoardFaults, inner: Callable[[bytes], None], data: bytes) -> None:
        if not st.active:
            inner(data)
            return
        if st.of("board_silent", "pty_reopen"):
            return
        for f in st.of("serial_bad_checksum"):
            ends = [e for e in _frame_ends(data) if self.rng.random() < f.rate]
            if ends:
                buf = bytearray(data)
                for e in ends:
                    buf[e] ^= 0xFF
                data = bytes(buf)
                self.injected += len(ends)
        for f in st.of("serial_garbage"):
            if data and self.rng.random() < f.rate:
                at = int(self.rng.integers(len(data) + 1))
                junk = self.rng.integers(0, 256, int(self.rng.integers(1, f.size + 1)), dtype=np.uint8).tobytes()
                data = data[:at] + junk + data[at:]
                self.injected += 1
        inner(data)
