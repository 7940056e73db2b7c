#!/usr/bin/env python3
"""The scenario table of docs/control.md: run the four demo scenarios with both controllers, or format the JSON.

Usage::

    python3 scripts/scenario_table.py --json docs/data/scenarios.json [--key-bits 2048] [--out DIR]
    python3 scripts/scenario_table.py --from docs/data/scenarios.json
    python3 scripts/scenario_table.py --from docs/data/scenarios.json --string-stability

Each run is `pmpc demo --scenario S --compare` (V = 4, lockstep, the full
scenario length with its closing stop); the run folders stay in DIR
(default ./scenario-runs) with their reports. ``--json`` keeps the figures
the tables show, with the machine and the load; ``--from`` prints a table
from that file without running anything (``scripts/docs_tables.py`` does).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

SCENARIOS = ("join", "brake", "sinusoid", "tram")
CONTROLLERS = ("pmpc", "baseline")


def _figures(m: dict) -> dict:
    """What the tables show of one controller's metrics.json."""
    ss = m.get("string_stability") or {}
    return {"collisions": m["collisions"]["count"], "min_gap_m": m["min_gap_m"],
            "time_gap_medians_s": [x["median"] for x in m["time_gap_s"]],
            "deadline_misses": m["deadline_misses"], "wall_s": m["wall_s"],
            "standing_at_end": m.get("standing_at_end"),
            "speed_oscillation_ratios": [f["speed_oscillation_ratio"] for f in ss.get("followers", [])],
            "l2_spacing_error_ratios": [f["l2_spacing_error_ratio"] for f in ss.get("followers", [])][1:]}


def measure(args: argparse.Namespace) -> dict:
    doc = {"command": f"python3 scripts/scenario_table.py --json {args.json} --key-bits {args.key_bits}",
           "key_bits": int(args.key_bits), "vehicles": int(args.vehicles), "clock": "lockstep",
           "cpu": _cpu(), "cores": os.cpu_count(), "load_avg_1m": os.getloadavg()[0], "runs": {}}
    for sc in SCENARIOS:
        out = Path(args.out) / sc
        cmd = [sys.executable, "-m", "pmpc", "demo", "--scenario", sc, "--compare", "--key-bits", args.key_bits,
               "--vehicles", args.vehicles, "--out", str(out), "--quiet"]
        print("running:", " ".join(cmd[2:]), file=sys.stderr, flush=True)
        subprocess.run(cmd, check=True)
        both = json.loads((out / "metrics.json").read_text())
        doc["runs"][sc] = {ctl: _figures(both[ctl]) for ctl in CONTROLLERS}
    doc["load_avg_1m_after"] = os.getloadavg()[0]
    return doc


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            return next(ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name"))
    except (OSError, StopIteration):
        return "unknown CPU"


def _join(xs, fmt: str) -> str:
    return " / ".join("-" if x is None else format(x, fmt) for x in xs)


def scenario_rows(doc: dict) -> list[str]:
    lines = ["| scenario | controller | collisions | min gap [m] | time-gap medians r2 / r3 / r4 [s] "
             "| deadline misses | standing at the end | wall [s] |", "|---|---|---|---|---|---|---|---|"]
    for sc, both in doc["runs"].items():
        for ctl in CONTROLLERS:
            f = both[ctl]
            lines.append(f"| {sc} | {ctl} | {f['collisions']} | {f['min_gap_m']:.3f} "
                         f"| {_join(f['time_gap_medians_s'], '.2f')} | {f['deadline_misses']} "
                         f"| {'yes' if f['standing_at_end'] else 'no'} | {f['wall_s']:.0f} |")
    return lines


def stability_rows(doc: dict) -> list[str]:
    lines = ["| controller | speed-oscillation ratios r2 / r3 / r4 | L2 spacing-error ratios r3 / r4 | min gap [m] |",
             "|---|---|---|---|"]
    for ctl in CONTROLLERS:
        f = doc["runs"]["sinusoid"][ctl]
        lines.append(f"| {ctl} | {_join(f['speed_oscillation_ratios'], '.3f')} "
                     f"| {_join(f['l2_spacing_error_ratios'], '.3f')} | {f['min_gap_m']:.3f} |")
    return lines


def machine(path: str, doc: dict) -> str:
    return (f"{path}: V = {doc['vehicles']}, {doc['key_bits']}-bit keys, {doc['clock']}; {doc['cpu']}, "
            f"{doc['cores']} cores, load {doc['load_avg_1m']:.2f} before, {doc['load_avg_1m_after']:.2f} after; "
            f"`{doc['command']}`")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--key-bits", default="2048")
    ap.add_argument("--vehicles", default="4")
    ap.add_argument("--out", default="scenario-runs")
    ap.add_argument("--json", help="run every scenario and write the figures here")
    ap.add_argument("--from", dest="source", help="print the table from this JSON (no runs)")
    ap.add_argument("--string-stability", action="store_true", help="with --from: the sinusoid's ratios")
    args = ap.parse_args()
    if args.source:
        doc = json.loads(Path(args.source).read_text())
        print("\n".join(stability_rows(doc) if args.string_stability else scenario_rows(doc)))
        print()
        print(machine(args.source, doc))
        return 0
    if not args.json:
        ap.error("give --json PATH (run and record) or --from PATH (format)")
    doc = measure(args)
    Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    print("\n".join(scenario_rows(doc)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
