"""Format the Markdown table of ``pmpc bench --capacity --json PATH`` runs from their JSON.

Usage: ``python scripts/capacity_table.py cap-4.json [cap-10.json ...]`` (one table, a row
per vehicle count and worker mode, each file's CPU, load and command under it).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pmpc_app.bench.capacity import format_report  # noqa: E402


def main(argv: list[str]) -> int:
    if not argv:
        print("usage: capacity_table.py BENCH.json...", file=sys.stderr)
        return 2
    header, rows, notes = None, [], []
    for name in argv:
        try:
            doc = json.loads(Path(name).read_text())
        except (OSError, ValueError) as exc:
            print(f"{name}: {exc}", file=sys.stderr)
            return 2
        lines = format_report(doc.get("results", doc)).splitlines()
        header = header or lines[1:3]
        rows += lines[3:]
        notes.append(f"`{doc.get('command', 'pmpc bench --capacity')}`: {doc.get('cpu', '?')}, "
                     f"{doc.get('cores', '?')} cores; {lines[0]}")
    print("\n".join([*header, *rows, "", *(f"- {n}" for n in notes)]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
