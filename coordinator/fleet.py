"""One fleet's per-step protocol at the coordinator (docs/design.md, method).

A step opens with the first contribution for a step number after the last
closed one, and has ``step_budget_ms`` from then on:

1. collect every robot's fresh :class:`Contribution` (each ciphertext
   validated), fold them per block (:meth:`EncryptedAffineMap.begin_step`);
2. rounds, as :func:`pmpc.control.dual.run_iterations` runs them: the
   encrypted map at the public point ``y`` (worker thread, GIL released),
   a :class:`RoundRequest` to each robot with its group's result
   ciphertexts and the whole of ``y`` (in round 1 also the sealed blobs of
   the other contributors to its blocks, relayed unread from their
   contributions: opaque bytes to the coordinator), the answers combined
   (:func:`pmpc.dualstep.combine`), then public momentum
   (:class:`pmpc.dualstep.Momentum`, carried across steps when the
   bundle's solver carries it);
   Before each round the coordinator checks that it fits in what is left
   of the step's budget (:class:`coordinator.round_clock.RoundClock`: the
   p90 of recent rounds plus a margin); one that does not is not started
   and the step closes ``cut``;
3. a :class:`StepResult` with the final ``mu`` and every robot's stated
   drive mode (``absent`` for one that did not contribute) to every connected robot:
   ``ok`` (all converged), ``cut`` (iteration budget), ``late`` (deadline
   while every robot was still answering; current ``mu``), ``degraded``
   (a robot was missing, dropped or did not answer in time).

The next step warm-starts from the ``mu`` sent. The robots' stop test and
restart share need their own previous iterate: in round 1 it is ``y``
itself (``y = mu0``), afterwards their own previous ``mu_plus``, so the
protocol never has to send it.

Keys: block ``b`` is under its owner's Paillier key; the runner
holds the fleet owner's signed statement of every robot's key
(:class:`pmpc.crypto.key_statement.KeySet`). A re-keyed robot's new
statement and columns arrive as a new bundle (:meth:`FleetRunner.rekey`);
the runner builds the new tables beside the running ones, swaps them in
between two steps and tells every connected robot (:class:`KeyUpdate`), so
the other robots stay connected. A contribution made under a key set that a
re-key has since superseded is dropped as stale, not refused.

This module is I/O-free apart from ``conn.send`` (a non-blocking write) and
holds no plaintext model.
"""

from __future__ import annotations

import asyncio
import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from coordinator.affine import EncryptedAffineMap
from coordinator.bundle import FleetBundle
from coordinator.round_clock import RoundClock
from pmpc.crypto.key_statement import KeySet
from pmpc.crypto.paillier_raw import release_gil_in_this_thread
from pmpc.dualstep import Momentum, RobotUpdate, combine
from pmpc.event_wait import wait_event
from pmpc.wire.messages import (Contribution, KeyUpdate, RoundAnswer, RoundRequest, StepResult, Welcome,
                                ciphertext_width)
from pmpc.wire.packed import PackedError

__all__ = ["FleetRunner", "StepMetrics", "Conn", "HARD_ITERATION_CAP"]

log = logging.getLogger("pmpc.coordinator")

#: The plaintext solvers' cap (pmpc.control.dual.HARD_ITERATION_CAP), repeated
#: here because the coordinator may not import the plaintext package.
HARD_ITERATION_CAP = 20_000


class Conn(Protocol):
    """What the runner needs of a robot connection."""

    name: str
    index: int
    peer: str
    key_fingerprint: bytes | None  # the robot's own key, from its Join

    def send(self, msg) -> bool: ...
    def drop(self, code: str, reason: str) -> None: ...


@dataclass
class StepMetrics:
    """One closed step, for the ``--metrics`` line and the logs."""

    fleet: str
    step: int
    status: str
    rounds: int
    wall_s: float
    compute_s: float
    contrib_s: float
    wait_s: float
    misses: int
    reason: str = ""

    def line(self) -> str:
        return (f"metrics fleet={self.fleet} step={self.step} status={self.status} rounds={self.rounds} "
                f"compute_ms={1e3 * self.compute_s:.2f} network_ms={1e3 * (self.wall_s - self.compute_s):.2f} "
                f"wait_ms={1e3 * self.wait_s:.2f} contrib_ms={1e3 * self.contrib_s:.2f} "
                f"wall_ms={1e3 * self.wall_s:.2f} misses={self.misses}")


class _StepAbort(Exception):
    """The step cannot go on (a robot missing or dropped): close it degraded."""

    def __init__(self, reason: str, status: str = "degraded", mu: np.ndarray | None = None,
                 rounds: int = 0) -> None:
        super().__init__(reason)
        self.reason, self.status, self.mu, self.rounds = reason, status, mu, rounds


@dataclass
class _Step:
    k: int
    opened: float
    deadline: float
    contributions: dict[int, Contribution] = field(default_factory=dict)
    answers: dict[int, RoundAnswer] = field(default_factory=dict)
    round: int = 0
    dropped: str | None = None
    note: str = ""          # why a step was cut short (admission), for the StepResult's reason
    changed: asyncio.Event = field(default_factory=asyncio.Event)


class FleetRunner:
    """The protocol engine of one fleet (see the module docstring)."""

    def __init__(self, fleet: FleetBundle, *, step_budget_ms: int = 80, max_iter_per_step: int = 0,
                 window: int | None = None, on_metrics: Callable[[StepMetrics], None] | None = None,
                 workers: int = 1) -> None:
        self.fleet = fleet
        self.budget_s = step_budget_ms / 1e3
        self.step_budget_ms = step_budget_ms
        self.max_iter = max_iter_per_step
        self.on_metrics = on_metrics
        self.keys = fleet.bundle.keys
        moduli = self.keys.moduli(fleet.vehicles)
        self.width = max(ciphertext_width(n) for n in moduli)
        self._window, self._workers = window, workers
        self.amap = EncryptedAffineMap(fleet.layout, list(moduli), fleet.columns, window=window, workers=workers)
        self._pending: tuple[FleetBundle, EncryptedAffineMap] | None = None
        self.executor = ThreadPoolExecutor(1, thread_name_prefix=f"pmpc-{fleet.fleet_id}",
                                           initializer=release_gil_in_this_thread)
        self.conns: dict[int, Conn] = {}
        self.mu = np.zeros(fleet.layout.n_mu)
        self.momentum = Momentum(accelerated=fleet.accelerated)
        self.last_closed = -1
        self.current: _Step | None = None
        self.queued: dict[int, dict[int, Contribution]] = {}
        self.misses = 0
        self.steps = 0
        self.clock = RoundClock()
        self.late_messages = 0
        self._task: asyncio.Task | None = None
        self._contrib_blocks = [fleet.contribution_blocks(i) for i in range(fleet.vehicles)]
        # Round 1 relays to robot i, for each of its blocks in order, the sealed blob of every
        # other contributor (layout order): (sender, position in the sender's contribution).
        lay = fleet.layout
        self._relay = [[(s, self._contrib_blocks[s].index(b)) for b in lay.blocks_of(i)
                        for s in lay.blocks[b].contributors if s != i] for i in range(fleet.vehicles)]
        self._own_blocks = [lay.blocks_of(i) for i in range(len(fleet.groups))]  # per round and robot
        self._bound = 2.0 ** (fleet.layout.int_bits - 2)
        self._names = {i: name for name, i in fleet.robots.items()}
        # robot -> the first step its current connection takes part in (its Welcome's next_step),
        # and the latest step it has contributed to on it
        self._first_step: dict[int, int] = {}
        self._latest: dict[int, int] = {}

    def close(self) -> None:
        self.executor.shutdown(wait=True)
        self.amap.close()
        if self._pending is not None:
            self._pending[1].close()
            self._pending = None

    # --- keys ---------------------------------------------------------------------
    def peers(self, index: int) -> list[int]:
        """Robots whose keys robot ``index`` needs: itself, the owners of the blocks it
        contributes to and the other contributors to its own blocks (sealing pairs)."""
        lay = self.fleet.layout
        out = {index, *lay.encrypts_to(index)}
        out |= {c for b in lay.blocks_of(index) for c in lay.blocks[b].contributors}
        return sorted(out)

    def _statements(self, index: int) -> tuple[bytes, ...]:
        return tuple(self.keys[i].blob for i in self.peers(index))

    def contribution_keys(self, index: int, msg: Contribution) -> list | None:
        """The public key of each ciphertext's block owner, or None if ``msg`` is stale.

        Stale: made under a key set in which one of its blocks' owners had a
        key that a re-key has since replaced (it crossed the KeyUpdate on the
        wire). Raises ValueError for an epoch this runner never announced.
        """
        if msg.key_epoch > self.keys.epoch:
            raise ValueError(f"key epoch {msg.key_epoch} is ahead of the fleet's {self.keys.epoch}")
        owners = [self.fleet.layout.blocks[b].owner for b in self._contrib_blocks[index]]
        if any(self.keys[o].serial > msg.key_epoch for o in owners):
            return None
        return [self.keys[o].public_key() for o in owners]

    def rekey(self, new: FleetBundle) -> list[int]:
        """Build the tables of a re-keyed bundle (slow: call from a worker thread) and queue
        the swap for the next step boundary. Returns the robots whose key changed."""
        if new.layout != self.fleet.layout or new.robots != self.fleet.robots:
            raise ValueError("a re-key may change keys and columns only, not the layout or the robots")
        # The robots' rule, applied here too: a changed key needs a higher serial (StatementError,
        # a ValueError, for a replayed or retired one), so the whole bundle is checked first.
        trial = KeySet(self.keys.fleet_id, self.keys.statements.values())
        changed = [i for i in range(self.fleet.vehicles) if trial.update(new.bundle.keys[i])]
        if not changed:
            return []
        amap = EncryptedAffineMap(new.layout, list(new.bundle.keys.moduli(new.vehicles)), new.columns,
                                  window=self._window, workers=self._workers)
        self._pending = (new, amap)
        return changed

    def swap_keys(self) -> bool:
        """Between steps: put a built re-key in force and tell every connected robot."""
        if self._pending is None or self.current is not None:
            return False
        new, amap = self._pending
        self._pending = None
        old_keys, old_map = self.keys, self.amap
        self.fleet, self.keys, self.amap = new, new.bundle.keys, amap
        old_map.close()
        for i, conn in list(self.conns.items()):
            if conn.key_fingerprint not in (None, self.keys[i].fingerprint):
                conn.drop("rekeyed", "this robot's key was replaced; connect with the new key store")
                continue
            conn.send(KeyUpdate(fleet_id=self.fleet.fleet_id, keys=self._statements(i), key_epoch=self.keys.epoch))
        log.info("event=rekeyed fleet=%s epoch=%d->%d", self.fleet.fleet_id, old_keys.epoch, self.keys.epoch)
        return True

    # --- membership -------------------------------------------------------------
    def welcome(self, index: int) -> Welcome:
        """The Welcome for robot ``index`` (public layout facts and budgets)."""
        lay = self.fleet.layout
        next_step = self.current.k + 1 if self.current is not None else self.last_closed + 1
        self._first_step[index] = next_step
        return Welcome(fleet_id=self.fleet.fleet_id, robot_index=index,
                       slot_counts=tuple(len(g) for g in self.fleet.groups), ciphertext_width=self.width,
                       ciphertexts_per_contribution=len(self._contrib_blocks[index]),
                       step_period_ms=self.fleet.step_period_ms, step_budget_ms=self.step_budget_ms,
                       max_iter_per_step=self.max_iter, next_step=next_step, keys=self._statements(index),
                       key_epoch=self.keys.epoch)

    def attach(self, conn: Conn) -> None:
        old = self.conns.get(conn.index)
        if old is not None and old is not conn:
            log.info("event=replaced fleet=%s robot=%s old_peer=%s peer=%s",
                     self.fleet.fleet_id, conn.name, old.peer, conn.peer)
            old.drop("replaced", "a newer connection of this robot took over")
        self.conns[conn.index] = conn
        self._latest.pop(conn.index, None)

    def detach(self, conn: Conn) -> None:
        if self.conns.get(conn.index) is conn:
            del self.conns[conn.index]
            step = self.current
            if step is not None and step.dropped is None:
                step.dropped = f"robot {conn.name} disconnected"
                step.changed.set()

    # --- messages from robots ----------------------------------------------------
    def on_contribution(self, conn: Conn, msg: Contribution) -> None:
        """A contribution already checked by the state machine and the crypto layer."""
        self._latest[conn.index] = max(msg.step, self._latest.get(conn.index, -1))
        step = self.current
        if step is not None and msg.step == step.k:
            step.contributions[conn.index] = msg
            if len(step.contributions) == self.fleet.vehicles:  # the waiter wakes once, when all are in
                step.changed.set()
            return
        if msg.step <= self.last_closed:  # crossed a degraded StepResult on the wire
            self.late_messages += 1
            return
        self.queued.setdefault(msg.step, {})[conn.index] = msg
        if step is None:
            self._open(msg.step)

    def on_answer(self, conn: Conn, msg: RoundAnswer) -> str | None:
        """Record a round answer; returns an error reason for an implausible one."""
        mu_plus = msg.mu_plus  # a tuple of floats (the message checked them): no array for a few entries
        if mu_plus and (min(mu_plus) < 0.0 or max(mu_plus) >= self._bound):
            return "mu_plus must be projected (>= 0) and within the layout's bound"
        step = self.current
        if step is not None and msg.step == step.k and msg.round == step.round:
            step.answers[conn.index] = msg
            if len(step.answers) == len(self.fleet.groups):
                step.changed.set()
        else:
            self.late_messages += 1
        return None

    def on_late(self) -> None:
        self.late_messages += 1

    # --- one step -----------------------------------------------------------------
    def _open(self, k: int) -> None:
        now = time.monotonic()
        step = _Step(k, now, now + self.budget_s)
        step.contributions.update(self.queued.pop(k, {}))
        self.queued = {s: c for s, c in self.queued.items() if s > k}
        self.current = step
        self._task = asyncio.get_running_loop().create_task(self._run(step))

    async def _run(self, step: _Step) -> None:
        timing = {"compute": 0.0, "contrib": 0.0, "wait": 0.0}
        mu, rounds, status, reason = self.mu, 0, "ok", ""
        try:
            mu, rounds, status = await self._solve(step, timing)
            reason = step.note
        except _StepAbort as exc:
            status, reason, rounds = exc.status, exc.reason, exc.rounds
            mu = exc.mu if exc.mu is not None else self.mu
        except Exception as exc:  # a bug must not take the other fleets down
            log.exception("event=step_failed fleet=%s step=%d", self.fleet.fleet_id, step.k)
            status, reason = "degraded", f"coordinator error: {type(exc).__name__}"
        self._close(step, mu, rounds, status, reason, timing)

    async def _wait(self, step: _Step, done: Callable[[], bool], what: str) -> None:
        """Wait until ``done()``, a robot drops, or the deadline (raises :class:`_StepAbort`).

        ``step.changed`` is set when the last awaited message arrives, when a
        robot drops, or at the deadline (:func:`pmpc.event_wait.wait_event`).
        """
        while not done():
            if step.dropped is not None:
                raise _StepAbort(step.dropped)
            if step.deadline - time.monotonic() <= 0:
                raise _StepAbort(what, "late")
            step.changed.clear()
            await wait_event(step.changed, step.deadline)

    async def _solve(self, step: _Step, timing: dict[str, float]) -> tuple[np.ndarray, int, str]:
        V = self.fleet.vehicles
        missing = [name for name, i in self.fleet.robots.items() if i not in self.conns]
        if missing:
            raise _StepAbort(f"robot(s) {', '.join(missing)} not connected")
        t0 = time.monotonic()
        try:
            await self._wait(step, lambda: len(step.contributions) == V, "contributions")
        except _StepAbort as exc:
            if exc.status == "late":
                absent = [n for n, i in self.fleet.robots.items() if i not in step.contributions]
                raise _StepAbort(f"no contribution in time from {', '.join(absent)}") from None
            raise
        finally:  # a step that ends here spent its time waiting for contributions: say so
            timing["contrib"] = time.monotonic() - t0
        by_block: dict[int, list[int]] = {b: [] for b in range(len(self.fleet.layout.blocks))}
        for i, msg in step.contributions.items():
            for b, c in zip(self._contrib_blocks[i], msg.ciphertexts):
                by_block[b].append(c)
        await self._compute(timing, self.amap.begin_step, by_block)
        return await self._rounds(step, timing)

    async def _compute(self, timing: dict[str, float], fn, *args):
        def timed():
            t = time.perf_counter()
            out = fn(*args)
            return out, time.perf_counter() - t
        out, dt = await asyncio.get_running_loop().run_in_executor(self.executor, timed)
        timing["compute"] += dt
        return out

    async def _rounds(self, step: _Step, timing: dict[str, float]) -> tuple[np.ndarray, int, str]:
        groups = self.fleet.groups
        limit = HARD_ITERATION_CAP if not self.max_iter else min(self.max_iter, HARD_ITERATION_CAP)
        momentum = self.momentum if self.fleet.carry_momentum else Momentum(accelerated=self.fleet.accelerated)
        mu = self.mu.copy()
        y = mu.copy()
        rounds = 0
        while rounds < limit:
            first = rounds == 0
            now = time.monotonic()
            if not self.clock.fits(first, step.deadline - now, now):
                step.note = f"round {rounds + 1} would end past the step's deadline"
                return mu, rounds, "cut"
            t_round = time.monotonic()
            try:
                results = await self._compute(timing, self.amap.apply, y)
            except PackedError as exc:  # y outside the layout's bound: the step cannot be encrypted
                raise self._abort(f"public point out of range: {exc}", mu, rounds) from None
            rounds += 1
            try:
                updates = await self._round(step, rounds, results, y, timing, mu)
            except _StepAbort as exc:
                if exc.status == "late":  # a lower bound of what the round needed: still worth knowing
                    self.clock.record(first, time.monotonic() - t_round, time.monotonic())
                raise
            self.clock.record(first, time.monotonic() - t_round, time.monotonic())
            mu_plus, converged, restart_sum = combine(updates)
            if converged:
                return mu_plus, rounds, "ok"
            y = momentum.next_point(mu_plus, mu, restart_sum)
            mu = mu_plus
        return mu, rounds, "cut"  # budget (or the hard cap) reached unconverged

    def _modes(self, step: _Step) -> tuple[str, ...]:
        """Every robot's drive mode as its contribution to ``step`` stated it.

        Relayed so that a robot whose predecessor does not drive the joint plan
        (fallback, brake, or no contribution at all: killed, restarting,
        disconnected) stops trusting the plan's prediction of it. The
        coordinator learns these bits anyway, from the contributions.
        """
        return tuple(step.contributions[i].mode if i in step.contributions else "absent"
                     for i in range(self.fleet.vehicles))

    @staticmethod
    def _abort(reason: str, mu: np.ndarray, rounds: int, status: str = "degraded") -> _StepAbort:
        return _StepAbort(reason, status, mu, rounds)

    async def _round(self, step: _Step, r: int, results, y: np.ndarray, timing: dict[str, float],
                     mu: np.ndarray) -> list[RobotUpdate]:
        step.round, step.answers = r, {}
        left = max(0, int((step.deadline - time.monotonic()) * 1e3))
        t0 = time.monotonic()
        y_all = tuple(np.asarray(y, dtype=float).tolist())  # the whole point: robots check their results against it
        for i in range(len(self.fleet.groups)):
            conn = self.conns.get(i)
            if conn is None:
                raise self._abort(f"robot {self._names[i]} disconnected", mu, r - 1)
            sealed = tuple(step.contributions[s].sealed[pos] for s, pos in self._relay[i]) if r == 1 else ()
            req = RoundRequest(fleet_id=self.fleet.fleet_id, step=step.k, round=r, width=self.width,
                               ciphertexts=tuple(int(results[b]) for b in self._own_blocks[i]),
                               y=y_all, deadline_ms=min(left, 3_600_000), sealed=sealed)
            conn.send(req)
        try:
            await self._wait(step, lambda: len(step.answers) == len(self.fleet.groups), "answers")
        except _StepAbort as exc:
            if exc.status == "late":
                slow = [n for n, i in self.fleet.robots.items() if i not in step.answers]
                raise self._abort(f"deadline in round {r}: waiting for {', '.join(slow)}", mu, r - 1,
                                  "late") from None
            raise self._abort(exc.reason, mu, r - 1) from None
        finally:
            timing["wait"] += time.monotonic() - t0
        return [RobotUpdate(np.asarray(step.answers[i].mu_plus), step.answers[i].converged, step.answers[i].s)
                for i in range(len(self.fleet.groups))]

    def _close(self, step: _Step, mu: np.ndarray, rounds: int, status: str, reason: str,
               timing: dict[str, float]) -> None:
        if status in ("late", "degraded"):
            self.misses += 1
        self.mu = np.asarray(mu, dtype=float)
        self.last_closed = step.k
        self.current = None
        self.steps += 1
        result = StepResult(fleet_id=self.fleet.fleet_id, step=step.k, mu=tuple(self.mu.tolist()),
                            rounds=min(rounds, 65535), status=status, reason=reason[:256],
                            modes=self._modes(step))
        for i, conn in list(self.conns.items()):
            # A robot that joined while this step ran, or has already contributed to a later
            # one (it joined between steps on a later clock tick), is past this step: the
            # result is not part of its conversation (sending it would break the protocol).
            if self._first_step.get(i, 0) <= step.k and self._latest.get(i, -1) <= step.k:
                conn.send(result)
        m = StepMetrics(self.fleet.fleet_id, step.k, status, rounds, time.monotonic() - step.opened,
                        timing["compute"], timing["contrib"], timing["wait"], self.misses, reason)
        if status != "ok" and status != "cut":
            log.warning("event=step_miss fleet=%s step=%d status=%s reason=%r", m.fleet, m.step, status, reason)
        if self.on_metrics is not None:
            self.on_metrics(m)
        self.swap_keys()
        nxt = min(self.queued) if self.queued else None
        if nxt is not None:
            self._open(nxt)
