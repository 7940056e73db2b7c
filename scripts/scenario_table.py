#!/usr/bin/env python3
"""Rerun the four demo scenarios with both controllers; print the README's table.

Usage: python3 scripts/scenario_table.py [--key-bits 2048] [--out DIR] [--vehicles 4]
Each run is `pmpc demo --scenario S --compare` (lockstep, full scenario length);
the folders stay in DIR (default ./scenario-runs) with their reports.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

SCENARIOS = ("join", "brake", "sinusoid", "tram")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--key-bits", default="2048")
    ap.add_argument("--vehicles", default="4")
    ap.add_argument("--out", default="scenario-runs")
    args = ap.parse_args()
    rows = []
    for sc in SCENARIOS:
        out = Path(args.out) / sc
        cmd = [sys.executable, "-m", "pmpc", "demo", "--scenario", sc, "--compare", "--key-bits", args.key_bits,
               "--vehicles", args.vehicles, "--out", str(out), "--quiet"]
        print("running:", " ".join(cmd[2:]), file=sys.stderr, flush=True)
        subprocess.run(cmd, check=True)
        both = json.loads((out / "metrics.json").read_text())
        for ctl in ("pmpc", "baseline"):
            m = both[ctl]
            tg = " / ".join(f"{x['median']:.2f}" for x in m["time_gap_s"] if x["median"] is not None)
            rows.append(f"| {sc} | {ctl} | {m['collisions']['count']} | {m['min_gap_m']:.3f} | {tg} | "
                        f"{m['deadline_misses']} | {m['wall_s']:.0f} |")
    print("| scenario | controller | collisions | min gap [m] | time-gap medians r2 / r3 / r4 [s] | "
          "deadline misses | wall [s] |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
