#!/usr/bin/env python3
"""Print the fault table of docs/reliability.md from the fault tests' results file.

The fault tests (``tests/test_faults_*.py``) write one entry per injected
fault to ``build/faults-results.json``; this turns it into Markdown, so the
table is always the last test run's numbers, never hand-copied.

    python scripts/faults_table.py [build/faults-results.json] > table.md
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

__all__ = ["table"]


def _rec(c: dict) -> str:
    r = c.get("recovery_s")
    if r:
        return f"{r['median']:.2f} / {r['max']:.2f}"
    return "n/a" if c.get("recovered") is None else "not recovered"


def table(doc: dict) -> str:
    """Markdown table, one row per case."""
    rows = ["| fault | clock, scenario | observed behaviour (mode changes) | recovery s (median / max) "
            "| collisions | min gap m (run / window) | test |", "|---|---|---|---|---|---|---|"]
    for c in doc.get("cases", []):
        gap = f"{c['min_gap_m']:.3f} / {c['min_gap_window_m']:.3f}" if c.get("min_gap_window_m") is not None \
            else f"{c['min_gap_m']:.3f}"
        test = c["test"].split("::")[-1]
        rows.append(f"| {c['fault']} | {c['clock']}, {c['scenario']} | {c['behaviour']} | {_rec(c)} | "
                    f"{c['collisions']} | {gap} | `{test}` |")
    return "\n".join(rows) + "\n"


def main(argv: list[str]) -> int:
    path = Path(argv[1]) if len(argv) > 1 else Path(__file__).resolve().parents[1] / "build" / "faults-results.json"
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        print(f"faults_table: cannot read {path}: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(table(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
