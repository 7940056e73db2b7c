"""The coordinator's network service: asyncio, mutual TLS 1.3, several fleets.

Transport choices (documented in the report and ``pmpc coordinator --help``):

- **One port for every fleet.** Each fleet has its own CA and server
  certificate. The TLS server name (SNI) a robot sends, by default
  ``<fleet id>.pmpc`` (in every server certificate's SAN), selects that
  fleet's context before any certificate is exchanged; the context trusts
  *only* that fleet's CA, so a robot certificate from another CA fails the
  handshake. An unknown server name gets the first fleet's context.
- **Identity from the certificate only**: after the handshake the robot's
  name is read from the verified certificate (:func:`pmpc.crypto.tls.peer_identity`,
  CN = SAN URI ``pmpc://<fleet>/robot/<name>``); the fleet must be the one
  whose context verified it. ``Join.robot`` must agree, else the peer is
  refused.
- **The handshake runs in the connection's own task** (the service
  accepts the TCP connection itself and hands the socket to the loop's TLS
  transport, ``loop.connect_accepted_socket``), so a refused handshake is
  logged with the peer address, and a peer that stalls it only costs its
  own task a timeout. TLS is in place before the first byte is read: a
  ClientHello that arrives with the connection, as a TLS-passthrough
  router forwards it, goes to TLS. (A plain stream upgraded by
  ``start_tls`` may have read it into its buffer first, where uvloop's
  ``start_tls`` never looks, and the handshake stalls.)

Every frame goes through :class:`pmpc.wire.messages.CoordinatorSide`; any
protocol violation, bad ciphertext or implausible answer gets an
:func:`error_frame` and the connection is closed (log line with the peer
address); the fleet's current step then continues degraded. Arithmetic runs
on each fleet's own worker thread (:mod:`coordinator.fleet`), so one fleet's
rounds never stall another's network.

Logs are ``key=value`` lines (no secrets, no ciphertexts).
"""

from __future__ import annotations

import asyncio
import logging
import signal
import socket
import ssl
import sys
from typing import Callable, Sequence

from coordinator import audit
from coordinator.bundle import FleetBundle
from coordinator.fleet import FleetRunner, StepMetrics
from coordinator.ops import Ops, serve_http
from pmpc.crypto.tls import TlsIdentityError, peer_identity
from pmpc.crypto.validate import validate_ciphertext
from pmpc.event_loop import loop_kind
from pmpc.wire.messages import (CONNECTION_CLOSED, NEED_DATA, Bye, Contribution, CoordinatorSide, Error,
                                Join, Late, LocalProtocolError, RemoteProtocolError, RoundAnswer,
                                error_frame)
from pmpc.wire.packed import CiphertextError

__all__ = ["CoordinatorService", "Connection", "HANDSHAKE_TIMEOUT_S", "JOIN_TIMEOUT_S"]

log = logging.getLogger("pmpc.coordinator")

HANDSHAKE_TIMEOUT_S = 10.0
JOIN_TIMEOUT_S = 10.0
MAX_WRITE_BUFFER = 4 << 20   # a peer that stops reading is dropped, not buffered for
READ_CHUNK = 1 << 16
STREAM_LIMIT = 1 << 16       # the stream buffer's high-water mark (asyncio.start_server's default)
LISTEN_BACKLOG = 100         # asyncio.start_server's default


class _Refused(Exception):
    """Refuse a peer: ``code`` for the Error frame, message for it and the log."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


def _listening_socket(host: str, port: int) -> socket.socket:
    """A non-blocking TCP socket listening on ``host:port`` (the address family ``host`` resolves to)."""
    family = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)[0][0]
    sock = socket.create_server((host, port), family=family, backlog=LISTEN_BACKLOG)
    sock.setblocking(False)
    return sock


class Connection:
    """One robot's TLS connection, bound to its fleet after Join."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, peer: str) -> None:
        self.reader, self.writer, self.peer = reader, writer, peer
        self.side = CoordinatorSide()
        self.name = "?"
        self.index = -1
        self.key_fingerprint: bytes | None = None  # the robot's own Paillier key, from its Join
        self.closed = False
        self.fleet_id = "unknown"  # the fleet whose CA verified the peer, once known

    def send(self, msg) -> bool:
        """Frame and write ``msg`` (non-blocking); False if the connection is gone."""
        if self.closed:
            return False
        try:
            data = self.side.send(msg)
        except LocalProtocolError as exc:
            log.warning("event=send_refused peer=%s robot=%s error=%s", self.peer, self.name, exc)
            self.drop("unexpected", "coordinator state error")
            return False
        return self._write(data)

    def _write(self, data: bytes) -> bool:
        if self.writer.transport.is_closing():
            self.closed = True
            return False
        self.writer.write(data)
        if self.writer.transport.get_write_buffer_size() > MAX_WRITE_BUFFER:
            log.warning("event=peer_dropped peer=%s robot=%s reason=not_reading", self.peer, self.name)
            self.drop("oversized", "peer is not reading")
            return False
        return True

    def drop(self, code: str, reason: str) -> None:
        """Tell the peer why (best effort) and close."""
        if self.closed:
            return
        try:
            self.writer.write(error_frame(code, reason))
        except (OSError, RuntimeError):
            pass
        self.close()

    def close(self) -> None:
        self.closed = True
        if not self.writer.transport.is_closing():
            self.writer.close()


class CoordinatorService:
    """Serve one or more fleets on one TLS port (see the module docstring)."""

    def __init__(self, fleets: Sequence[FleetBundle], host: str = "127.0.0.1", port: int = 0, *,
                 step_budget_ms: int = 80, max_iter_per_step: int = 0,
                 on_metrics: Callable[[StepMetrics], None] | None = None, workers: int = 1,
                 http: tuple[str, int] | None = None) -> None:
        ids = [f.fleet_id for f in fleets]
        if not fleets or len(set(ids)) != len(ids):
            raise ValueError("need at least one bundle, with distinct fleet ids")
        self.host, self.port = host, port
        self.ops = Ops(ids)
        self._on_metrics = on_metrics
        self.http, self._http_server = http, None
        self.runners = {f.fleet_id: FleetRunner(f, step_budget_ms=step_budget_ms,
                                                max_iter_per_step=max_iter_per_step, on_metrics=self._step_closed,
                                                workers=workers)
                        for f in fleets}
        self._contexts = {f.fleet_id: f.ssl_context() for f in fleets}
        self._by_sni = {f.server_name: f.fleet_id for f in fleets}
        self._listen_ctx = self._contexts[ids[0]]
        self._listen_ctx.sni_callback = self._sni
        self._listener: socket.socket | None = None
        self._acceptor: asyncio.Task | None = None
        self._conns: set[Connection] = set()
        self._tasks: set[asyncio.Task] = set()
        self.refused = 0

    # --- lifecycle -----------------------------------------------------------
    async def start(self) -> tuple[str, int]:
        """Bind and listen; returns the bound (host, port)."""
        audit.install(asyncio.get_running_loop())  # opt-in privacy audit: no-op unless PMPC_COORDINATOR_AUDIT
        self._listener = _listening_socket(self.host, self.port)
        self._acceptor = asyncio.get_running_loop().create_task(self._accept_loop(self._listener))
        host, port = self._listener.getsockname()[:2]
        self.port = port
        if self.http is not None:
            self._http_server = await serve_http(self.ops, *self.http, before_scrape=self._refresh_gauges)
            self.http = self._http_server.sockets[0].getsockname()[:2]
            log.info("event=http_listening address=%s:%d", *self.http)
        kind = loop_kind()
        self.ops.event_loop.info({"kind": kind})
        self.ops.set_ready(True)
        log.info("event=listening address=%s:%d fleets=%s loop=%s", host, port, ",".join(self.runners), kind)
        return host, port

    def _step_closed(self, m: StepMetrics) -> None:
        self.ops.step(m.fleet, m.status, m.wall_s, m.rounds)
        if self._on_metrics is not None:
            self._on_metrics(m)

    def _refresh_gauges(self) -> None:
        for fleet_id, runner in self.runners.items():
            self.ops.robots.labels(fleet_id).set(len(runner.conns))

    def _refuse(self, fleet_id: str) -> None:
        self.refused += 1
        self.ops.refused.labels(fleet_id).inc()

    async def serve(self, stop: asyncio.Event) -> None:
        """Run until ``stop`` is set, then shut down cleanly."""
        if self._listener is None:
            await self.start()
        await stop.wait()
        await self.shutdown()

    async def shutdown(self) -> None:
        """Stop accepting, say Bye to every robot, wait for tasks, stop worker threads."""
        audit.snapshot("exit")  # no-op unless the privacy audit is enabled
        self.ops.set_ready(False)
        if self._http_server is not None:
            self._http_server.close()
        if self._acceptor is not None:
            self._acceptor.cancel()
            await asyncio.gather(self._acceptor, return_exceptions=True)
        if self._listener is not None:
            self._listener.close()
        for conn in list(self._conns):
            try:
                if conn.side.state.name not in ("CLOSED", "ERROR"):
                    conn.send(Bye(reason="coordinator shutting down"))
            finally:
                conn.close()
        for task in list(self._tasks):
            task.cancel()
        if self._tasks:
            await asyncio.gather(*self._tasks, return_exceptions=True)
        for runner in self.runners.values():
            if runner._task is not None and not runner._task.done():
                runner._task.cancel()
            runner.close()
        log.info("event=stopped steps=%s", ",".join(f"{k}:{r.steps}" for k, r in self.runners.items()))

    async def rekey(self, fleet: FleetBundle) -> list[str]:
        """Load a re-keyed bundle of a served fleet without dropping its other robots.

        The new tables are built on a thread beside the running ones and put
        in force between two steps (:meth:`FleetRunner.rekey`); robots get
        a KeyUpdate, the re-keyed robot's old connection is dropped. Returns
        the names of the robots whose key changed. ValueError if the bundle
        is not a re-key of a served fleet.
        """
        runner = self.runners.get(fleet.fleet_id)
        if runner is None:
            raise ValueError(f"fleet {fleet.fleet_id!r} is not served here")
        if fleet.bundle.fingerprint != runner.fleet.bundle.fingerprint:
            raise ValueError(f"fleet {fleet.fleet_id!r}: the new bundle has another fleet CA")
        changed = await asyncio.to_thread(runner.rekey, fleet)
        runner.swap_keys()  # at once if between steps, else when the current step closes
        names = [runner._names[i] for i in changed]
        if names:
            self.ops.rekeys.labels(fleet.fleet_id).inc()
        log.info("event=rekey_loaded fleet=%s robots=%s", fleet.fleet_id, ",".join(names) or "-")
        return names

    def _sni(self, ssl_obj: ssl.SSLObject, server_name: str | None, _ctx: ssl.SSLContext) -> None:
        fleet = self._by_sni.get((server_name or "").lower())
        if fleet is not None:
            ssl_obj.context = self._contexts[fleet]

    # --- one connection ------------------------------------------------------
    async def _accept_loop(self, listener: socket.socket) -> None:
        """Accept TCP connections until cancelled, each into its own task."""
        loop = asyncio.get_running_loop()
        while True:
            try:
                sock, addr = await loop.sock_accept(listener)
            except OSError as exc:  # out of descriptors, a peer gone before accept: go on accepting
                log.warning("event=accept_failed error=%s", type(exc).__name__)
                await asyncio.sleep(0.1)
                continue
            self._tasks.add(loop.create_task(self._accept(sock, addr)))

    async def _accept(self, sock: socket.socket, addr) -> None:
        task = asyncio.current_task()  # in self._tasks since the accept loop made it
        peer = f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) else str(addr)
        conn = None
        try:
            conn = Connection(*await self._handshake(sock), peer)
            runner = await self._join(conn)
        except _Refused as exc:
            self._refuse(conn.fleet_id if conn is not None else "unknown")
            log.warning("event=peer_refused peer=%s code=%s reason=%r", peer, exc.code, str(exc))
            if conn is not None:
                conn.drop(exc.code, str(exc)) if exc.code != "tls" else conn.close()
            self._tasks.discard(task)  # type: ignore[arg-type]
            return
        except asyncio.CancelledError:  # shutdown; this is the task's top level, so end quietly
            if conn is not None:
                conn.close()
            self._tasks.discard(task)  # type: ignore[arg-type]
            return
        self._conns.add(conn)
        try:
            await self._serve(conn, runner)
        except asyncio.CancelledError:  # (asyncio's stream callback would log a re-raised one)
            pass
        finally:
            runner.detach(conn)
            self._conns.discard(conn)
            conn.close()
            self._tasks.discard(task)  # type: ignore[arg-type]
            log.info("event=disconnected peer=%s fleet=%s robot=%s", peer, runner.fleet.fleet_id, conn.name)

    async def _handshake(self, sock: socket.socket) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        """TLS on an accepted socket (the loop owns it from here on, also when this fails)."""
        loop = asyncio.get_running_loop()
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        reader = asyncio.StreamReader(limit=STREAM_LIMIT, loop=loop)
        protocol = asyncio.StreamReaderProtocol(reader, loop=loop)
        try:
            transport, _ = await loop.connect_accepted_socket(lambda: protocol, sock, ssl=self._listen_ctx,
                                                              ssl_handshake_timeout=HANDSHAKE_TIMEOUT_S)
        except (ssl.SSLError, OSError, asyncio.TimeoutError, ConnectionError) as exc:
            reason = getattr(exc, "reason", None) or type(exc).__name__
            raise _Refused("tls", f"TLS handshake failed: {reason}") from None
        writer = asyncio.StreamWriter(transport, protocol, reader, loop)
        ssl_obj = writer.get_extra_info("ssl_object")
        if ssl_obj is None or ssl_obj.version() != "TLSv1.3":
            writer.close()
            raise _Refused("tls", "not a TLS 1.3 connection")
        return reader, writer

    def _identify(self, conn: Connection) -> FleetRunner:
        ssl_obj = conn.writer.get_extra_info("ssl_object")
        fleet_id = next((f for f, ctx in self._contexts.items() if ssl_obj.context is ctx), None)
        if fleet_id is None:
            raise _Refused("identity", "no fleet context verified this peer")
        conn.fleet_id = fleet_id
        try:
            name = peer_identity(ssl_obj, fleet_id)
        except TlsIdentityError as exc:
            raise _Refused("identity", f"certificate: {exc}") from None
        runner = self.runners[fleet_id]
        if name not in runner.fleet.robots:
            raise _Refused("identity", f"robot {name!r} is not in fleet {fleet_id!r}")
        conn.name, conn.index = name, runner.fleet.robots[name]
        return runner

    async def _join(self, conn: Connection) -> FleetRunner:
        runner = self._identify(conn)
        try:
            msg = await asyncio.wait_for(self._next_message(conn), JOIN_TIMEOUT_S)
        except asyncio.TimeoutError:
            raise _Refused("timeout", "no Join in time") from None
        if not isinstance(msg, Join):
            raise _Refused("unexpected", "the first message must be Join")
        fleet = runner.fleet
        if msg.fleet_id != fleet.fleet_id:
            raise _Refused("bad_fleet", f"Join is for fleet {msg.fleet_id!r}, certificate for {fleet.fleet_id!r}")
        if msg.robot != conn.name:
            raise _Refused("identity", f"Join claims robot {msg.robot!r}, certificate says {conn.name!r}")
        if msg.key_fingerprint != runner.keys[conn.index].fingerprint:
            raise _Refused("fingerprint", "key fingerprint is not this robot's current key in the fleet's "
                                          "bundle (re-keyed, or another fleet's store?)")
        conn.key_fingerprint = msg.key_fingerprint
        runner.attach(conn)
        conn.send(runner.welcome(conn.index))
        log.info("event=joined peer=%s fleet=%s robot=%s index=%d", conn.peer, fleet.fleet_id, conn.name, conn.index)
        return runner

    async def _next_message(self, conn: Connection):
        """The next event of the conversation (reading as needed); refuses on violations."""
        while True:
            try:
                ev = conn.side.next_event()
            except RemoteProtocolError as exc:
                raise _Refused(exc.error_code, f"protocol: {exc}") from None
            if ev is not NEED_DATA:
                return ev
            try:
                data = await conn.reader.read(READ_CHUNK)
            except (OSError, ConnectionError, ssl.SSLError):
                data = b""
            audit.received(conn, data)  # no-op unless the privacy audit is enabled
            conn.side.receive_data(data)

    async def _serve(self, conn: Connection, runner: FleetRunner) -> None:
        while not conn.closed:
            try:
                ev = await self._next_message(conn)
                if ev is CONNECTION_CLOSED or isinstance(ev, (Bye, Error)):
                    return
                self._dispatch(conn, runner, ev)
            except _Refused as exc:
                self._refuse(runner.fleet.fleet_id)
                log.warning("event=peer_refused peer=%s fleet=%s robot=%s code=%s reason=%r",
                            conn.peer, runner.fleet.fleet_id, conn.name, exc.code, str(exc))
                conn.drop(exc.code, str(exc))
                return

    def _dispatch(self, conn: Connection, runner: FleetRunner, ev) -> None:
        if isinstance(ev, Late):
            runner.on_late()
        elif isinstance(ev, Contribution):
            try:
                keys = runner.contribution_keys(conn.index, ev)
            except ValueError as exc:
                raise _Refused("invalid_field", f"contribution: {exc}") from None
            if keys is None:  # made under a key a re-key replaced: it crossed the KeyUpdate
                log.info("event=stale_contribution fleet=%s robot=%s step=%d key_epoch=%d",
                         runner.fleet.fleet_id, conn.name, ev.step, ev.key_epoch)
                runner.on_late()
                return
            try:
                for c, key in zip(ev.ciphertexts, keys):
                    validate_ciphertext(c, key)  # each under its block owner's key
            except CiphertextError as exc:
                raise _Refused("bad_ciphertext", f"contribution: {exc}") from None
            runner.on_contribution(conn, ev)
        elif isinstance(ev, RoundAnswer):
            problem = runner.on_answer(conn, ev)
            if problem:
                raise _Refused("invalid_field", problem)
        else:
            raise _Refused("unexpected", f"{type(ev).__name__} is not expected from a robot")


def install_signal_handlers(stop: asyncio.Event) -> None:
    """SIGTERM and SIGINT set ``stop`` (clean shutdown instead of a traceback)."""
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError):  # pragma: no cover - non-Unix
            signal.signal(sig, lambda *_: loop.call_soon_threadsafe(stop.set))


def configure_logging(level: int = logging.INFO) -> None:
    """``time level logger key=value...`` lines on stderr."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s %(message)s"))
    root = logging.getLogger("pmpc")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False
