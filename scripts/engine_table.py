"""README's engine table from ``pmpc bench --json`` files (no measuring here: it formats).

Usage::

    pmpc bench --vehicles 4,10 --key-bits 2048 --json b1.json
    pmpc bench --vehicles 20,50 --key-bits 2048 --no-baseline --json b2.json
    python3 scripts/engine_table.py b1.json b2.json

Columns as in README "Packed Paillier engine": the engine iteration (the
coordinator's map and the slowest robot's decryption), the coordinator's
share of it, the slowest robot's first and later round, the offline set-up
(columns, tables, pools), the element-wise phe baseline, the speedups. The
load and CPU of each run are printed above the table.
"""

from __future__ import annotations

import json
import sys


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{1e3 * v:.2f} ms"


def _x(v: float | None) -> str:
    return "-" if v is None else f"{v:.0f}x"


def row(V: str, r: dict) -> str:
    share = r["engine_coord_iter_s"] / r["engine_iter_all_s"]
    base = r.get("baseline_iter_s")
    offline_b = r.get("baseline_offline_s")
    extra = " (extrapolated)" if r.get("baseline_offline_extrapolated") else ""
    cells = [V, _ms(r["engine_iter_s"]), f"{_ms(r['engine_coord_iter_s'])} ({100 * share:.0f} %)",
             f"{_ms(r['engine_decrypt_first_s'])} / {_ms(r['engine_decrypt_tracked_s'])}",
             f"{r['engine_offline_s'] + r['engine_pool_fill_s']:.1f} s",
             "-" if base is None else f"{1e3 * base:.0f} ms",
             "-" if offline_b is None else f"{offline_b:.1f} s{extra}",
             "-" if r.get("speedup") is None else f"**{r['speedup']:.0f}x**",
             _x(r.get("speedup_single_process")), _x(r.get("speedup_dense"))]
    return "| " + " | ".join(cells) + " |"


def main(paths: list[str]) -> int:
    print("| V | engine iter | coordinator (share of the iteration) | robot round: first of a step / later "
          "| offline | phe baseline iter | baseline offline | speedup | single process | dense points |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    notes = []
    for path in paths:
        with open(path) as fh:
            doc = json.load(fh)
        notes.append(f"{path}: {doc['cpu']}, {doc['cores']} cores, load {doc['load_avg_1m']:.2f} before the run")
        for V, r in sorted(doc["results"].items(), key=lambda kv: int(kv[0])):
            print(row(V, r))
    print()
    for n in notes:
        print(n)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
