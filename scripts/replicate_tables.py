#!/usr/bin/env python3
"""The thesis replication's tables (docs/performance.md): run `pmpc replicate`'s loop, or format its JSON.

Usage::

    python3 scripts/replicate_tables.py --run docs/data/replication.json    # measure (plaintext, ~1 min)
    python3 scripts/replicate_tables.py iterations docs/data/replication.json
    python3 scripts/replicate_tables.py budget docs/data/replication.json

``iterations``: each solver's iterations and minimum gap, converged;
``budget``: the minimum gap and the steps cut under an iteration budget K.
The loop is deterministic plaintext arithmetic, so the figures do not depend
on the machine; the JSON records it anyway.
"""

from __future__ import annotations

import json
import os
import platform
import sys

SIZES = (2, 4, 10)
SOLVERS = ("pgs", "fista", "fista-carry")
BUDGET_SIZES = (4, 10)
BUDGET_SOLVERS = ("fista", "fista-carry")
BUDGETS = (2, 3, 4, 6, 8)


def summary(V: int, name: str, K: int | None = None) -> dict:
    from pmpc.control.closed_loop import plaintext_step, run_closed_loop
    from pmpc.control.dual import SOLVERS as BY_NAME
    from pmpc.control.qp import PlatoonParams, build_qp

    qp = build_qp(PlatoonParams(V))
    s = run_closed_loop(qp, plaintext_step(BY_NAME[name]), 300, 1.0, K).summary(qp, name)
    return {k: s[k] for k in ("iterations_total", "iterations_max", "min_gap_m", "steps_cut")}


def measure() -> dict:
    runs = [{"V": V, "solver": s, "K": None, **summary(V, s)} for V in SIZES for s in SOLVERS]
    runs += [{"V": V, "solver": s, "K": K, **summary(V, s, K)}
             for V in BUDGET_SIZES for s in BUDGET_SOLVERS for K in BUDGETS]
    return {"command": "python3 scripts/replicate_tables.py --run", "machine": platform.machine(),
            "cores": os.cpu_count(), "runs": runs}


def _find(doc: dict, V: int, solver: str, K: int | None) -> dict:
    return next(r for r in doc["runs"] if (r["V"], r["solver"], r["K"]) == (V, solver, K))


def iterations(doc: dict) -> list[str]:
    lines = ["| V | solver | iterations total | max in a step | min gap [m] |", "|---|---|---|---|---|"]
    for V in SIZES:
        for s in SOLVERS:
            r = _find(doc, V, s, None)
            lines.append(f"| {V} | {s} | {r['iterations_total']} | {r['iterations_max']} | {r['min_gap_m']:.4f} |")
    return lines


def budget(doc: dict) -> list[str]:
    lines = ["| V | solver | " + " | ".join(f"K={k}" for k in BUDGETS) + " | converged |",
             "|---|---|" + "---|" * (len(BUDGETS) + 1)]
    for V in BUDGET_SIZES:
        for s in BUDGET_SOLVERS:
            cells = [f"{_find(doc, V, s, K)['min_gap_m']:.4f} ({_find(doc, V, s, K)['steps_cut']} cut)"
                     for K in BUDGETS]
            cells.append(f"{_find(doc, V, s, None)['min_gap_m']:.4f}")
            lines.append(f"| {V} | {s} | " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "--run":
        with open(argv[1], "w") as fh:
            fh.write(json.dumps(measure(), indent=2) + "\n")
        return 0
    if len(argv) == 2 and argv[0] in ("iterations", "budget"):
        with open(argv[1]) as fh:
            doc = json.load(fh)
        print("\n".join(iterations(doc) if argv[0] == "iterations" else budget(doc)))
        return 0
    print("usage: replicate_tables.py --run JSON | iterations JSON | budget JSON", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
