#!/usr/bin/env python3
"""Print the README's replication tables (markdown) by running `pmpc replicate`'s loop.

Usage: python3 scripts/replicate_tables.py
"""

from __future__ import annotations

from pmpc.control.closed_loop import plaintext_step, run_closed_loop
from pmpc.control.dual import SOLVERS
from pmpc.control.qp import PlatoonParams, build_qp


def summary(V: int, name: str, K: int | None = None) -> dict:
    qp = build_qp(PlatoonParams(V))
    return run_closed_loop(qp, plaintext_step(SOLVERS[name]), 300, 1.0, K).summary(qp, name)


def main() -> None:
    print("| V | solver | iterations total | max in a step | min gap [m] |")
    print("|---|---|---|---|---|")
    for V in (2, 4, 10):
        for name in ("pgs", "fista", "fista-carry"):
            s = summary(V, name)
            print(f"| {V} | {name} | {s['iterations_total']} | {s['iterations_max']} | {s['min_gap_m']:.4f} |")
    print()
    budgets = (2, 3, 4, 6, 8)
    print("| V | solver | " + " | ".join(f"K={k}" for k in budgets) + " | converged |")
    print("|---|---|" + "---|" * (len(budgets) + 1))
    for V in (4, 10):
        for name in ("fista", "fista-carry"):
            cells = []
            for K in budgets:
                s = summary(V, name, K)
                cells.append(f"{s['min_gap_m']:.4f} ({s['steps_cut']} cut)")
            cells.append(f"{summary(V, name)['min_gap_m']:.4f}")
            print(f"| {V} | {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
