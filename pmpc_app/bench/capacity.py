"""Capacity bench: how many fleets one coordinator process (and one host) holds at 10 Hz.

``pmpc bench --capacity`` in three parts, all in this run:

1. **Record** real robots' traffic: a fleet is provisioned (real keys of
   the requested size), an in-process coordinator serves it and one real
   :class:`onboard.pmpc_client.PmpcClient` per robot drives the thesis's
   closed loop (double integrators from the fleet's start gaps) for
   ``record_steps`` steps; every Contribution (fresh encryptions, sealed
   blobs, mode, key epoch) and every RoundAnswer the coordinator received is
   kept.
2. **Bound**: the encrypted arithmetic alone, on one core: the fleet's
   :class:`coordinator.affine.EncryptedAffineMap` folds each recorded step's
   contributions and runs its recorded number of rounds; its thread CPU per
   fleet-step gives the bound ``100 ms / CPU per fleet-step`` fleets per core.
3. **Load**: F fleets are provisioned with the same Paillier keys (each its
   own fleet id, CA, certificates and key statements), one ``pmpc
   coordinator serve`` process serves them all (pinned to one core for the
   one-process figure; ``--workers N`` for a host), and the load generator,
   one process of plain TLS clients (on the default event loop), replays the recording: every
   robot of every fleet contributes at each boundary of the wall clock's
   0.1 s grid (robots are NTP-synchronised, so fleets step together: the
   hard case), answers each round with the recorded answer and waits for the
   StepResult. The largest F whose fleet-steps have p99 <= 80 ms (from the
   boundary to the last robot's StepResult) and <= 0.5 % late (status late
   or degraded, or no result before the next boundary) is "held".

Freshness: the coordinator checks a contribution's step number (strictly
increasing per connection), its ciphertexts (range, ``gcd(c, n) = 1``, each
under its block owner's key) and its key epoch; it keeps no memory of the
ciphertexts it saw, and could not tell a replayed ciphertext from a fresh one
without one (a robot's fresh randomness protects the robot, it is not the
coordinator's to check). So replaying recorded steps cyclically, renumbered
on the wall clock, passes every check the coordinator makes, and it sees
``record_steps`` distinct contributions per robot before one repeats. The
replayed answers carry the recorded ``converged`` flags, so each step runs
the recorded number of rounds (as long as the iteration budget allows).

The coordinator's CPU is read from ``/proc`` (its process and its workers),
the generator's with :func:`time.process_time`, each reported apart.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from pmpc import event_loop
from pmpc_app.child_lifetime import end_with_parent

__all__ = ["Recording", "record", "arithmetic_ms_per_step", "run_capacity_bench", "format_report"]

PERIOD_S = 0.1
P99_MAX_MS = 80.0
LATE_MAX_PCT = 0.5
DEFAULT_MAX_FLEETS = 24   # fleets provisioned per V at most (each is a provisioning run)


@dataclass
class Recording:
    """What one real fleet's robots sent the coordinator, step by step."""

    vehicles: int
    contributions: list[list]              # [step][robot] -> Contribution
    answers: list[dict[int, list]]         # [step] {round: [robot] -> RoundAnswer}
    points: list[list[tuple]] = field(default_factory=list)   # [step][round] -> public point y

    @property
    def rounds(self) -> list[int]:
        return [max(a) if a else 0 for a in self.answers]


# ----------------------------------------------------------------------------- 1. record

def _fleet_copy(base: Path, name: str, folder: Path) -> Path:
    """The fleet file ``base`` under another fleet id (its robot file made absolute)."""
    import yaml

    doc = yaml.safe_load(base.read_text())
    doc["name"] = name
    doc["robot"] = str((base.parent / doc["robot"]).resolve())
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _serve_in_thread(service):
    """Run ``service`` on its own event loop in a daemon thread; returns (loop, stop event, thread)."""
    loop = asyncio.new_event_loop()
    box: dict = {}
    ready = threading.Event()

    def main() -> None:
        asyncio.set_event_loop(loop)
        box["stop"] = asyncio.Event()
        loop.run_until_complete(service.start())
        ready.set()
        loop.run_until_complete(service.serve(box["stop"]))

    thread = threading.Thread(target=main, daemon=True)
    thread.start()
    if not ready.wait(60):
        raise RuntimeError("the recording coordinator did not start")
    return loop, box["stop"], thread


def _hook(runner, contributions: dict, answers: dict, points: dict) -> None:
    """Keep every message the runner accepts (the protocol and crypto checks passed)
    and every public point its encrypted map is evaluated at."""
    on_contribution, on_answer, apply = runner.on_contribution, runner.on_answer, runner.amap.apply

    def evaluate(y):
        points.setdefault(runner.current.k, []).append(tuple(float(v) for v in y))
        return apply(y)

    def contribution(conn, msg):
        contributions[(msg.step, conn.index)] = msg
        return on_contribution(conn, msg)

    def answer(conn, msg):
        answers[(msg.step, msg.round, conn.index)] = msg
        return on_answer(conn, msg)

    runner.on_contribution, runner.on_answer, runner.amap.apply = contribution, answer, evaluate


def _drive(clients, fleet, steps: int) -> None:
    """The closed loop through real clients: double integrators from the fleet's start."""
    V = len(clients)
    pos = -np.concatenate([[0.0], np.cumsum(fleet.start_gaps_m)])
    vel = np.array(fleet.start_speeds_mps, float)
    for k in range(steps):
        outs: list = [None] * V

        def go(i: int) -> None:
            m = clients[i].model
            s = m.local_state(None if i == 0 else float(pos[i - 1] - pos[i]), float(vel[i]))
            outs[i] = clients[i].step(k, m.slice.contribution(s), time.monotonic() + 30.0)

        threads = [threading.Thread(target=go, args=(i,)) for i in range(V)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if any(o is None or o.mu is None for o in outs):
            raise RuntimeError(f"recording step {k}: a robot got no result: {[o and o.status for o in outs]}")
        acc = np.array([clients[i].model.slice.inputs(outs[i].mu, float(vel[i]))[0] for i in range(V)])
        pos, vel = pos + PERIOD_S * vel, np.maximum(0.0, vel + PERIOD_S * acc)


def record(fleet_result, fleet, steps: int, max_iter_per_step: int) -> Recording:
    """Run ``steps`` closed-loop steps of real clients against an in-process coordinator."""
    from coordinator.bundle import load_fleet_bundle
    from coordinator.service import CoordinatorService
    from onboard.pmpc_client import PmpcClient
    from pmpc.crypto.keystore import load_robot_store

    bundle = load_fleet_bundle(fleet_result.coordinator_dir)
    service = CoordinatorService([bundle], "127.0.0.1", 0, step_budget_ms=30_000,
                                 max_iter_per_step=max_iter_per_step)
    contributions: dict = {}
    answers: dict = {}
    points: dict = {}
    _hook(service.runners[bundle.fleet_id], contributions, answers, points)
    loop, stop, thread = _serve_in_thread(service)
    clients = []
    try:
        address = f"127.0.0.1:{service.port}"
        clients = [PmpcClient(load_robot_store(fleet_result.robot_dirs[n]), address) for n in fleet.robots]
        if not all(c.wait_connected(30) for c in clients):
            raise RuntimeError("recording: a robot did not connect")
        _drive(clients, fleet, steps)
    finally:
        for c in clients:
            c.close()
        loop.call_soon_threadsafe(stop.set)
        thread.join(60)
    V = len(fleet.robots)
    rec = Recording(V, [], [])
    for k in range(steps):
        rec.contributions.append([contributions[(k, i)] for i in range(V)])
        by_round: dict[int, list] = {}
        for (s, r, i), msg in answers.items():
            if s == k:
                by_round.setdefault(r, [None] * V)[i] = msg
        rec.answers.append({r: a for r, a in by_round.items() if all(x is not None for x in a)})
        rec.points.append(points.get(k, []))
    return rec


# ----------------------------------------------------------------------------- 2. bound

def arithmetic_ms_per_step(bundle_dir: Path, rec: Recording) -> float:
    """Thread CPU of the encrypted arithmetic alone per fleet-step: fold + the recorded rounds.

    Each round is evaluated at the public point the recording coordinator
    used in it, in order: the column tables' cost depends on how far ``y``
    moved since the last round (:class:`coordinator.column_tables.ColumnPart`),
    so one point repeated for every round would make the later rounds
    nearly free and the bound too high.
    """
    from coordinator.affine import EncryptedAffineMap
    from coordinator.bundle import load_fleet_bundle

    fleet = load_fleet_bundle(bundle_dir)
    moduli = list(fleet.bundle.keys.moduli(fleet.vehicles))
    amap = EncryptedAffineMap(fleet.layout, moduli, fleet.columns, workers=1)
    blocks = [fleet.contribution_blocks(i) for i in range(fleet.vehicles)]
    try:
        cpu = []
        for contribs, points in zip(rec.contributions, rec.points):
            by_block: dict[int, list[int]] = {b: [] for b in range(len(fleet.layout.blocks))}
            for i, msg in enumerate(contribs):
                for b, c in zip(blocks[i], msg.ciphertexts):
                    by_block[b].append(c)
            t0 = time.thread_time()
            amap.begin_step(by_block)
            for y in points:
                amap.apply(y)
            cpu.append(time.thread_time() - t0)
        return float(1e3 * np.mean(cpu))
    finally:
        amap.close()


# ----------------------------------------------------------------------------- 3. load

@dataclass
class _FleetLoad:
    fleet_id: str
    server_name: str
    stores: list                       # robot key stores, index order
    sent: dict[int, float] = field(default_factory=dict)       # step -> boundary time
    got: dict[int, list] = field(default_factory=dict)         # step -> [(time, status)]


class _ReplayRobot:
    """One robot's TLS connection replaying the recording (no crypto of its own)."""

    def __init__(self, load: _FleetLoad, index: int, rec: Recording) -> None:
        self.load, self.index, self.rec = load, index, rec
        self.side = None
        self.writer = None
        self.welcome = None

    async def connect(self, host: str, port: int) -> None:
        from pmpc.crypto.tls import client_context
        from pmpc.wire.messages import Join, RobotSide, Welcome

        store = self.load.stores[self.index]
        t = store.tls_paths
        ctx = client_context(t["ca"], t["cert"], t["key"])
        self.reader, self.writer = await asyncio.open_connection(host, port, ssl=ctx,
                                                                 server_hostname=self.load.server_name)
        self.side = RobotSide()
        info = store.info
        self.writer.write(self.side.send(Join(fleet_id=info.fleet_id, robot=info.robot,
                                              key_fingerprint=info.fingerprint)))
        ev = await self._next()
        if not isinstance(ev, Welcome):
            raise RuntimeError(f"{info.fleet_id}/{info.robot}: no Welcome: {ev!r}")
        self.welcome = ev

    async def _next(self):
        from pmpc.wire.messages import NEED_DATA

        while True:
            ev = self.side.next_event()
            if ev is not NEED_DATA:
                return ev
            self.side.receive_data(await self.reader.read(1 << 16))

    def contribute(self, k: int) -> None:
        from pmpc.wire.messages import Contribution, State

        if self.side.state is not State.READY:   # still in the previous step: a real robot skips too
            return
        rec = self.rec.contributions[k % len(self.rec.contributions)][self.index]
        self.writer.write(self.side.send(Contribution(
            fleet_id=self.welcome.fleet_id, step=k, width=self.welcome.ciphertext_width,
            ciphertexts=rec.ciphertexts, mode=rec.mode, sealed=rec.sealed, key_epoch=self.welcome.key_epoch)))

    def _answer(self, req) -> None:
        from pmpc.wire.messages import RoundAnswer

        rounds = self.rec.answers[req.step % len(self.rec.answers)]
        last = max(rounds) if rounds else 0
        rec = rounds.get(req.round) if rounds else None
        if rec is None:   # past the recorded rounds (the recording converged there): converge now
            rec = rounds[last][self.index] if rounds else None
            mu, s = (rec.mu_plus, rec.s) if rec else ((0.0,) * self.welcome.slot_counts[self.index], 0.0)
            converged = True
        else:
            rec = rec[self.index]
            mu, s, converged = rec.mu_plus, rec.s, rec.converged
        self.writer.write(self.side.send(RoundAnswer(fleet_id=self.welcome.fleet_id, step=req.step,
                                                     round=req.round, mu_plus=mu, s=s, converged=converged)))

    async def run(self) -> None:
        from pmpc.wire.messages import CONNECTION_CLOSED, Bye, Error, RoundRequest, StepResult

        while True:
            ev = await self._next()
            if ev is CONNECTION_CLOSED or isinstance(ev, (Bye, Error)):
                return
            if isinstance(ev, RoundRequest):
                self._answer(ev)
            elif isinstance(ev, StepResult):
                self.load.got.setdefault(ev.step, []).append((time.time(), ev.status))


async def _generate(address: tuple[str, int], loads: list[_FleetLoad], rec: Recording, duration_s: float,
                    warmup_s: float) -> dict:
    robots = [_ReplayRobot(load, i, rec) for load in loads for i in range(len(load.stores))]
    await asyncio.gather(*(r.connect(*address) for r in robots))
    tasks = [asyncio.create_task(r.run()) for r in robots]
    k = int(time.time() / PERIOD_S) + 1
    start_k, end_k = k + int(warmup_s / PERIOD_S), k + int((warmup_s + duration_s) / PERIOD_S)
    cpu0 = None
    while k < end_k + 2:
        await asyncio.sleep(max(0.0, k * PERIOD_S - time.time()))
        if k == start_k:
            cpu0, wall0 = time.process_time(), time.time()
        for load in loads:
            load.sent[k] = k * PERIOD_S
        for r in robots:
            if k < end_k:
                r.contribute(k)
        if k == end_k:
            gen_cpu, wall = time.process_time() - cpu0, time.time() - wall0
        k += 1
    for r in robots:
        r.writer.close()
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    return {"start_k": start_k, "end_k": end_k, "generator_cpu_s": gen_cpu, "window_s": wall}


def _proc_cpu_s(pid: int) -> float:
    """utime + stime of ``pid`` and its live child processes (the part workers), from /proc."""
    tick = os.sysconf("SC_CLK_TCK")
    total, todo, seen = 0.0, [pid], set()
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.add(p)
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except (OSError, ValueError, IndexError):
            continue
    return total


def _score(loads: list[_FleetLoad], window: dict, vehicles: int) -> dict:
    lat, late, total = [], 0, 0
    for load in loads:
        for k in range(window["start_k"], window["end_k"]):
            total += 1
            got = load.got.get(k, [])
            t_sent = k * PERIOD_S
            done = len(got) == vehicles and all(t - t_sent < PERIOD_S for t, _ in got)
            if not done or any(s in ("late", "degraded") for _, s in got):
                late += 1
            if got:
                lat.append(1e3 * (max(t for t, _ in got) - t_sent))
    lat_a = np.array(lat) if lat else np.array([float("inf")])
    return {"fleet_steps": total, "late": late, "late_pct": 100.0 * late / max(1, total),
            "p50_ms": float(np.percentile(lat_a, 50)), "p99_ms": float(np.percentile(lat_a, 99)),
            "max_ms": float(lat_a.max())}


def child_setup(parent: int, cores: set[int] | None = None) -> None:
    """In a child between fork and exec: pin it to ``cores`` and end it with ``parent`` (the bench).

    ``PR_SET_PDEATHSIG`` (:mod:`pmpc_app.child_lifetime`) sends the child
    SIGTERM when the bench dies, however it dies (SIGKILL included, where no
    ``finally`` runs), so a killed bench never leaves its coordinator
    serving; the coordinator's SIGTERM handler shuts it down cleanly, its
    part workers end on the closed pipe.
    """
    if cores:
        os.sched_setaffinity(0, cores)
    end_with_parent(parent)


def _start_coordinator(bundles: list[Path], workers: int, cores: set[int] | None, log: Path) -> tuple:
    argv = [sys.executable, "-m", "pmpc", "coordinator", "serve", "--listen", "127.0.0.1:0",
            "--step-budget-ms", "80", "--max-iter-per-step", "8", "--workers", str(workers), "--log-level", "warning"]
    for b in bundles:
        argv += ["--bundle", str(b)]
    parent = os.getpid()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=open(log, "w"), text=True,
                            preexec_fn=lambda: child_setup(parent, cores))
    line = proc.stdout.readline()
    if not line.startswith("listening "):
        proc.kill()
        raise RuntimeError(f"the coordinator did not start: {line!r}; see {log}")
    host, port = line.split()[1].rsplit(":", 1)
    return proc, (host, int(port))


def _trial(coordinator: tuple, loads: list[_FleetLoad], rec: Recording, cores, duration_s: float) -> dict:
    """One load level: the first ``len(loads)`` fleets of a running coordinator for ``duration_s``.

    The coordinator serves every provisioned fleet for the whole search (its
    fixed-base tables are built once); fleets without robots cost it nothing.
    """
    proc, address = coordinator
    for load in loads:
        load.sent.clear()
        load.got.clear()
    gen_cores = set(range(os.cpu_count() or 1)) - (cores or set())
    if gen_cores and cores:
        os.sched_setaffinity(0, gen_cores)
    cpu0 = [0.0]

    async def main():
        task = asyncio.create_task(_generate(address, loads, rec, duration_s, warmup_s=1.0))
        await asyncio.sleep(1.0 + PERIOD_S)
        cpu0[0] = _proc_cpu_s(proc.pid)
        return await task, _proc_cpu_s(proc.pid)

    try:
        window, cpu1 = event_loop.run(main())
    finally:
        os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    out = _score(loads, window, rec.vehicles)
    coord_cpu = cpu1 - cpu0[0]
    out.update(fleets=len(loads), coordinator_cpu_s=round(coord_cpu, 3),
               coordinator_cores_busy=round(coord_cpu / window["window_s"], 3),
               coordinator_cpu_ms_per_fleet_step=round(1e3 * coord_cpu / max(1, out["fleet_steps"]), 3),
               generator_cpu_s=round(window["generator_cpu_s"], 3),
               generator_cores_busy=round(window["generator_cpu_s"] / window["window_s"], 3),
               meets=bool(out["p99_ms"] <= P99_MAX_MS and out["late_pct"] <= LATE_MAX_PCT),
               load_avg_1m=os.getloadavg()[0])
    return out


def _search(bundles, stores, rec, workers, cores, duration_s, start: int, log: Path, say) -> list[dict]:
    """Trials from ``start`` fleets up while they meet the targets (down while they do not)."""
    from coordinator.bundle import load_fleet_bundle

    loads = []
    for b, st in zip(bundles, stores):
        fb = load_fleet_bundle(b)
        loads.append(_FleetLoad(fb.fleet_id, fb.server_name, st))
    proc, address = _start_coordinator(bundles, workers, cores, log)
    trials: dict[int, dict] = {}
    try:
        f = max(1, min(start, len(bundles)))
        while 1 <= f <= len(bundles) and f not in trials:
            t = _trial((proc, address), loads[:f], rec, cores, duration_s)
            trials[f] = t
            say(f"    {f:3d} fleets: p99 {t['p99_ms']:6.1f} ms, late {t['late_pct']:5.2f} %, coordinator "
                f"{t['coordinator_cores_busy']:.2f} cores, generator {t['generator_cores_busy']:.2f} cores "
                f"(load {t['load_avg_1m']:.1f}) {'ok' if t['meets'] else 'NOT met'}")
            if t["meets"]:
                f += 1
            else:   # far off: halve (each level is a run of its own), near: one fewer
                f = max(1, f // 2) if t["late_pct"] > 20.0 and f > 2 else f - 1
                if f in trials:
                    break
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
    return [trials[k] for k in sorted(trials)]


def _provision_fleets(base: Path, vehicles: int, count: int, keypairs, key_bits: int, work: Path, say) -> tuple:
    from pmpc.crypto.keystore import load_robot_store
    from pmpc.provision import provision

    bundles, stores = [], []
    for j in range(count):
        path = _fleet_copy(base, f"cap{vehicles}-{j}", work)
        res = provision(path, work / f"cap{vehicles}-{j}", key_bits=key_bits, keypairs=keypairs)
        bundles.append(res.coordinator_dir)
        stores.append([load_robot_store(res.robot_dirs[n]) for n in res.robot_dirs])
    say(f"  provisioned {count} fleets of V = {vehicles}")
    return bundles, stores


def run_capacity_bench(vehicles: Sequence[int] = (4, 10), key_bits: int = 2048, record_steps: int = 40,
                       duration_s: float = 8.0, max_fleets: int | None = None, workers: Sequence[int] = (1, 2),
                       max_iter_per_step: int = 8, say=print) -> dict:
    """The whole bench (see the module docstring); returns its report."""
    from hw_config import load_fleet
    from pmpc.provision import generate_keys, provision
    from pmpc_app.demo.run import fleet_file

    work = Path(tempfile.mkdtemp(prefix="pmpc-capacity-"))
    cores = os.cpu_count() or 1
    report: dict = {"bench": "capacity", "key_bits": key_bits, "cpu_cores": cores,
                    "targets": {"p99_ms": P99_MAX_MS, "late_pct": LATE_MAX_PCT, "per_core_ratio": 0.6,
                                "v4_fleets_per_core": 5},
                    "load_avg_1m_start": os.getloadavg()[0],
                    # Both ends on the default loop (uvloop where installed): the generator
                    # plays every robot of every fleet in one process, and its own latency per
                    # answer is a cost real robots, each on its own board, do not add.
                    "event_loops": {"coordinator": event_loop.resolve("auto"),
                                    "generator": event_loop.resolve("auto")},
                    "cases": []}
    try:
        for V in vehicles:
            base = fleet_file(V, work)
            fleet = load_fleet(base)
            keypairs = generate_keys(V, key_bits)
            res = provision(_fleet_copy(base, f"rec{V}", work), work / f"rec{V}", key_bits=key_bits,
                            keypairs=keypairs)
            rec = record(res, fleet, record_steps, max_iter_per_step)
            arith = arithmetic_ms_per_step(res.coordinator_dir, rec)
            bound = 100.0 / arith
            say(f"V = {V}: recorded {record_steps} steps ({np.mean(rec.rounds):.1f} rounds/step); arithmetic "
                f"{arith:.2f} ms CPU per fleet-step -> bound {bound:.1f} fleets per core")
            top = min(max_fleets or DEFAULT_MAX_FLEETS, int(np.ceil(bound * cores)) + 2)
            bundles, stores = _provision_fleets(base, V, top, keypairs, key_bits, work, say)
            for w in workers:
                pin = {0} if w == 1 and cores > 1 else None
                used = 1 if pin else min(w, cores)
                say(f"  --workers {w} ({'pinned to 1 core' if pin else f'{used} cores'}):")
                start = max(1, int(0.6 * bound * used))
                trials = _search(bundles, stores, rec, w, pin, duration_s, start, work / f"coord-{V}-{w}.log", say)
                held = max([t["fleets"] for t in trials if t["meets"]], default=0)
                per_core = held / used
                busy = [t for t in trials if t["fleets"] == held] or trials[:1]
                report["cases"].append({
                    "vehicles": V, "workers": w, "cores": used, "pinned": bool(pin),
                    "rounds_per_step_mean": float(np.mean(rec.rounds)),
                    "arithmetic_cpu_ms_per_fleet_step": round(arith, 3), "bound_fleets_per_core": round(bound, 2),
                    "fleets_held": held, "fleets_held_per_core": round(per_core, 2),
                    "ratio_to_bound": round(per_core / bound, 3),
                    "coordinator_cpu_ms_per_fleet_step": busy[0]["coordinator_cpu_ms_per_fleet_step"],
                    "meets_ratio": per_core >= 0.6 * bound,
                    "meets_v4_per_core": (per_core >= 5) if V == 4 else None,
                    "p99_by_fleets": {t["fleets"]: round(t["p99_ms"], 1) for t in trials},
                    "trials": trials})
    finally:
        shutil.rmtree(work, ignore_errors=True)   # keys of a bench run are not kept
    report["load_avg_1m_end"] = os.getloadavg()[0]
    return report


def format_report(r: dict) -> str:
    """The table: per V and worker count, the bound, the fleets held, their ratio, p99 by fleets."""
    lines = [f"capacity, {r['key_bits']}-bit keys, {r['cpu_cores']} cores (load {r['load_avg_1m_start']:.1f} -> "
             f"{r['load_avg_1m_end']:.1f}); held = p99 <= {P99_MAX_MS:g} ms and <= {LATE_MAX_PCT} % late",
             "| V | workers | cores | arithmetic ms/fleet-step | bound fleets/core | coordinator ms/fleet-step | "
             "fleets held | per core | ratio (>= 0.6) | p99 ms by fleets |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for c in r["cases"]:
        p99 = ", ".join(f"{f}: {p}" for f, p in c["p99_by_fleets"].items())
        lines.append(f"| {c['vehicles']} | {c['workers']} | {c['cores']}{' (pinned)' if c['pinned'] else ''} | "
                     f"{c['arithmetic_cpu_ms_per_fleet_step']:.2f} | {c['bound_fleets_per_core']:.1f} | "
                     f"{c['coordinator_cpu_ms_per_fleet_step']:.2f} | {c['fleets_held']} | "
                     f"{c['fleets_held_per_core']:.1f} | {c['ratio_to_bound']:.2f} | {p99} |")
    return "\n".join(lines)
