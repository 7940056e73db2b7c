"""The one place that makes event loops, for the coordinator and the robot's client.

The coordinator's cost per message is mostly its event loop's TLS transport:
asyncio's is pure Python (``asyncio.sslproto``: a memory BIO pumped by
Python code per record), uvloop's (MagicStack's libuv loop) is written in
Cython. On a 2-core host, one core pinned to the coordinator,
``pmpc bench --capacity --vehicles 4 --key-bits 2048 --workers 1`` held 17
fleets of 4 robots under uvloop against 13 under asyncio, 4.19 ms of
coordinator CPU per fleet-step against 5.58 (uvloop 0.24.0). The robot's
client loop spent about 10-15 % less CPU per round under uvloop in
``pmpc demo --realtime``.

uvloop is optional: the coordinator's extra installs it, a robot gets it
from Debian (``python3-uvloop``) or runs on asyncio. Kinds:

- ``auto``: uvloop if it imports, else asyncio (the default everywhere);
- ``uvloop``: uvloop or a :class:`~pmpc.errors.UserError` (one line, exit 2);
- ``asyncio``: the standard library's loop.

Whoever runs a coroutine chooses its loop: the in-process
``CoordinatorService`` of the tests and benches takes the caller's loop.
"""

from __future__ import annotations

import asyncio
import importlib
from types import ModuleType
from typing import Any, Callable, Coroutine, TypeVar

from pmpc.errors import UserError

__all__ = ["KINDS", "new_event_loop", "run", "loop_factory", "loop_kind", "resolve"]

KINDS = ("auto", "uvloop", "asyncio")
T = TypeVar("T")


def _import_uvloop() -> ModuleType | None:
    """uvloop, or None where it is not installed (or fails to load)."""
    try:
        return importlib.import_module("uvloop")
    except ImportError:
        return None


def resolve(kind: str = "auto") -> str:
    """The loop ``kind`` gives on this host: ``uvloop`` or ``asyncio``."""
    if kind not in KINDS:
        raise ValueError(f"event loop kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if kind == "asyncio":
        return "asyncio"
    if _import_uvloop() is not None:
        return "uvloop"
    if kind == "uvloop":
        raise UserError("--event-loop uvloop: the uvloop package is not installed (pip install uvloop, "
                        "on Debian apt install python3-uvloop); use --event-loop auto or asyncio")
    return "asyncio"


def loop_factory(kind: str = "auto") -> Callable[[], asyncio.AbstractEventLoop]:
    """A function making new loops of ``kind`` (resolved now, so a missing uvloop is said at once)."""
    if resolve(kind) == "uvloop":
        return _import_uvloop().new_event_loop
    return asyncio.new_event_loop


def new_event_loop(kind: str = "auto") -> asyncio.AbstractEventLoop:
    """A new event loop of ``kind`` (not set as the thread's current loop)."""
    return loop_factory(kind)()


def run(coro: Coroutine[Any, Any, T], kind: str = "auto") -> T:
    """:func:`asyncio.run` on a loop of ``kind``."""
    with asyncio.Runner(loop_factory=loop_factory(kind)) as runner:
        return runner.run(coro)


def loop_kind(loop: asyncio.AbstractEventLoop | None = None) -> str:
    """``uvloop`` or ``asyncio``: the kind of ``loop`` (default: the running one), for logs and metrics."""
    loop = loop if loop is not None else asyncio.get_running_loop()
    return "uvloop" if type(loop).__module__.split(".")[0] == "uvloop" else "asyncio"
