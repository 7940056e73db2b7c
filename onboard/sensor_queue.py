"""The board's messages on their way to the caller, shared by both CORE2 links.

The I/O thread puts :class:`SensorEvent` s in (holding the link's condition);
the control loop drains them with ``poll`` and blocks in ``wait_for_stamp``
until a topic's stamp reaches a time (the lockstep clock's period boundary).
The queue is bounded: a caller that stops polling loses the oldest messages,
counted, rather than the robot's memory.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

__all__ = ["SensorEvent", "SensorQueue"]

_STAMP_SLACK_S = 1e-6   # stamps are whole ns; callers compute k * 0.1 in floats
MAX_EVENTS = 20000      # about 5 min of every board topic if nobody polls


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
