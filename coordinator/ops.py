"""Operations endpoints of a coordinator: ``/healthz``, ``/readyz`` and ``/metrics``.

A separate plain-HTTP port (loopback by default) that a load balancer and a
Prometheus server read; it carries no fleet data, only counts and timings
the coordinator learns anyway. The server is a minimal HTTP/1.0 responder on
the coordinator's own event loop: one request per connection, a bounded
request head and a read timeout, so a client that stalls or sends garbage
costs only its own task and never reaches the step protocol.

- ``/healthz``: 200 while the process runs (the event loop answers).
- ``/readyz``: 200 once every bundle is loaded and the TLS port listens,
  503 before and while shutting down. A router sends robots to a shard only
  while it is ready, so a standby holding a fleet's bundle answers 200 even
  with no robot connected: it serves the fleet's steps from the first
  contribution on.
- ``/metrics``: the Prometheus text format (``prometheus_client``), every
  series labelled by fleet, and ``pmpc_event_loop_info{kind=...}`` naming the
  event loop that serves (uvloop or asyncio, :mod:`pmpc.event_loop`).
"""

from __future__ import annotations

import asyncio
import logging
from typing import Callable, Iterable

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, Info, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

__all__ = ["Ops", "serve_http", "OUTCOMES"]

log = logging.getLogger("pmpc.coordinator")

OUTCOMES = ("ok", "cut", "degraded", "late")
MAX_HEAD = 8192          # bytes of request line + headers a client may send
READ_TIMEOUT_S = 5.0
LATENCY_BUCKETS = (0.005, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.09, 0.1, 0.15, 0.25, 0.5, 1.0)
ROUND_BUCKETS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 10, 12, 16, 24, 32, 64)


class Ops:
    """The coordinator's counters and gauges in their own registry (one per service)."""

    def __init__(self, fleets: Iterable[str]) -> None:
        fleets = list(fleets)
        self.registry = CollectorRegistry()
        r = self.registry
        self.steps = Counter("pmpc_steps", "closed steps by outcome", ["fleet", "outcome"], registry=r)
        self.latency = Histogram("pmpc_step_latency_seconds", "step wall time from its first contribution "
                                 "to its StepResult", ["fleet"], buckets=LATENCY_BUCKETS, registry=r)
        self.rounds = Histogram("pmpc_rounds_per_step", "encrypted rounds per step", ["fleet"],
                                buckets=ROUND_BUCKETS, registry=r)
        self.robots = Gauge("pmpc_connected_robots", "robots joined and connected", ["fleet"], registry=r)
        self.refused = Counter("pmpc_refused_connections", "connections refused (TLS, identity, protocol); "
                               "fleet 'unknown' before a fleet verified the peer", ["fleet"], registry=r)
        self.rekeys = Counter("pmpc_rekey_events", "re-keyed bundles put in force", ["fleet"], registry=r)
        self.ready = Gauge("pmpc_ready", "1 while bundles are loaded and the TLS port listens", registry=r)
        self.event_loop = Info("pmpc_event_loop", "the event loop serving the coordinator", registry=r)
        for fleet in fleets:  # every series exists from the start, so a rate() sees its first step
            for outcome in OUTCOMES:
                self.steps.labels(fleet, outcome)
            self.latency.labels(fleet)
            self.rounds.labels(fleet)
            self.robots.labels(fleet).set(0)
            self.refused.labels(fleet)
            self.rekeys.labels(fleet)
        self.refused.labels("unknown")
        self.is_ready = False
        # The per-step series, looked up once: ``labels()`` takes a lock and builds a key per call.
        self._per_step = {fleet: ({o: self.steps.labels(fleet, o) for o in OUTCOMES},
                                  self.latency.labels(fleet), self.rounds.labels(fleet)) for fleet in fleets}

    def step(self, fleet: str, status: str, wall_s: float, rounds: int) -> None:
        """One closed step (called from the fleet's StepMetrics)."""
        outcomes, latency, rounds_h = self._per_step[fleet]
        outcomes[status].inc()
        latency.observe(wall_s)
        rounds_h.observe(rounds)

    def set_ready(self, ready: bool) -> None:
        self.is_ready = ready
        self.ready.set(1 if ready else 0)

    def render(self) -> bytes:
        return generate_latest(self.registry)


async def serve_http(ops: Ops, host: str, port: int,
                     before_scrape: Callable[[], None] | None = None) -> asyncio.AbstractServer:
    """Start the operations server; ``before_scrape`` refreshes gauges read on demand."""

    async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            status, ctype, body = await _answer(reader, ops, before_scrape)
            head = (f"HTTP/1.0 {status}\r\nContent-Type: {ctype}\r\nContent-Length: {len(body)}\r\n"
                    f"Connection: close\r\n\r\n").encode()
            writer.write(head + body)
            await writer.drain()
        except Exception as exc:  # a bad client must never reach the service
            log.debug("event=http_client_error error=%s", type(exc).__name__)
        finally:
            writer.close()

    return await asyncio.start_server(handle, host, port, limit=MAX_HEAD)


async def _answer(reader: asyncio.StreamReader, ops: Ops,
                  before_scrape: Callable[[], None] | None) -> tuple[str, str, bytes]:
    try:
        head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), READ_TIMEOUT_S)
    except (asyncio.LimitOverrunError, ValueError):
        return "431 Request Header Fields Too Large", "text/plain", b"request head too large\n"
    except asyncio.IncompleteReadError as exc:
        head = exc.partial  # HTTP/0.9-style clients and probes that close early
    parts = head.split(b"\r\n", 1)[0].split()
    if len(parts) < 2 or parts[0] not in (b"GET", b"HEAD"):
        return "400 Bad Request", "text/plain", b"GET /healthz, /readyz or /metrics\n"
    path = parts[1].split(b"?", 1)[0]
    if path == b"/healthz":
        return "200 OK", "text/plain", b"ok\n"
    if path == b"/readyz":
        return ("200 OK", "text/plain", b"ready\n") if ops.is_ready else \
            ("503 Service Unavailable", "text/plain", b"not ready\n")
    if path == b"/metrics":
        if before_scrape is not None:
            before_scrape()
        return "200 OK", CONTENT_TYPE_LATEST, ops.render()
    return "404 Not Found", "text/plain", b"not found\n"
