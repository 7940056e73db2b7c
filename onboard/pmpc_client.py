"""The robot's PMPC client: the network side of :class:`onboard.service.StepClient`.

:class:`PmpcClient` runs its own asyncio loop on a background thread. It
connects to the coordinator with the robot's TLS client certificate (server
name ``<fleet>.pmpc`` unless told otherwise), sends ``Join`` and checks the
``Welcome`` against its own model slice (index, slot counts, width). After a
connection loss it reconnects with exponential backoff capped at 0.5 s
(a refused connect is cheap, and a restarted coordinator must see the
robots back within a few steps, not after a 5 s back-off); meanwhile
:meth:`PmpcClient.step` returns ``UNREACHABLE`` at once, so the control loop
never blocks past its deadline.

Per step (:meth:`PmpcClient.step`): the share of ``c_mu`` from the control
loop is scaled by ``eta`` and encrypted packed, one fresh ciphertext per
block this robot touches, with pooled obfuscators (refilled by a thread
while no step is in flight, so refills stay off the critical path). Round
requests are answered on the loop thread as they come: every ciphertext is
validated, the robot's own blocks decrypted (half decryption where the
layout allows; by tracking, from the first round on when the store has pair
keys, :mod:`onboard.rounds`), projection, stop test and restart share computed by
:func:`pmpc.dualstep.robot_update`. The step ends with the coordinator's
``StepResult``: ``ok``/``cut`` give ``OK``, ``degraded`` gives ``DEGRADED``
(with the coordinator's ``mu``), ``late`` or our own deadline give ``LATE``.

``robot_cpu_factor`` F > 1 stretches the robot's cryptographic work
(encryption, decryption) by sleeping ``(F - 1)`` times its measured
duration after each, to emulate the Tinker Board's slower CPU in real time.
``latency_floor`` F_c > 1 and ``python_floor`` F_py (set under per-thread
CPU quotas, :mod:`onboard.cpu_emulation`) make each critical-path step take
at least F_c times the CPU of its big-number work plus F_py times that of
the Python around it: a quota slows sustained work exactly but lets a
burst shorter than its period through at host speed, and this thread's
quota is the Python one.

``event_loop`` picks the loop (:mod:`pmpc.event_loop`): ``auto`` runs on
uvloop where it is installed (on the board Debian's ``python3-uvloop``),
whose compiled TLS transport costs this thread less CPU per round than
asyncio's Python one; :attr:`PmpcClient.event_loop` says which it got.

``python -m onboard.pmpc_client`` is a small line-oriented driver (JSON
lines: state in on stdin, acceleration out on stdout) used by the
integration test and the network bench, where the test plays the world.
"""

from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import json
import logging
import ssl
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from onboard.held_reservoir import HeldReservoir
from onboard.peer_keys import PeerKeys
from onboard.rounds import RobotRounds, own_inverses
from onboard.service import StepOutcome
from onboard.supervisor import LinkStatus
from pmpc.crypto.paillier_raw import RawPrivateKey, release_gil_in_this_thread
from pmpc.crypto.pool import ObfuscatorPool
from pmpc.crypto.short_exp import own_source
from pmpc.event_loop import loop_kind, new_event_loop
from pmpc.event_wait import wait_event
from pmpc.crypto.key_statement import StatementError
from pmpc.crypto.tls import client_context
from pmpc.crypto.validate import validate_ciphertext
from pmpc.dualstep import robot_update
from pmpc.provision import fleet_server_name, robot_model
from pmpc.wire.messages import (CONNECTION_CLOSED, NEED_DATA, Bye, Contribution, Error, Join, KeyUpdate,
                                LocalProtocolError, ProtocolError, RobotSide, RoundAnswer, RoundRequest, State,
                                StepResult, Welcome, error_frame)
from pmpc.wire.packed import PackedError

__all__ = ["PmpcClient", "parse_address", "main"]

log = logging.getLogger("pmpc.onboard.client")

#: Threads refilling the obfuscator pools. Two: with ``neighbour_randomness="full"`` a
#: neighbour's obfuscator is a full exponentiation (~9 ms here, ~10x on the Tinker Board's
#: cores), which one thread at 10 Hz cannot keep up with on the robot; the board has four cores.
REFILL_THREADS = 2
#: Randomness of the shares under a neighbour's key. The default is DJN's short exponent: a full
#: ``r^n`` per share is more than the board's real-time budget (docs/threat-model-randomness.md).
NEIGHBOUR_RANDOMNESS = ("short-exponent", "full")
#: Randomness of the robot's own-key shares: uniform ``r^n`` by CRT (DCR alone, the default), or
#: DJN's short exponent by CRT (~4x cheaper again, the neighbour shares' assumption).
OWN_RANDOMNESS = ("uniform", "short-exponent")

_STATUS = {"ok": LinkStatus.OK, "cut": LinkStatus.OK, "late": LinkStatus.LATE, "degraded": LinkStatus.DEGRADED}


def _link_status(res: StepResult) -> LinkStatus:
    """The step's status for the supervisor. A step that completed no round (cut before
    its first, or late in it) carries the previous step's ``mu``: usable, but stale,
    so it counts as late (two in a row hand over to the fallback). A step that went
    late in a later round carries the ``mu`` of its last completed round, every robot
    the same, exactly as a step cut there by its budget: it counts as such."""
    if res.status in ("cut", "late"):
        return LinkStatus.LATE if res.rounds == 0 else LinkStatus.OK
    return _STATUS[res.status]


def parse_address(text: str) -> tuple[str, int]:
    """``host:port`` -> (host, port); ValueError on anything else."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"coordinator address must be HOST:PORT, got {text!r}")
    return host.strip("[]"), int(port)


class _Refuse(Exception):
    """The coordinator sent something we will not act on: drop the connection."""


@dataclass
class _Conn:
    writer: asyncio.StreamWriter
    side: RobotSide
    welcome: Welcome
    results: dict[int, StepResult] = field(default_factory=dict)
    changed: asyncio.Event = field(default_factory=asyncio.Event)
    lost: bool = False
    mu_plus: np.ndarray | None = None        # our previous iterate in the current step
    robot_s: float = 0.0                     # crypto + update time spent in the current step
    #: (step, round, CPU seconds) of every round this robot answered since it last contributed:
    #: see :meth:`PmpcClient._answer` for what is counted and why on this thread only.
    round_cpu: list[tuple[int, int, float]] = field(default_factory=list)
    event_cpu_s: float = 0.0                 # CPU of parsing the last event read (its frames)

    def notify(self) -> None:
        self.changed.set()


class PmpcClient:
    """Robot side of the encrypted protocol (see the module docstring)."""

    def __init__(self, store, coordinator: str, *, server_name: str | None = None,
                 robot_cpu_factor: float = 1.0, connect_timeout_s: float = 5.0, pool_size: int = 16,
                 backoff_s: tuple[float, float] = (0.1, 0.5), neighbour_randomness: str = "short-exponent",
                 state_dir: str | Path | None = None, own_randomness: str = "uniform",
                 latency_floor: float = 1.0, python_floor: float = 1.0,
                 reservoir: str | Path | None = None, event_loop: str = "auto") -> None:
        if robot_cpu_factor < 1.0:
            raise ValueError("robot_cpu_factor must be >= 1")
        if neighbour_randomness not in NEIGHBOUR_RANDOMNESS:
            raise ValueError(f"neighbour_randomness must be one of {NEIGHBOUR_RANDOMNESS}")
        if own_randomness not in OWN_RANDOMNESS:
            raise ValueError(f"own_randomness must be one of {OWN_RANDOMNESS}")
        self.store = store
        self.model = robot_model(store.model)
        self.host, self.port = parse_address(coordinator)
        self.server_name = server_name or fleet_server_name(store.info.fleet_id)
        self.cpu_factor = float(robot_cpu_factor)
        self.latency_floor = float(latency_floor)
        self.python_floor = float(python_floor)
        self._validate_s = 0.0   # thread CPU of validating ciphertexts (big-number gcds)
        self.connect_timeout_s = connect_timeout_s
        self.backoff_s = backoff_s
        tls = store.tls_paths
        self._ctx = client_context(tls["ca"], tls["cert"], tls["key"], store.tls_password)
        self.key = RawPrivateKey(store.public_key, store.private_key)
        self.pool = ObfuscatorPool(own_source(self.key, own_randomness), pool_size)
        m = self.model
        # Our neighbours' keys (signed by the fleet owner) and a pool for each.
        seen = None if state_dir is None else Path(state_dir) / f"{store.info.fleet_id}-{store.info.robot}-keys.json"
        self.peer_keys = PeerKeys(store, m, self.key, self.pool, pool_size,
                                  short_exponent=neighbour_randomness == "short-exponent", seen_path=seen)
        self.reservoir = None if reservoir is None else HeldReservoir(reservoir, self.key)
        if self.reservoir is not None:
            self.reservoir.take(self._purpose_pools())
        for pool in self.peer_keys.pools():
            pool.fill()
        self.width = self.peer_keys.width
        self.rounds = RobotRounds(m.index, m.layout, self.key, m.eta * m.slice.G, self.pool,
                                  inverses=own_inverses(m), sealer=self.peer_keys.sealer(),
                                  peers=self.peer_keys.peers)
        self.tol = m.eta * m.delta
        self.connects = 0
        self._conn: _Conn | None = None
        self._closing = False
        self._busy = threading.Event()
        self._refill_cv = threading.Condition()
        self._loop = new_event_loop(event_loop)
        self.event_loop = loop_kind(self._loop)   # uvloop or asyncio, for the CPU report
        self._thread = threading.Thread(target=self._loop_main, name="pmpc-client", daemon=True)
        self._thread.start()
        self._refillers = [threading.Thread(target=self._refill_main, name=f"pmpc-refill-{i}", daemon=True)
                           for i in range(REFILL_THREADS)]
        for t in self._refillers:
            t.start()

    # --- public API -------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._conn is not None and not self._conn.lost

    def wait_connected(self, timeout_s: float) -> bool:
        """Block until joined (for start-up); False on timeout."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.connected:
                return True
            time.sleep(0.01)
        return self.connected

    def step(self, k: int, share: np.ndarray, deadline_s: float, mode: str = "pmpc") -> StepOutcome:
        """Take part in step ``k`` with this robot's plaintext share of ``c_mu``, saying that it
        drives ``mode`` this period (see module doc)."""
        t0 = time.monotonic()
        if not self.connected or self._closing:
            return StepOutcome(LinkStatus.UNREACHABLE)
        share = np.asarray(share, dtype=float)
        fut = asyncio.run_coroutine_threadsafe(self._step(k, share, deadline_s, mode), self._loop)
        try:
            outcome = fut.result(timeout=max(0.0, deadline_s - time.monotonic()))
        except concurrent.futures.TimeoutError:
            fut.cancel()
            return StepOutcome(LinkStatus.LATE, latency_s=time.monotonic() - t0)
        finally:
            self._set_busy(False)
        return outcome

    def close(self) -> None:
        """Say Bye, stop the loop and the refill thread."""
        if self._closing:
            return
        self._closing = True
        with self._refill_cv:
            self._refill_cv.notify_all()
        try:
            asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop).result(timeout=5)
        except (concurrent.futures.TimeoutError, RuntimeError):
            pass
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5)
        for t in self._refillers:
            t.join(timeout=5)
        if self.reservoir is not None:
            self.reservoir.put_back(self._purpose_pools())
        self.key.close()

    @property
    def bignum_cpu_s(self) -> float:
        """Thread CPU seconds of big-number work on the client thread so far (the budget's
        crypto-factor part of this thread, :func:`onboard.thread_cpu.budget`)."""
        return self.rounds.bignum_s + self._validate_s

    def pool_counts(self) -> dict[str, dict[str, int]]:
        """Per pool (``own``, ``peer-<index>``): obfuscators taken, computed and missed so far."""
        out = {"own": self.pool.counts()}
        for idx, (_key, pool) in sorted(self.peer_keys.peers.items()):
            if pool is not self.pool:
                out[f"peer-{idx}"] = pool.counts()
        return out

    def _purpose_pools(self) -> list[tuple[str, ObfuscatorPool]]:
        """Each pool with its reservoir purpose: ``own`` and one ``neighbour`` per key encrypted to."""
        return [("own", self.pool)] + [("neighbour", pool) for _key, pool in self.peer_keys.peers.values()
                                       if pool is not self.pool]

    # --- refill (off the critical path) -----------------------------------------------
    def _set_busy(self, busy: bool) -> None:
        with self._refill_cv:
            if busy:
                self._busy.set()
            else:
                self._busy.clear()
                self._refill_cv.notify_all()

    def _refill_wanted(self) -> ObfuscatorPool | None:
        """The pool to refill next: between steps any below its target; during a step only one
        below the low-water mark (two contributions' worth), so a contribution never computes
        ``r^n`` on the critical path. One pool per key encrypted to (own, each neighbour's)."""
        low = 2 * len(self.rounds.contrib_blocks) + 1
        pools = self.peer_keys.pools()
        lowest = min(pools, key=len)
        if len(lowest) < low or (not self._busy.is_set() and len(lowest) < lowest.target):
            return lowest
        return None

    def _refill_main(self) -> None:
        release_gil_in_this_thread()
        while True:
            with self._refill_cv:
                while not self._closing and (pool := self._refill_wanted()) is None:
                    self._refill_cv.wait(0.05)
                if self._closing:
                    return
            cpu0 = time.thread_time()
            pool.fill(1)
            if self.cpu_factor > 1.0:  # the robot's slower CPU makes refills slower too
                time.sleep((self.cpu_factor - 1.0) * (time.thread_time() - cpu0))

    # --- the loop thread ------------------------------------------------------------------
    def _loop_main(self) -> None:
        release_gil_in_this_thread()
        asyncio.set_event_loop(self._loop)
        self._loop.create_task(self._connect_forever())
        self._loop.run_forever()

    async def _shutdown(self) -> None:
        conn = self._conn
        if conn is not None and not conn.lost:
            try:
                conn.writer.write(conn.side.send(Bye(reason="robot shutting down")))
            except ProtocolError:
                pass
            conn.writer.close()
        for task in asyncio.all_tasks(self._loop):
            if task is not asyncio.current_task():
                task.cancel()

    async def _connect_forever(self) -> None:
        delay = self.backoff_s[0]
        while not self._closing:
            try:
                await self._session()
                delay = self.backoff_s[0]
            except (OSError, ssl.SSLError, asyncio.TimeoutError, ProtocolError, _Refuse) as exc:
                log.info("event=connection_lost coordinator=%s:%d reason=%r", self.host, self.port, str(exc) or type(exc).__name__)
            if self._closing:
                return
            await asyncio.sleep(delay)
            delay = min(2 * delay, self.backoff_s[1])

    async def _session(self) -> None:
        reader, writer = await asyncio.wait_for(
            asyncio.open_connection(self.host, self.port, ssl=self._ctx, server_hostname=self.server_name),
            self.connect_timeout_s)
        side = RobotSide()
        try:
            info = self.store.info
            writer.write(side.send(Join(fleet_id=info.fleet_id, robot=info.robot, key_fingerprint=info.fingerprint)))
            welcome = await asyncio.wait_for(self._expect_welcome(reader, side), self.connect_timeout_s)
            self._check_welcome(welcome)
            self._take_keys(welcome.keys, welcome.key_epoch)
            conn = _Conn(writer, side, welcome)
            self._conn = conn
            self.connects += 1
            log.info("event=joined robot=%s index=%d next_step=%d", info.robot, welcome.robot_index, welcome.next_step)
            try:
                await self._read_loop(reader, conn)
            finally:
                conn.lost = True
                conn.notify()
        finally:
            writer.close()

    async def _expect_welcome(self, reader: asyncio.StreamReader, side: RobotSide) -> Welcome:
        ev = await self._next_event(reader, side)
        if isinstance(ev, Error):
            raise _Refuse(f"coordinator refused: {ev.code}: {ev.message}")
        if not isinstance(ev, Welcome):
            raise _Refuse(f"expected Welcome, got {ev!r}")
        return ev

    def _check_welcome(self, w: Welcome) -> None:
        m = self.model
        groups = tuple(sum(len(m.layout.blocks[b].rows) for b in m.layout.blocks_of(i)) for i in range(m.vehicles))
        if w.robot_index != m.index or w.slot_counts != groups or w.ciphertext_width != self.width \
                or w.ciphertexts_per_contribution != len(self.rounds.contrib_blocks):
            raise _Refuse("Welcome does not match this robot's model slice")

    def _take_keys(self, blobs, epoch: int) -> None:
        """Key statements from the coordinator (Welcome, KeyUpdate): verified against the fleet CA;
        a changed neighbour key is used from the next contribution on."""
        try:
            changed = self.peer_keys.accept(blobs, epoch)
        except StatementError as exc:
            raise _Refuse(f"key statement refused: {exc}") from None
        if changed:
            if self.reservoir is not None:
                self.reservoir.offer(self._purpose_pools())
            self.rounds.set_peers(self.peer_keys.peers)
            self.rounds.set_sealer(self.peer_keys.sealer())
            log.info("event=keys_updated robot=%s epoch=%d", self.store.info.robot, self.peer_keys.epoch)

    async def _next_event(self, reader: asyncio.StreamReader, side: RobotSide, conn: _Conn | None = None):
        cpu = 0.0  # parsing this event's frames (not the waits between them): part of its round
        while True:
            c0 = time.thread_time()
            ev = side.next_event()
            cpu += time.thread_time() - c0
            if ev is not NEED_DATA:
                if conn is not None:
                    conn.event_cpu_s = cpu
                return ev
            try:
                data = await reader.read(1 << 16)
            except (OSError, ssl.SSLError):
                data = b""
            c0 = time.thread_time()
            side.receive_data(data)
            cpu += time.thread_time() - c0

    async def _read_loop(self, reader: asyncio.StreamReader, conn: _Conn) -> None:
        while True:
            try:
                ev = await self._next_event(reader, conn.side, conn)
            except ProtocolError as exc:
                conn.writer.write(error_frame(exc))
                raise
            if ev is CONNECTION_CLOSED or isinstance(ev, (Bye, Error)):
                if isinstance(ev, Error):
                    log.warning("event=coordinator_error code=%s message=%r", ev.code, ev.message)
                return
            if isinstance(ev, RoundRequest):
                await self._answer(conn, ev)
            elif isinstance(ev, KeyUpdate):
                try:
                    self._take_keys(ev.keys, ev.key_epoch)
                except _Refuse as exc:
                    conn.writer.write(error_frame("bad_key", str(exc)))
                    raise
            elif isinstance(ev, StepResult):
                conn.results[ev.step] = ev
                for old in [s for s in conn.results if s < ev.step - 8]:
                    del conn.results[old]
                conn.notify()
                # Idle until the next step: carry the trackers to the mu it will start from
                # (at the board's speed: the next contribution waits for it there too).
                t, cpu0, bn0 = time.perf_counter(), time.thread_time(), self.bignum_cpu_s
                self.rounds.prepare(ev.mu)
                await self._stretch(time.thread_time() - cpu0, time.perf_counter() - t, self.bignum_cpu_s - bn0)

    async def _stretch(self, seconds: float, wall_s: float = 0.0, bignum_s: float | None = None) -> None:
        """After a step that took ``seconds`` of CPU (``wall_s`` of wall time), ``bignum_s`` of it
        big-number work (default: all): the sleep stretch, or under quotas the rest of the board's
        time for it (big numbers at ``latency_floor``, the rest at ``python_floor``), if the
        quota let it through faster."""
        bn = seconds if bignum_s is None else min(seconds, bignum_s)
        if self.cpu_factor > 1.0:
            await asyncio.sleep((self.cpu_factor - 1.0) * seconds)
            return
        board_s = self.latency_floor * bn + max(1.0, self.python_floor) * (seconds - bn)
        if self.latency_floor > 1.0 and board_s > wall_s:
            await asyncio.sleep(board_s - wall_s)

    async def _answer(self, conn: _Conn, req: RoundRequest) -> None:
        t = time.perf_counter()
        cpu0, bn0 = time.thread_time(), self.bignum_cpu_s
        own, lay = self.rounds.own_blocks, self.model.layout
        blobs = len(self.rounds.sealed_from) if req.round == 1 else 0
        if len(req.ciphertexts) != len(own) or len(req.y) != lay.n_mu or len(req.sealed) != blobs:
            conn.writer.write(error_frame("invalid_field", "round request does not match this robot's blocks"))
            raise _Refuse("round request does not match this robot's blocks")
        try:
            v0 = time.thread_time()
            for c in req.ciphertexts:
                validate_ciphertext(c, self.store.public_key)
            self._validate_s += time.thread_time() - v0
            k = lay.quantize_y(req.y)
            if req.round == 1:  # the other contributors' sealed randomness: every round is tracked
                self.rounds.receive_sealed(req.step, req.sealed)
            # The step keys the trackers: our contribution to it began them (a new session
            # contributes before any round, so it resynchronises too).
            mu_tilde = np.concatenate([self.rounds.decrypt_block(b, c, k, req.step)
                                       for b, c in zip(own, req.ciphertexts)])
        except PackedError as exc:  # bad ciphertext, a slot overflow or a result that is not
            # the honest one at the point sent: never act on it
            conn.writer.write(error_frame("bad_ciphertext", str(exc)))
            raise _Refuse(f"round {req.round}: {exc}") from None
        # Stretch by the CPU time the crypto took on this thread, not wall time:
        # on a shared machine wall time already includes waiting for a core.
        crypto_cpu = time.thread_time() - cpu0
        await self._stretch(crypto_cpu, time.perf_counter() - t, self.bignum_cpu_s - bn0)
        cpu1 = time.thread_time()
        y = np.asarray(req.y)[self.rounds.own_rows]
        mu_prev = y if req.round == 1 or conn.mu_plus is None else conn.mu_plus
        upd = robot_update(mu_tilde, y, mu_prev, self.tol, self.model.mu_max)
        conn.mu_plus = upd.mu_plus
        answer = RoundAnswer(fleet_id=req.fleet_id, step=req.step, round=req.round,
                             mu_plus=tuple(np.asarray(upd.mu_plus, dtype=float).tolist()), s=upd.restart_share,
                             converged=upd.converged)
        try:
            data = conn.side.send(answer)
        except LocalProtocolError:
            # The step closed while we decrypted (its deadline passed): the
            # answer is stale, and sending it would only be refused. Drop it.
            log.debug("event=answer_dropped step=%d round=%d reason=step_closed", req.step, req.round)
            return
        conn.writer.write(data)
        conn.robot_s += time.perf_counter() - t
        # The round's CPU on this (the loop) thread: parsing the request, validation,
        # decryption, decoding, projection, encoding and TLS-writing the answer. Thread
        # time, not process time: the pool's refill thread and the control loop run in
        # this process meanwhile, and their work is not the round's. The emulated
        # slowdown's sleep is not CPU; the stretch's wait is left out.
        conn.round_cpu.append((req.step, req.round, conn.event_cpu_s + crypto_cpu + time.thread_time() - cpu1))

    async def _wait(self, conn: _Conn, ready, deadline_s: float) -> bool:
        while not ready():
            if conn.lost:
                return False
            if deadline_s - time.monotonic() <= 0:
                return False
            conn.changed.clear()
            await wait_event(conn.changed, deadline_s)
        return True

    async def _step(self, k: int, share: np.ndarray, deadline_s: float, mode: str) -> StepOutcome:
        t0 = time.monotonic()
        conn = self._conn
        if conn is None or conn.lost:
            return StepOutcome(LinkStatus.UNREACHABLE)
        if k not in conn.results:
            ready = await self._wait(conn, lambda: conn.side.state is State.READY or k in conn.results, deadline_s)
            if not ready:
                return StepOutcome(LinkStatus.UNREACHABLE if conn.lost else LinkStatus.LATE,
                                   latency_s=time.monotonic() - t0)
        timings: dict[str, Any] = {}
        if k not in conn.results:
            if k < conn.welcome.next_step or k <= conn.side.last_closed_step:
                return StepOutcome(LinkStatus.LATE, latency_s=time.monotonic() - t0)
            self._set_busy(True)
            te, cpu0, bn0 = time.perf_counter(), time.thread_time(), self.bignum_cpu_s
            cts = self.rounds.encrypt_share(self.model.eta * share, k)
            timings["encrypt_s"] = time.perf_counter() - te
            await self._stretch(time.thread_time() - cpu0, timings["encrypt_s"], self.bignum_cpu_s - bn0)
            conn.mu_plus, conn.robot_s, conn.round_cpu = None, 0.0, []
            try:
                data = conn.side.send(Contribution(fleet_id=conn.welcome.fleet_id, step=k, width=self.width,
                                                   ciphertexts=tuple(int(c.value) for c in cts), mode=mode,
                                                   sealed=self.rounds.sealed_out,
                                                   key_epoch=self.peer_keys.epoch))
            except LocalProtocolError as exc:  # the connection closed or moved on under us
                log.warning("event=contribution_not_sent step=%d reason=%r", k, str(exc))
                return StepOutcome(LinkStatus.UNREACHABLE if conn.lost else LinkStatus.LATE,
                                   latency_s=time.monotonic() - t0)
            conn.writer.write(data)
        if not await self._wait(conn, lambda: k in conn.results, deadline_s):
            return StepOutcome(LinkStatus.UNREACHABLE if conn.lost else LinkStatus.LATE,
                               latency_s=time.monotonic() - t0)
        res = conn.results[k]
        timings.update(robot_s=conn.robot_s, status=res.status, reason=res.reason, pool_misses=self.pool.misses,
                       round_cpu_s=[(r, cpu) for st, r, cpu in conn.round_cpu if st == k])
        return StepOutcome(_link_status(res), np.asarray(res.mu), res.rounds, res.status == "cut",
                           time.monotonic() - t0, timings, modes=res.modes)


# --------------------------------------------------------------------------- line driver

def main(argv: list[str] | None = None) -> int:
    """JSON-lines driver: ``{"k", "gap", "speed"[, "v_set"]}`` in, ``{"k", "status", "accel", ...}`` out."""
    from pmpc.crypto.keystore import load_robot_store

    ap = argparse.ArgumentParser(prog="python -m onboard.pmpc_client", description=main.__doc__)
    ap.add_argument("--store", required=True, help="robot key store directory")
    ap.add_argument("--coordinator", required=True, metavar="HOST:PORT")
    ap.add_argument("--server-name", default=None)
    ap.add_argument("--passphrase-file", default=None)
    ap.add_argument("--cpu-factor", type=float, default=1.0)
    ap.add_argument("--deadline-s", type=float, default=30.0, help="per-step deadline (default 30 s)")
    ap.add_argument("--connect-wait-s", type=float, default=30.0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s %(message)s")
    passphrase = open(args.passphrase_file, encoding="utf-8").read().rstrip("\r\n") if args.passphrase_file else None
    store = load_robot_store(args.store, passphrase)
    client = PmpcClient(store, args.coordinator, server_name=args.server_name, robot_cpu_factor=args.cpu_factor)
    out = sys.stdout
    try:
        ok = client.wait_connected(args.connect_wait_s)
        out.write(json.dumps({"ready": ok, "robot": store.info.robot, "index": client.model.index}) + "\n")
        out.flush()
        for line in sys.stdin:
            if not line.strip():
                continue
            cmd = json.loads(line)
            if cmd.get("quit"):
                break
            out.write(json.dumps(_drive(client, cmd, args.deadline_s)) + "\n")
            out.flush()
    finally:
        client.close()
    return 0


def _drive(client: PmpcClient, cmd: dict, deadline_s: float) -> dict:
    m = client.model
    speed = float(cmd["speed"])
    v_set = cmd.get("v_set")
    s = m.local_state(cmd.get("gap"), speed)
    share = m.slice.contribution(s, v_set=v_set)
    outcome = client.step(int(cmd["k"]), share, time.monotonic() + deadline_s)
    accel = None
    if outcome.mu is not None and outcome.status in (LinkStatus.OK, LinkStatus.DEGRADED):
        accel = float(m.slice.inputs(outcome.mu, speed, v_set=v_set)[0])
    t = outcome.timings
    return {"k": cmd["k"], "status": outcome.status.value, "accel": accel, "rounds": outcome.rounds,
            "cut": outcome.cut, "latency_ms": 1e3 * outcome.latency_s, "robot_ms": 1e3 * t.get("robot_s", 0.0),
            "encrypt_ms": 1e3 * t.get("encrypt_s", 0.0), "reason": t.get("reason", ""),
            "coordinator_status": t.get("status", ""), "pool_misses": t.get("pool_misses", 0)}


if __name__ == "__main__":
    sys.exit(main())
