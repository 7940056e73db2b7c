"""Real-time bench: the whole demo paced to the wall clock, scored against the real-time targets.

Each case is one :func:`pmpc_app.demo.run.run_demo` in real time (simulator,
coordinator and one onboard process per robot, 2048-bit keys by default),
so what it measures is what a user of ``pmpc demo --realtime`` gets on this
machine: late robot-steps (of all robot-steps), time in fallback per robot,
the minimum gap from the simulator's trace, the step latency's p99, the
largest gap excess after 5 s and the time-gap p90 (both from the
simulator's trace), and each robot's CPU in board cores from ``/proc``.
Every case runs on the emulated Tinker Board (``docs/robot-cpu.md``; one on
a board with its half decryption doubled), and its row says the calibrated
host half decryption, the factor and the method applied. Beside every
case it records the CPU, the cores and the load average just before the
case started: a real-time figure holds only for the load it was
measured under, and on a shared machine a stall of a few tens of
milliseconds shows as late steps.

``python -m pmpc_app.bench.realtime`` (or ``pmpc bench --realtime``) runs the
cases of docs/performance.md "Real time" and writes JSON with ``--json``;
``scripts/realtime_table.py`` formats the table from that JSON.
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

__all__ = ["Case", "DEFAULT_CASES", "run_case", "run_realtime_bench", "main", "row", "table", "HEADER"]


@dataclass(frozen=True)
class Case:
    """One real-time run and the targets it is scored against."""

    name: str
    scenario: str = "join"
    duration_s: float | None = 60.0
    robot_cpu_factor: float = 1.0
    robot_cpu: str | None = "tinker-board"   # the emulated robot computer (None: the robot file's)
    max_iter_per_step: int | None = 8
    late_pct_max: float = 0.5          # % of robot-steps
    fallback_s_max: float = 0.5        # + fallback_pct_of_run of the run, per robot
    fallback_pct_of_run: float = 1.0
    gap_below_d_safe_max_m: float = 0.02
    p99_ms_max: float = 80.0
    gap_excess_max_m: float | None = 0.15   # largest gap excess after 5 s (None: not a target)
    min_gap_floor_m: float | None = None    # an absolute min-gap target instead of d_safe - ...
    reservoir: bool = True             # fill the robots' obfuscator reservoirs before the run (parked)


_BRAKE = dict(scenario="brake", duration_s=None, late_pct_max=1.0, fallback_pct_of_run=2.0,
              gap_below_d_safe_max_m=0.03, p99_ms_max=90.0)
DEFAULT_CASES = (
    Case("join, 60 s"),
    Case("brake", **_BRAKE),
    Case("sinusoid", scenario="sinusoid", duration_s=None, gap_excess_max_m=None),
    Case("tram", scenario="tram", duration_s=None, gap_excess_max_m=None),
    Case("brake, half decryption doubled", robot_cpu="tinker-board:half_ms=28",
         **{**_BRAKE, "late_pct_max": 2.0, "fallback_pct_of_run": 100.0, "p99_ms_max": 1e9}, gap_excess_max_m=None,
         min_gap_floor_m=0.45),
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
    gap_floor = case.min_gap_floor_m or m["d_safe_m"] - case.gap_below_d_safe_max_m
    excess = (m.get("gap_excess_m") or {}).get("max_m")
    cpu = {r: c["budget"] for r, c in (m.get("robot_cpu") or {}).items()}
    checks = {
        "no collision": m["collisions"]["count"] == 0,
        f"late <= {case.late_pct_max} %": late_pct is not None and late_pct <= case.late_pct_max,
        f"fallback <= {fb_limit:.2f} s per robot": max(fallback.values(), default=0.0) <= fb_limit,
        f"min gap >= {gap_floor:.3f} m": m["min_gap_m"] is not None and m["min_gap_m"] >= gap_floor,
        f"p99 <= {case.p99_ms_max:.0f} ms": p99 is not None and p99 <= case.p99_ms_max,
    }
    if case.p99_ms_max >= 1e9:
        del checks[f"p99 <= {case.p99_ms_max:.0f} ms"]
    if case.fallback_pct_of_run >= 100.0:
        del checks[f"fallback <= {fb_limit:.2f} s per robot"]
    if case.gap_excess_max_m is not None:
        checks[f"gap excess <= {case.gap_excess_max_m} m"] = excess is not None and excess <= case.gap_excess_max_m
    if cpu:
        checks["<= 0.5 board core per robot"] = max(b["board_cores"] for b in cpu.values()) <= 0.5
        checks["busiest thread <= 0.3"] = max(b["busiest_board_cores"] for b in cpu.values()) <= 0.3
    return {"late": late, "robot_steps": robot_steps, "late_pct": late_pct, "fallback_s": fallback,
            "parked_s": m.get("parked_s"),
            "min_gap_m": m["min_gap_m"], "min_gap_at": m.get("min_gap_at"), "p99_ms": p99,
            "median_ms": m["step_latency_ms"]["median"], "collisions": m["collisions"]["count"],
            "simulated_s": run_s, "wall_s": m["wall_s"], "checks": checks, "met": all(checks.values()),
            "robot_round_cpu_ms": m.get("robot_round_cpu_ms"),  # per robot, first / later rounds
            "gap_excess_m": excess, "time_gap_p90_s": {x["robot"]: x["p90"] for x in m.get("time_gap_s", [])},
            "board_cores": {r: {"avg": b["board_cores"], "busiest": b["busiest_thread"],
                                "busiest_cores": b["busiest_board_cores"], "threads": b["threads"],
                                "thread_factors": b.get("thread_factors"),
                                "obfuscators": (m.get("robot_cpu") or {})[r].get("obfuscators")}
                            for r, b in cpu.items()},
            "reservoir": m.get("reservoir"),
            "emulation": next(iter((m.get("robot_cpu") or {}).values()), {}).get("emulation")}


def run_case(case: Case, *, key_bits: int = 2048, out: Path | None = None,
             host_ms: float | None = None) -> dict:
    """Run one case in real time and score it (load and CPU recorded before it starts).

    ``host_ms``: the host's half decryption, calibrated once for every case of a
    bench (None: the case's demo calibrates)."""
    from pmpc_app.demo.run import DemoOptions, run_demo

    env = {"cpu": _cpu(), "cores": os.cpu_count(), "load_avg_1m_before": round(os.getloadavg()[0], 2)}
    with tempfile.TemporaryDirectory(prefix="pmpc-rt-") as tmp:
        folder = out or Path(tmp) / "run"
        opts = DemoOptions(scenario=case.scenario, realtime=True, key_bits=key_bits, out=folder,
                           robot_cpu_factor=case.robot_cpu_factor, robot_cpu=case.robot_cpu,
                           duration_s=case.duration_s,
                           max_iter_per_step=case.max_iter_per_step, progress=False, reservoir=case.reservoir,
                           robot_cpu_host_ms=host_ms)
        t0 = time.monotonic()
        metrics = run_demo(opts)
        env["wall_s"] = round(time.monotonic() - t0, 1)
    return {"case": case.name, "scenario": case.scenario, "robot_cpu_factor": case.robot_cpu_factor,
            "robot_cpu": case.robot_cpu, "reservoir_filled": case.reservoir,
            "max_iter_per_step": case.max_iter_per_step, "key_bits": key_bits, "environment": env,
            **_score(case, metrics)}


HEADER = ("| case | robot CPU | collisions | late robot-steps | fallback per robot | min gap | step p99 | "
          "gap excess after 5 s | time-gap p90 | board cores per robot (avg / busiest thread) | targets met | load |")


def _emulation_text(e: dict | None) -> str:
    if not e:
        return "-"
    if e["method"] == "none":
        return f"{e['profile']} (x1)"
    return (f"{e['profile']} {e['board_half_ms']:g} ms / host {e['host_half_ms']:.2f} ms = crypto "
            f"x{e.get('crypto_factor', e['factor']):.1f}, Python x{e.get('python_factor', 1.0):.1f}, "
            f"{e['method']}")


def row(r: dict) -> str:
    """One Markdown table row of a case's result (see :data:`HEADER`)."""
    fb = r["fallback_s"]
    late = "-" if r["late_pct"] is None else f"{r['late']} of {r['robot_steps']} ({r['late_pct']:.2f} %)"
    excess = "-" if r.get("gap_excess_m") is None else f"{r['gap_excess_m']:.2f} m"
    tg = ", ".join(f"{v:.2f}" for v in (r.get("time_gap_p90_s") or {}).values() if v is not None) or "-"
    cores = ", ".join(f"{b['avg']:.2f} / {b['busiest']} {b['busiest_cores']:.2f}"
                      for b in (r.get("board_cores") or {}).values()) or "-"
    return (f"| {r['case']} | {_emulation_text(r.get('emulation'))} | {r['collisions']} | {late} | "
            f"{min(fb.values(), default=0):.1f}-{max(fb.values(), default=0):.1f} s | {r['min_gap_m']:.3f} m | "
            f"{r['p99_ms']:.1f} ms | {excess} | {tg} s | {cores} | "
            f"{'yes' if r['met'] else 'no: ' + ', '.join(k for k, ok in r['checks'].items() if not ok)} | "
            f"{r['environment']['load_avg_1m_before']} |")


def table(doc: dict) -> str:
    """The Markdown table of a bench's JSON document (``pmpc bench --realtime --json``, which holds
    it under ``results``, or ``python -m pmpc_app.bench.realtime --json``)."""
    cases = doc.get("results", doc).get("cases", [])
    return "\n".join([HEADER, "|" + "---|" * HEADER.count(" | ") + "---|", *(row(r) for r in cases)])


def run_realtime_bench(cases=DEFAULT_CASES, *, key_bits: int = 2048, duration_s: float | None = None,
                       stream=sys.stdout) -> dict:
    """Every case in turn; prints a Markdown table row per case as it finishes."""
    print(f"CPU: {_cpu()}, {os.cpu_count()} cores; 2048-bit keys unless said; load = 1-min load average "
          f"before the case", file=stream)
    print("\n".join(table({"cases": []}).splitlines()[:2]), file=stream, flush=True)
    rows = []
    # One calibration for every case, before any of them: the cases then emulate the same
    # board, and none calibrates in the wake of the one before.
    from pmpc_app.demo.run import calibrate_host

    host_ms = calibrate_host()
    print(f"robot CPU: host half decryption {host_ms:.2f} ms (calibrated once, for every case)", file=stream,
          flush=True)
    for case in cases:
        if duration_s is not None and case.duration_s is not None:
            case = replace(case, duration_s=duration_s)
        r = run_case(case, key_bits=key_bits, host_ms=host_ms)
        rows.append(r)
        print(row(r), file=stream, flush=True)
    return {"bench": "realtime", "host_half_decrypt_ms": round(host_ms, 4), "cases": rows}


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
