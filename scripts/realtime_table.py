"""Format the Markdown table of ``pmpc bench --realtime --json PATH`` from that JSON.

Usage: ``python scripts/realtime_table.py bench-realtime.json`` (prints the table).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pmpc_app.bench.realtime import table  # noqa: E402


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: realtime_table.py BENCH.json", file=sys.stderr)
        return 2
    try:
        doc = json.loads(Path(argv[0]).read_text())
    except (OSError, ValueError) as exc:
        print(f"{argv[0]}: {exc}", file=sys.stderr)
        return 2
    print(table(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
