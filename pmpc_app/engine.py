"""In-process driver of the packed encrypted PMPC iteration (replicate and bench).

It plays every party on one machine and keeps their roles apart:

- fleet owner (offline, :class:`Engine` constructor): plans the packed
  layout for the QP's shape, encrypts ``eta H_mu`` by column blocks, each
  block under its owner's key (CRT encryption, it holds the keys), hands
  the coordinator only ciphertexts, the public keys and the layout, and
  every robot its key and its slice ``eta G_i``;
- coordinator: :class:`coordinator.affine.EncryptedAffineMap`;
- robots: :class:`onboard.rounds.RobotRounds` (fresh contributions with
  pooled obfuscators, each under its block owner's key, their randomness
  sealed for the blocks' owners with pair keys, :mod:`pmpc.crypto.sealed`;
  decrypt own block by tracking from the first round on, as the robots do).

One key per robot or one for all (give one key pair): the same
code either way, so a bench can set the two side by side.

Every ciphertext that crosses a party boundary goes through the wire format
(bytes out, validated parse in), as it would over the network.

The iteration itself is the lead's solver loop (:mod:`pmpc.control.dual`):
:meth:`Engine.solve_step` passes the encrypted map as the solver's
``affine`` and the solver runs projection, stop test and momentum from
:mod:`pmpc.dualstep`, so the sequence of operations and the iteration
counts are those of the plaintext run; only the affine map's arithmetic
moves under encryption.

The packing itself (layout, encrypted columns) is the fleet owner's, shared
with ``pmpc provision``: :mod:`pmpc.packing`. This module plays every party
at once, so it belongs to the app layer: no tower imports it.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from coordinator.affine import EncryptedAffineMap
from onboard.rounds import RobotRounds
from pmpc.crypto.paillier_raw import RawPrivateKey, RawPublicKey, release_gil_in_this_thread
from pmpc.crypto.pool import ObfuscatorPool
from pmpc.crypto.sealed import Sealer, new_pair_keys
from pmpc.crypto.tracked import column_inverse
from pmpc.crypto.validate import receive
from pmpc.packing import encrypt_columns, plan_qp_layout
from pmpc.wire.messages import ciphertext_width
from pmpc.wire.packed import KIND_COLUMN, KIND_CONTRIB, KIND_RESULT, PackedCiphertext, PackedLayout, key_fingerprint

__all__ = ["Engine", "EngineStats"]

#: The fleet id the in-process engine binds into its sealed blobs.
ENGINE_FLEET_ID = "engine"


@dataclass
class EngineStats:
    """Timings (seconds). Per-iteration lists: coordinator, slowest robot's decrypt."""

    offline_s: float = 0.0
    pool_fill_s: float = 0.0
    contrib_s: list[float] = field(default_factory=list)
    contrib_total_s: list[float] = field(default_factory=list)
    coord_s: list[float] = field(default_factory=list)
    decrypt_s: list[float] = field(default_factory=list)
    fold_s: list[float] = field(default_factory=list)
    #: Per round: (first round of its step?, every robot's CPU time for it, robot order).
    robot_cpu_s: list[tuple[bool, list[float]]] = field(default_factory=list)
    #: Each robot's CPU time carrying its trackers to the next step's start, between steps.
    robot_prepare_cpu_s: list[float] = field(default_factory=list)

    def summary(self) -> dict:
        def mean(xs: list[float]) -> float:
            return float(np.mean(xs)) if xs else 0.0
        return {"offline_s": self.offline_s, "pool_fill_s": self.pool_fill_s,
                "online_contrib_s_per_step": mean(self.contrib_s),
                "coord_s_per_iter": mean(self.coord_s), "decrypt_s_per_iter": mean(self.decrypt_s),
                "coord_fold_s_per_step": mean(self.fold_s),
                "iterations": len(self.coord_s), "steps": len(self.contrib_s)}


class Engine:
    """Packed Paillier engine for one QP (see module docstring).

    Args:
        qp: a :class:`pmpc.control.qp.PlatoonQP`.
        keypairs: phe ``(public, private)`` key pairs, one per robot (its
            own key), or a single pair that every robot shares.
        window: fixed-base window bits at the coordinator.
        coord_workers: coordinator processes sharing the multiplications
            (:class:`coordinator.affine.EncryptedAffineMap`; ``None``: as many
            as pay for themselves).
        offline_workers: threads for the offline column encryptions.
        pool_size: obfuscators each robot keeps ready; ``background=True``
            refills them from a thread (off the critical path).
        robot_workers: threads for the robots' decryptions (they run on
            separate boards in reality; > 1 shortens a one-machine run, 1
            gives clean per-robot timings).
        track: robots decrypt by tracking the results' randomness (one half
            decryption per step, :mod:`pmpc.crypto.tracked`); ``False``
            gives every result its own half decryption.
        seal: robots seal their contributions' randomness for the blocks'
            owners (pair keys made here, as ``pmpc provision`` does), who
            then track the first result of a step too; ``False`` is a
            fleet provisioned before pair keys (first results half-decrypted).
    """

    def __init__(self, qp, keypairs: Sequence[tuple], *, h_frac_bits: int = 46, y_frac_bits: int | None = None,
                 int_bits: int | None = None, guard_bits: int = 8, mode: str = "auto",
                 window: int | None = None, coord_workers: int | None = 1, pool_size: int = 8,
                 background: bool = False, robot_workers: int = 1,
                 offline_workers: int = 2, track: bool = True, seal: bool = True) -> None:
        t0 = time.perf_counter()
        self.qp = qp
        V = len(qp.G)
        if len(keypairs) not in (1, V):
            raise ValueError(f"{len(keypairs)} key pairs for {V} robots (give one per robot, or one)")
        shared = [RawPrivateKey(pk, sk) for pk, sk in keypairs]
        #: Robot i's key (the same object for every robot when the fleet shares one).
        self.keys = shared * V if len(shared) == 1 else shared
        self.per_robot_keys = len(shared) > 1
        self.public_keys = [k.phe for k in self.keys]
        self.stats = EngineStats()
        self.layout: PackedLayout = plan_qp_layout(
            qp, self.keys[0].key_bits, h_frac_bits=h_frac_bits, y_frac_bits=y_frac_bits,
            int_bits=int_bits, guard_bits=guard_bits, mode=mode)
        columns = self._encrypt_columns(offline_workers)
        self.coordinator = EncryptedAffineMap(self.layout, [int(k.n) for k in self.keys], columns,
                                              window=window, workers=coord_workers)
        self.stats.offline_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        pair_keys = new_pair_keys(self.layout) if seal and track else None
        self._pools: list[ObfuscatorPool] = []
        self.robots = [self._robot(i, G, columns, pair_keys, pool_size, background, track)
                       for i, G in enumerate(qp.G)]
        self.stats.pool_fill_s = time.perf_counter() - t1
        self._iteration = 0
        self._round = 0  # rounds of the current step so far
        self._step = -1  # control steps begun
        self._relay: dict[int, list[bytes]] = {}  # owner -> the sealed blobs of its round 1
        self._robot_pool = (ThreadPoolExecutor(robot_workers, thread_name_prefix="pmpc-robot",
                                               initializer=release_gil_in_this_thread)
                            if robot_workers > 1 else None)

    def _robot(self, i: int, G, columns, pair_keys, pool_size: int, background: bool, track: bool) -> RobotRounds:
        """Robot ``i``: its key and pool, a public key and pool per other owner it encrypts to."""
        key, lay = self.keys[i], self.layout
        pools = [ObfuscatorPool(key, pool_size)]
        peers = {}
        if self.per_robot_keys:
            for o in lay.encrypts_to(i):
                pub = RawPublicKey(self.public_keys[o])
                peers[o] = (pub, ObfuscatorPool(pub, pool_size))
                pools.append(peers[o][1])
        for pool in pools:
            pool.fill()
            if background:
                pool.start()
        # The owner's T_j^-1 of each own column, as a key store carries them (no ciphertexts).
        own = {(b, j): column_inverse(key, columns[(b, j)])
               for b in lay.blocks_of(i) for j in lay.blocks[b].cols} if track else None
        width = ciphertext_width(int(key.n))
        sealer = Sealer(ENGINE_FLEET_ID, i, pair_keys, width, key.n2) if pair_keys is not None else None
        self._pools += pools
        return RobotRounds(i, lay, key, self.qp.eta * np.asarray(G), pools[0],
                           inverses=own, sealer=sealer, peers=peers)

    def close(self) -> None:
        """Stop worker and refill threads."""
        for pool in self._pools:
            pool.stop()
        if self._robot_pool is not None:
            self._robot_pool.shutdown(wait=True)
            self._robot_pool = None
        self.coordinator.close()
        for key in set(self.keys):
            key.close()

    # --- offline ---------------------------------------------------------------
    def _encrypt_columns(self, workers: int) -> dict[tuple[int, int], int]:
        """Fleet owner encrypts every (block, column); the coordinator parses the bytes."""
        out = {}
        for data in encrypt_columns(self.qp, self.keys, self.layout, workers):
            ct = receive(data, self.public_keys, self.layout, KIND_COLUMN)
            out[(ct.block, ct.index)] = ct.value
        return out

    # --- one control step --------------------------------------------------------
    def begin_step(self, states: Sequence[np.ndarray], mu0: np.ndarray | None = None) -> None:
        """Robots contribute (fresh packed encryptions); the coordinator folds them.

        ``mu0``: the point the step starts from (the previous step's ``mu``,
        which a robot learns from the StepResult): the robots carry their
        trackers there first, between steps (:meth:`RobotRounds.prepare`,
        its CPU time in ``stats.robot_prepare_cpu_s``, not in the rounds').
        """
        lay, times = self.layout, []
        if mu0 is not None:
            for robot in self.robots:
                cpu0 = time.thread_time()
                robot.prepare(mu0)
                self.stats.robot_prepare_cpu_s.append(time.thread_time() - cpu0)
        by_block: dict[int, list[int]] = {b: [] for b in range(len(lay.blocks))}
        sent, sealed = [], {}
        self._step += 1
        for robot, s in zip(self.robots, states):
            t = time.perf_counter()
            sent += [ct.to_bytes(lay.key_bits) for ct in robot.contributions(s, self._step)]
            times.append(time.perf_counter() - t)
            sealed.update({(b, robot.index): blob for b, blob in zip(robot.contrib_blocks, robot.sealed_out)})
        t = time.perf_counter()
        for data in sent:
            ct = receive(data, self.public_keys, lay, KIND_CONTRIB)
            by_block[ct.block].append(ct.value)
        self.coordinator.begin_step(by_block)
        # The coordinator relays the opaque blobs to each block's owner with round 1.
        self._relay = {r.index: [sealed[key] for key in r.sealed_from] for r in self.robots}
        self._round = 0
        self.stats.fold_s.append(time.perf_counter() - t)
        self.stats.contrib_s.append(max(times))
        self.stats.contrib_total_s.append(sum(times))

    def affine(self, y: np.ndarray) -> np.ndarray:
        """One encrypted iteration: coordinator map, then every robot decrypts its group."""
        lay = self.layout
        t = time.perf_counter()
        results = self.coordinator.apply(y)
        wire = [PackedCiphertext(KIND_RESULT, b, self._iteration & 0xFFFFFFFF,
                                 key_fingerprint(self.keys[lay.blocks[b].owner].n), int(c)).to_bytes(lay.key_bits)
                for b, c in enumerate(results)]
        self.stats.coord_s.append(time.perf_counter() - t)
        self._iteration += 1
        self._round += 1
        first = self._round == 1

        def robot_round(robot: RobotRounds) -> tuple[list[int], np.ndarray, float, float]:
            t0, cpu0 = time.perf_counter(), time.thread_time()
            got = {b: receive(wire[b], self.public_keys, lay, KIND_RESULT) for b in robot.own_blocks}
            if first:
                robot.receive_sealed(self._step, self._relay[robot.index])
            values = robot.decrypt(got, y, self._step)
            rows = [r for b in robot.own_blocks for r in lay.blocks[b].rows]
            return rows, values, time.perf_counter() - t0, time.thread_time() - cpu0

        if self._robot_pool is None:
            rounds = [robot_round(r) for r in self.robots]
        else:
            rounds = list(self._robot_pool.map(robot_round, self.robots))
        mu_tilde = np.empty(lay.n_mu)
        for rows, values, _, _ in rounds:
            mu_tilde[rows] = values
        self.stats.decrypt_s.append(max(r[2] for r in rounds))
        self.stats.robot_cpu_s.append((first, [r[3] for r in rounds]))
        return mu_tilde

    def solve_step(self, states: Sequence[np.ndarray], mu0: np.ndarray, solver,
                   max_iter: int | None = None, momentum=None):
        """One control step through the engine; returns the solver's ``StepSolution``.

        ``solver`` is a :class:`pmpc.control.dual.DualSolver`; ``momentum`` as
        in its ``solve`` (carried across steps by solvers that carry it).
        ``H_mu`` and ``c_mu`` are deliberately not passed: the solver can
        only use the encrypted map.
        """
        self.begin_step(states, mu0)
        qp = self.qp
        return solver.solve(None, None, qp.eta, qp.params.delta, qp.groups, mu0, max_iter,
                            affine=self.affine, momentum=momentum, mu_max=qp.params.mu_max)

    def step_fn(self, solver):
        """A step function for :func:`pmpc.control.closed_loop.run_closed_loop`."""
        momentum = solver.new_momentum()

        def step(qp, states, mu0, max_iter):
            return self.solve_step(states, mu0, solver, max_iter, momentum)

        return step
