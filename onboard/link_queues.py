"""The queues between the control loop and a CORE2 link's I/O thread, shared by both links.

:class:`SensorQueue`: the I/O thread puts :class:`SensorEvent` s in (holding
the link's condition); the control loop drains them with ``poll`` and blocks
in ``wait_for_stamp`` until a topic's stamp reaches a time (the lockstep
clock's period boundary). It is bounded: a caller that stops polling loses
the oldest messages, counted, rather than the robot's memory.

:class:`CommandQueue`: speed commands the other way. A command older than
the link's hold time when it could go out is dropped, counted: an old speed
set-point is worse than none (the firmware's watchdog stops the motors 1 s
after the last command anyway).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

__all__ = ["SensorEvent", "SensorQueue", "Command", "CommandQueue"]

_STAMP_SLACK_S = 1e-6   # stamps are whole ns; callers compute k * 0.1 in floats
MAX_EVENTS = 20000      # about 5 min of every board topic if nobody polls
MAX_COMMANDS = 16


@dataclass(frozen=True, slots=True)
class SensorEvent:
    """One board message: topic without the leading ``/``, header stamp (s), message.

    Messages without a header (``velocity``) carry the latest stamp received
    before them (NaN before any). ``rx_s`` is when the link read it (the
    link's clock).
    """

    topic: str
    stamp_s: float
    msg: Any
    rx_s: float = math.nan


class SensorQueue:
    """Bounded events and each topic's latest header stamp, under the link's condition."""

    def __init__(self, cond: threading.Condition, max_events: int = MAX_EVENTS):
        self._cond = cond
        self._events: deque[SensorEvent] = deque()
        self._latest: dict[str, float] = {}
        self._max = max_events

    def put(self, ev: SensorEvent, stamped: bool) -> bool:
        """Queue ``ev`` (the caller holds the condition) and wake waiters; True if one was dropped."""
        dropped = len(self._events) >= self._max
        if dropped:
            self._events.popleft()
        self._events.append(ev)
        if stamped:
            self._latest[ev.topic] = ev.stamp_s
        self._cond.notify_all()
        return dropped

    def poll(self) -> list[SensorEvent]:
        """Every message received since the last poll, oldest first (never blocks)."""
        with self._cond:
            out = list(self._events)
            self._events.clear()
        return out

    def wait_for_stamp(self, topic: str, stamp_s: float, timeout_s: float) -> bool:
        """Block until ``topic``'s latest stamp is >= ``stamp_s`` (events stay queued)."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._latest.get(topic, -math.inf) >= stamp_s - _STAMP_SLACK_S, timeout_s)


@dataclass(slots=True)
class Command:
    t: float
    linear_x: float
    angular_z: float


class CommandQueue:
    """Bounded speed commands, oldest first (the caller holds the link's condition)."""

    def __init__(self, max_commands: int = MAX_COMMANDS):
        self._items: deque[Command] = deque()
        self._max = max_commands

    def __len__(self) -> int:
        return len(self._items)

    def clear(self) -> None:
        self._items.clear()

    def append(self, cmd: Command) -> int:
        """Queue ``cmd``; returns how many were dropped for it (the oldest, when full)."""
        dropped = len(self._items) >= self._max
        if dropped:
            self._items.popleft()
        self._items.append(cmd)
        return int(dropped)

    def take(self, now: float, hold_s: float, ready: bool) -> tuple[list[Command], int]:
        """(the commands to send now, how many expired): none to send unless ``ready``."""
        expired = 0
        while self._items and now - self._items[0].t > hold_s:
            self._items.popleft()
            expired += 1
        if not ready:
            return [], expired
        out = list(self._items)
        self._items.clear()
        return out, expired
