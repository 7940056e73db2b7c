"""Waiting on an asyncio event until a deadline, without a task per wait.

The coordinator waits for a step's contributions and answers, the robot for
its step's result, once or more per round. :func:`asyncio.wait_for` wraps
every such wait in a task of its own; a timer handle that sets the event at
the deadline costs a heap entry instead. Both sides use this one function.
"""

from __future__ import annotations

import asyncio
import time

__all__ = ["wait_event"]


async def wait_event(event: asyncio.Event, deadline: float) -> None:
    """Return when ``event`` is set or the ``time.monotonic()`` ``deadline`` has passed.

    The caller clears the event before and looks at why it woke after (the
    timer sets the event too)."""
    remaining = deadline - time.monotonic()
    if remaining <= 0:
        return
    timer = asyncio.get_running_loop().call_later(remaining, event.set)
    try:
        await event.wait()
    finally:
        timer.cancel()
