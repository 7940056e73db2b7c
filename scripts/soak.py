#!/usr/bin/env python3
"""Soak run: `pmpc demo --scenario tram --realtime`, again and again, with random faults.

Each repetition is the AUTOTRAC highway run (3 simulated minutes in real
time: every process is the real one, as deployed) with sensor and serial
faults injected by the simulator at random times (`pmpc sim --faults`).
While it runs, the resident memory of every process of the run (simulator,
coordinator, each onboard stack) is sampled every 5 s; growth is measured
from the first sample after the warm-up (30 s) to the last one. At the end it
prints, per repetition and in total: collisions, min gap, deadline misses,
faults injected, and the largest memory growth (target: < 10 %), and writes
everything to OUT/soak-report.json.

Usage: python3 scripts/soak.py [--minutes 30] [--out soak] [--key-bits 2048] [--seed 1]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import threading
import time
from pathlib import Path

FAULT_KINDS = [
    {"kind": "range_failed", "sensor": "fl"}, {"kind": "range_failed", "sensor": "front"},
    {"kind": "range_no_target", "sensor": "fr"}, {"kind": "range_frozen", "sensor": "fl"},
    {"kind": "encoder_glitch", "rate": 0.3, "magnitude": 1.0},
    {"kind": "serial_garbage", "rate": 0.5}, {"kind": "serial_bad_checksum", "rate": 0.2},
]


def random_faults(rng: random.Random, duration: float, robots: list[str]) -> list[dict]:
    """Faults at random intervals (one every 10-25 s), each 0.5-2 s long."""
    faults, t = [], 15.0
    while t < duration - 10:
        f = dict(rng.choice(FAULT_KINDS))
        f.update(t=round(t, 1), robot=rng.choice(robots[1:]), duration=round(rng.uniform(0.5, 2.0), 1))
        faults.append(f)
        t += rng.uniform(10.0, 25.0)
    return faults


def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def parent_pid(pid: str) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat.rsplit(")", 1)[1].split()[1])


class MemorySampler(threading.Thread):
    """Samples RSS of every ``pmpc`` process this process started (the demo's children)."""

    def __init__(self, period_s: float = 5.0) -> None:
        super().__init__(daemon=True)
        self.period_s = period_s
        self.samples: dict[str, list[tuple[float, int]]] = {}
        self._halt = threading.Event()  # not _stop: that is a Thread method (called after fork)

    def _procs(self) -> dict[str, int]:
        found = {}
        for pid in os.listdir("/proc"):
            if not pid.isdigit() or parent_pid(pid) != os.getpid():
                continue
            try:
                argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            text = b" ".join(argv).decode(errors="replace")
            if " -m pmpc " not in f" {text} ":
                continue
            words = text.split()
            role = words[3] if len(words) > 3 else "?"
            if role == "onboard" and "--keystore" in words:
                role += ":" + Path(words[words.index("--keystore") + 1]).name
            found[role] = int(pid)
        return found

    def run(self) -> None:
        t0 = time.monotonic()
        while not self._halt.wait(self.period_s):
            for role, pid in self._procs().items():
                kb = rss_kb(pid)
                if kb:
                    self.samples.setdefault(role, []).append((time.monotonic() - t0, kb))

    def stop(self) -> None:
        self._halt.set()

    def growth(self, warmup_s: float = 30.0) -> dict[str, dict]:
        out = {}
        for role, rows in self.samples.items():
            after = [kb for t, kb in rows if t >= warmup_s]
            if len(after) >= 2:
                out[role] = {"start_kb": after[0], "end_kb": after[-1], "max_kb": max(after),
                             "growth_pct": round(100.0 * (after[-1] - after[0]) / after[0], 2)}
        return out


def one_run(i: int, out: Path, key_bits: int, rng: random.Random) -> dict:
    from pmpc_app.demo.run import DemoOptions, run_demo

    folder = out / f"run{i:02d}"
    folder.mkdir(parents=True, exist_ok=True)
    faults = random_faults(rng, 180.0, ["r1", "r2", "r3", "r4"])
    (folder / "faults.json").write_text(json.dumps({"faults": faults}, indent=1))
    sampler = MemorySampler()
    sampler.start()
    try:
        m = run_demo(DemoOptions(scenario="tram", realtime=True, key_bits=key_bits, out=folder, progress=False,
                                 max_iter_per_step=4, sim_args=("--faults", str(folder / "faults.json"))))
    finally:
        sampler.stop()
    return {"run": i, "collisions": m["collisions"]["count"], "min_gap_m": m["min_gap_m"],
            "deadline_misses": m["deadline_misses"], "steps": m["step_latency_ms"]["steps"],
            "p99_ms": m["step_latency_ms"]["p99"], "faults": len(faults), "memory": sampler.growth(),
            "wall_s": m["wall_s"]}


def _interrupt(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt  # unwind through run_demo, which stops its children and removes keys


def main() -> int:
    import signal

    signal.signal(signal.SIGTERM, _interrupt)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--out", default="soak")
    ap.add_argument("--key-bits", type=int, default=2048)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    out = Path(args.out)
    rng = random.Random(args.seed)
    runs, t_end, i = [], time.monotonic() + 60 * args.minutes, 0
    while time.monotonic() < t_end:
        r = one_run(i, out, args.key_bits, rng)
        runs.append(r)
        worst = max((v["growth_pct"] for v in r["memory"].values()), default=float("nan"))
        print(f"run {i}: {r['collisions']} collisions, min gap {r['min_gap_m']:.3f} m, {r['deadline_misses']} "
              f"deadline misses, p99 {r['p99_ms']:.1f} ms, {r['faults']} faults, worst memory growth {worst:+.1f} %",
              flush=True)
        i += 1
    growth = [v["growth_pct"] for r in runs for v in r["memory"].values()]
    summary = {"runs": len(runs), "collisions": sum(r["collisions"] for r in runs),
               "min_gap_m": min(r["min_gap_m"] for r in runs),
               "deadline_misses": sum(r["deadline_misses"] for r in runs),
               "robot_steps": sum(4 * r["steps"] for r in runs), "faults": sum(r["faults"] for r in runs),
               "max_memory_growth_pct": max(growth) if growth else None, "runs_detail": runs}
    (out / "soak-report.json").write_text(json.dumps(summary, indent=2))
    print(f"soak: {summary['runs']} runs, {summary['faults']} faults, {summary['collisions']} collisions, "
          f"min gap {summary['min_gap_m']:.3f} m, {summary['deadline_misses']} deadline misses of "
          f"{summary['robot_steps']} robot-steps, max memory growth {summary['max_memory_growth_pct']} %")
    return 0 if summary["collisions"] == 0 and (summary["max_memory_growth_pct"] or 0) < 10 else 1


if __name__ == "__main__":
    sys.exit(main())
