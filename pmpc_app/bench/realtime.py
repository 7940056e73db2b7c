"""Real-time bench: the whole demo paced to the wall clock, scored against its targets.

Each case is one :func:`pmpc_app.demo.run.run_demo` in real time (simulator,
coordinator and one onboard process per robot, 2048-bit keys by default),
so what it measures is what a user of ``pmpc demo --realtime`` gets on this
machine: late robot-steps (of all robot-steps), time in fallback per robot,
the minimum gap from the simulator's trace, and the step latency's p99.
Beside every case it records the CPU, the cores and the load average just
before the case started: a real-time figure holds only for the load it was
measured under, and on a shared machine a stall of a few tens of
milliseconds shows as late steps.

``python -m pmpc_app.bench.realtime`` (or ``pmpc bench --realtime``) runs the
cases of docs/performance.md "Real time" and writes JSON with ``--json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

__all__ = ["Case", "DEFAULT_CASES", "run_case", "run_realtime_bench", "main"]


@dataclass(frozen=True)
class Case:
    """One real-time run and the targets it is scored against."""

    name: str
    scenario: str = "join"
    duration_s: float | None = 60.0
    robot_cpu_factor: float = 1.0
    max_iter_per_step: int | None = 8
    late_pct_max: float = 0.5          # % of robot-steps
    fallback_s_max: float = 0.5        # + fallback_pct_of_run of the run, per robot
    fallback_pct_of_run: float = 1.0
    gap_below_d_safe_max_m: float = 0.02
    p99_ms_max: float = 80.0


DEFAULT_CASES = (
    Case("defaults (join, 60 s)"),
    Case("brake, robot CPU x10", scenario="brake", duration_s=None, robot_cpu_factor=10.0,
         late_pct_max=1.0, fallback_pct_of_run=2.0, gap_below_d_safe_max_m=0.03, p99_ms_max=90.0),
)


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or platform.machine()


def _score(case: Case, m: dict) -> dict:
    """The case's figures from a run's metrics, and which targets they meet."""
    robot_steps = int(m.get("robot_steps") or 0)
    late = int(m["deadline_misses"])
    run_s = float(m["simulated_s"])
    fallback = dict(m["fallback_s"])
    fb_limit = case.fallback_s_max + case.fallback_pct_of_run / 100.0 * run_s
    late_pct = 100.0 * late / robot_steps if robot_steps else None
    p99 = m["step_latency_ms"]["p99"]
    gap_floor = m["d_safe_m"] - case.gap_below_d_safe_max_m
    checks = {
        "no collision": m["collisions"]["count"] == 0,
        f"late <= {case.late_pct_max} %": late_pct is not None and late_pct <= case.late_pct_max,
        f"fallback <= {fb_limit:.2f} s per robot": max(fallback.values(), default=0.0) <= fb_limit,
        f"min gap >= {gap_floor:.3f} m": m["min_gap_m"] is not None and m["min_gap_m"] >= gap_floor,
        f"p99 <= {case.p99_ms_max:.0f} ms": p99 is not None and p99 <= case.p99_ms_max,
    }
    return {"late": late, "robot_steps": robot_steps, "late_pct": late_pct, "fallback_s": fallback,
            "min_gap_m": m["min_gap_m"], "min_gap_at": m.get("min_gap_at"), "p99_ms": p99,
            "median_ms": m["step_latency_ms"]["median"], "collisions": m["collisions"]["count"],
            "simulated_s": run_s, "wall_s": m["wall_s"], "checks": checks, "met": all(checks.values()),
            "robot_round_cpu_ms": m.get("robot_round_cpu_ms")}  # per robot, first / later rounds


def run_case(case: Case, *, key_bits: int = 2048, out: Path | None = None) -> dict:
    """Run one case in real time and score it (load and CPU recorded before it starts)."""
    from pmpc_app.demo.run import DemoOptions, run_demo

    env = {"cpu": _cpu(), "cores": os.cpu_count(), "load_avg_1m_before": round(os.getloadavg()[0], 2)}
    with tempfile.TemporaryDirectory(prefix="pmpc-rt-") as tmp:
        folder = out or Path(tmp) / "run"
        opts = DemoOptions(scenario=case.scenario, realtime=True, key_bits=key_bits, out=folder,
                           robot_cpu_factor=case.robot_cpu_factor, duration_s=case.duration_s,
                           max_iter_per_step=case.max_iter_per_step, progress=False)
        t0 = time.monotonic()
        metrics = run_demo(opts)
        env["wall_s"] = round(time.monotonic() - t0, 1)
    return {"case": case.name, "scenario": case.scenario, "robot_cpu_factor": case.robot_cpu_factor,
            "max_iter_per_step": case.max_iter_per_step, "key_bits": key_bits, "environment": env,
            **_score(case, metrics)}


def _row(r: dict) -> str:
    fb = r["fallback_s"]
    late = "-" if r["late_pct"] is None else f"{r['late']} of {r['robot_steps']} ({r['late_pct']:.2f} %)"
    return (f"| {r['case']} | {r['collisions']} | {late} | {min(fb.values(), default=0):.1f}-"
            f"{max(fb.values(), default=0):.1f} s | {r['min_gap_m']:.3f} m | {r['p99_ms']:.1f} ms | "
            f"{'yes' if r['met'] else 'no: ' + ', '.join(k for k, ok in r['checks'].items() if not ok)} | "
            f"{r['environment']['load_avg_1m_before']} |")


def run_realtime_bench(cases=DEFAULT_CASES, *, key_bits: int = 2048, duration_s: float | None = None,
                       stream=sys.stdout) -> dict:
    """Every case in turn; prints a Markdown table row per case as it finishes."""
    print(f"CPU: {_cpu()}, {os.cpu_count()} cores; 2048-bit keys unless said; load = 1-min load average "
          f"before the case", file=stream)
    print("| case | collisions | late robot-steps | fallback per robot | min gap | step p99 | targets met | "
          "load |", file=stream)
    print("|---|---|---|---|---|---|---|---|", file=stream, flush=True)
    rows = []
    for case in cases:
        if duration_s is not None and case.duration_s is not None:
            case = replace(case, duration_s=duration_s)
        r = run_case(case, key_bits=key_bits)
        rows.append(r)
        print(_row(r), file=stream, flush=True)
    return {"bench": "realtime", "cases": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pmpc_app.bench.realtime", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--key-bits", type=int, default=2048)
    ap.add_argument("--seconds", type=float, default=None, help="override the 60 s of the join case")
    ap.add_argument("--json", metavar="PATH", help="write the results as JSON")
    args = ap.parse_args(argv)
    doc = run_realtime_bench(key_bits=args.key_bits, duration_s=args.seconds)
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
