"""Hardware-in-the-loop platoon runs with faults injected mid-run, and their scoring.

A run is :func:`pmpc_app.demo.run.run_demo` itself (``pmpc sim``, ``pmpc
coordinator serve``, one ``pmpc onboard`` per robot, as separate processes),
with three hooks: ``sim_args`` (the simulator's own ``--faults`` schedule for
sensor and serial faults), ``coordinator_addresses`` (each robot dials its
own :class:`tests.faults.proxy.FaultProxy`) and ``on_running`` (this
module's scheduler, which fires :class:`Action` s at simulated times: kill
a process with SIGKILL, restart it as systemd would, change a proxy).

Simulated time is read from the robots' per-period traces (the latest
``t`` any robot logged). Every action logs the simulated time it fired at,
so recovery is measured on the simulated clock the robots ran on.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from pmpc_app.demo.failover import latest_t
from pmpc_app.demo.processes import ProcessSet
from pmpc_app.demo.run import DemoOptions, free_port, run_demo
from tests.faults.proxy import FaultProxy

__all__ = ["Action", "Run", "Ctx", "run_platoon", "kill", "restart", "analyse", "record_result", "RESULTS"]

RESULTS = Path(os.environ.get("PMPC_FAULTS_RESULTS", Path(__file__).resolve().parents[2] / "build"
                              / "faults-results.json"))
HARD_MIN_M = 0.30     # 0.6 * d_safe at robot scale (the supervisor's brake floor)
D_SAFE_M = 0.50


@dataclass
class Action:
    """Fire ``fn(ctx)`` once simulated time reaches ``t_s`` and ``after_s`` wall seconds
    have passed since the previous action."""

    name: str
    fn: Callable[["Ctx"], None]
    t_s: float | None = None
    after_s: float = 0.0


@dataclass
class Ctx:
    out: Path
    port: int
    proxies: dict[str, FaultProxy]
    procs: ProcessSet | None = None
    fired: dict[str, float] = field(default_factory=dict)   # action name -> simulated time
    restarts: dict[str, int] = field(default_factory=dict)

    def sim_time(self) -> float:
        return _sim_time(self.out)


@dataclass
class Run:
    metrics: dict
    ticks: dict[str, list[dict]]
    gap_t: np.ndarray
    gap: np.ndarray
    fired: dict[str, float]
    events: list[dict]
    wall_s: float


def _sim_time(out: Path) -> float:
    return latest_t(out)


def _child(ctx: Ctx, name: str):
    for c in ctx.procs.children:
        if c.name == name and c.alive():
            return c
    raise AssertionError(f"no running {name}")


def kill(name: str) -> Callable[[Ctx], None]:
    """SIGKILL the process (group) ``name``; the harness forgets it (no clean-up runs)."""
    def fn(ctx: Ctx) -> None:
        c = _child(ctx, name)
        os.killpg(c.popen.pid, signal.SIGKILL)
        c.popen.wait(10)
        ctx.procs.children.remove(c)
        ctx.restarts.setdefault(name, 0)
        ctx._argv = getattr(ctx, "_argv", {})  # type: ignore[attr-defined]
        ctx._argv[name] = list(c.popen.args)   # type: ignore[attr-defined]
    return fn


def restart(name: str) -> Callable[[Ctx], None]:
    """Start ``name`` again with its argv (an onboard gets a fresh trace file, as systemd's
    restart would give a fresh log); returns once a coordinator listens again."""
    def fn(ctx: Ctx) -> None:
        argv = list(ctx._argv[name])  # type: ignore[attr-defined]
        ctx.restarts[name] = n = ctx.restarts.get(name, 0) + 1
        if "--trace" in argv:
            i = argv.index("--trace") + 1
            argv[i] = str(Path(argv[i]).with_suffix(f".run{n + 1}.jsonl"))
        ctx.procs.start(f"{name}.run{n + 1}" if name.startswith("onboard") else name, argv)
        if name == "coordinator":
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                with socket.socket() as s:
                    if s.connect_ex(("127.0.0.1", ctx.port)) == 0:
                        return
                time.sleep(0.02)
            raise AssertionError("the restarted coordinator does not listen")
    return fn


def _scheduler(ctx: Ctx, actions: list[Action]) -> Callable[[ProcessSet], None]:
    todo = list(actions)
    last_wall = [time.monotonic()]

    def on_running(procs: ProcessSet) -> None:
        ctx.procs = procs
        while todo:
            a = todo[0]
            if time.monotonic() - last_wall[0] < a.after_s:
                return
            t = ctx.sim_time()
            if a.t_s is not None and t < a.t_s:
                return
            todo.pop(0)
            ctx.fired[a.name] = t
            a.fn(ctx)
            ctx.fired[a.name + ":done"] = ctx.sim_time()
            last_wall[0] = time.monotonic()
    on_running.todo = todo  # type: ignore[attr-defined]
    return on_running


def _ticks(out: Path) -> dict[str, list[dict]]:
    rows: dict[str, list[dict]] = {}
    for p in sorted(out.glob("onboard-*.jsonl")):
        name = p.name.split(".")[0].removeprefix("onboard-")
        for line in p.read_text().splitlines():
            try:
                rows.setdefault(name, []).append(json.loads(line))
            except json.JSONDecodeError:
                break
    return {n: sorted(r, key=lambda r: r["t"]) for n, r in rows.items()}


def run_platoon(out: Path, *, scenario: str = "join", duration_s: float = 15.0, realtime: bool = False,
                actions: list[Action] = (), sim_faults: list[dict] | None = None, proxies: bool = False,
                seed: int = 0) -> tuple[Run, Ctx]:
    """One V = 4 robot-scale run with 1024-bit keys; faults from ``sim_faults`` and ``actions``."""
    out.mkdir(parents=True, exist_ok=True)
    port = free_port()
    robots = ["r1", "r2", "r3", "r4"]
    prox = {r: FaultProxy(port, seed=seed + i) for i, r in enumerate(robots)} if proxies else {}
    sim_args: list[str] = ["--stall-timeout", "1"]
    if sim_faults:
        path = out / "faults.json"
        path.write_text(json.dumps({"seed": seed, "faults": sim_faults}))
        sim_args += ["--faults", str(path)]
    ctx = Ctx(out, port, prox)
    sched = _scheduler(ctx, list(actions))
    t0 = time.monotonic()
    try:
        # The faults are judged at host speed (robot_cpu "host"): what they test is the reaction to
        # the fault, and the emulated board's real-time behaviour has its own bench (pmpc bench --realtime).
        metrics = run_demo(DemoOptions(vehicles=4, scenario=scenario, realtime=realtime, key_bits=1024, out=out,
                                       port=port, duration_s=duration_s, progress=False, seed=seed, robot_cpu="host",
                                       sim_args=tuple(sim_args), on_running=sched,
                                       coordinator_addresses={r: p.address for r, p in prox.items()} or None))
    finally:
        for p in prox.values():
            p.close()
    assert not sched.todo, f"actions never fired: {[a.name for a in sched.todo]}"  # type: ignore[attr-defined]
    from plant_sim.trace import load_trace

    trace = load_trace(out / "sim-trace.jsonl")
    run = Run(metrics, _ticks(out), trace.t, trace.gap, dict(ctx.fired), trace.events, time.monotonic() - t0)
    return run, ctx


def _modes(rows: list[dict], t0: float, t1: float) -> str:
    seq: list[str] = []
    for r in rows:
        if t0 - 0.05 <= r["t"] <= t1 + 0.05 and (not seq or seq[-1] != r["mode"]):
            seq.append(r["mode"])
    return "→".join(seq) or "-"


def analyse(run: Run, start: float, end: float, *, settle_s: float = 6.0) -> dict:
    """What happened from a fault's start to its end plus ``settle_s``: per robot the modes it
    went through, how soon it left pmpc after the start, how long after the end it was back."""
    per: dict[str, dict] = {}
    for name, rows in run.ticks.items():
        left = next((r["t"] - start for r in rows if r["t"] >= start and r["mode"] != "pmpc"), None)
        back = next((r["t"] - end for r in rows if r["t"] >= end and r["mode"] == "pmpc"), None)
        per[name] = {"modes": _modes(rows, start, end + settle_s), "left_pmpc_after_s": left,
                     "recovery_s": back}
    window = (run.gap_t >= start) & (run.gap_t <= end + settle_s)
    rec = [p["recovery_s"] for p in per.values()]
    return {
        "start_s": round(start, 2), "end_s": round(end, 2), "robots": per,
        "recovered": all(r is not None for r in rec),
        "recovery_s": {"median": float(np.median(rec)), "max": float(max(rec))} if all(r is not None for r in rec)
        else None,
        "min_gap_window_m": float(run.gap[window].min()) if window.any() else None,
    }


def changed(win: dict) -> str:
    """The robots whose mode changed, e.g. ``r2,r3: pmpc→brake→pmpc``."""
    by: dict[str, list[str]] = {}
    for name, p in win["robots"].items():
        if p["modes"] != "pmpc":
            by.setdefault(p["modes"], []).append(name)
    return "; ".join(f"{','.join(n)}: {m}" for m, n in sorted(by.items())) or "all stayed in pmpc"


def record_result(test: str, fault: str, run: Run, win: dict | None, *, behaviour: str = "") -> dict:
    """Add (or replace) one case in the results file the table of docs/reliability.md is built from."""
    m = run.metrics
    entry = {
        "test": test, "fault": fault, "scenario": m["scenario"], "clock": "realtime" if m["realtime"] else "lockstep",
        "behaviour": behaviour or (changed(win) if win else ""),
        "recovery_s": win["recovery_s"] if win else None,
        "recovered": win["recovered"] if win else None,
        "collisions": m["collisions"]["count"], "min_gap_m": round(m["min_gap_m"], 4),
        "min_gap_window_m": round(win["min_gap_window_m"], 4) if win and win["min_gap_window_m"] is not None else None,
        "wall_s": round(run.wall_s, 1), "detail": win,
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    try:
        doc = json.loads(RESULTS.read_text())
    except (OSError, ValueError):
        doc = {"cases": []}
    doc["cases"] = [c for c in doc.get("cases", []) if (c["test"], c["fault"]) != (test, fault)] + [entry]
    doc["cases"].sort(key=lambda c: (c["test"], c["fault"]))
    RESULTS.write_text(json.dumps(doc, indent=1) + "\n")
    return entry


def assert_safe(run: Run) -> None:
    """Zero collisions and no gap below the hard minimum, over the whole run."""
    m = run.metrics
    assert m["collisions"]["count"] == 0, m["collisions"]["list"]
    assert m["min_gap_m"] >= HARD_MIN_M, (m["min_gap_m"], m["min_gap_at"])
