#!/usr/bin/env python3
"""Tables of docs/performance.md from ``pmpc bench --json`` files (no measuring here: it formats).

Usage::

    python3 scripts/bench_tables.py decrypt docs/data/decrypt.json
    python3 scripts/bench_tables.py engine|keys|network|fusion|sim JSON...

Each table is followed by the machine it was measured on (CPU, cores, the
1-minute load before and, where recorded, after the run) and the command
that made the JSON, so a figure never travels without its conditions.
``scripts/docs_tables.py`` runs these to regenerate or check the documents.
"""

from __future__ import annotations

import json
import sys
from typing import Callable


def machine(path: str, doc: dict) -> str:
    """One line: where and under what load the JSON was measured, and by which command."""
    load = f"load {doc['load_avg_1m']:.2f} before the run"
    if doc.get("load_avg_1m_after") is not None:
        load += f", {doc['load_avg_1m_after']:.2f} after"
    cmd = f", `{doc['command']}`" if doc.get("command") else ""
    return f"{path}: {doc['cpu']}, {doc['cores']} cores, {load}{cmd}"


def _ms(seconds: float) -> str:
    return f"{1e3 * seconds:.3f} ms"


def decrypt(doc: dict) -> list[str]:
    lines = ["| V | first round of a step, median (p99) | later round, median (p99) | half decryption (CPU) "
             "| CRT decryption | phe decryption | first / later | later / half |",
             "|---|---|---|---|---|---|---|---|"]
    for V, r in sorted(doc["results"].items(), key=lambda kv: int(kv[0])):
        lines.append(f"| {V} | {_ms(r['round_first_median_s'])} ({_ms(r['round_first_p99_s'])}) "
                     f"| {_ms(r['round_later_median_s'])} ({_ms(r['round_later_p99_s'])}) "
                     f"| {_ms(r['half_cpu_s'])} | {_ms(r['crt_serial_s'])} | {_ms(r['phe_raw_decrypt_s'])} "
                     f"| {r['first_vs_later_median']:.2f} | {r['later_vs_half_median']:.3f} |")
    return lines


def _x(v: float | None) -> str:
    return "-" if v is None else f"{v:.0f}x"


def _engine_row(V: str, r: dict) -> str:
    share = r["engine_coord_iter_s"] / r["engine_iter_all_s"]
    base, offline_b = r.get("baseline_iter_s"), r.get("baseline_offline_s")
    extra = " (extrapolated)" if r.get("baseline_offline_extrapolated") else ""
    cells = [V, _ms(r["engine_iter_s"]), f"{_ms(r['engine_coord_iter_s'])} ({100 * share:.0f} %)",
             f"{_ms(r['engine_decrypt_first_s'])} / {_ms(r['engine_decrypt_tracked_s'])}",
             f"{r['engine_offline_s'] + r['engine_pool_fill_s']:.1f} s",
             "-" if base is None else f"{1e3 * base:.0f} ms",
             "-" if offline_b is None else f"{offline_b:.1f} s{extra}",
             "-" if r.get("speedup") is None else f"**{r['speedup']:.0f}x**",
             _x(r.get("speedup_single_process")), _x(r.get("speedup_dense"))]
    return "| " + " | ".join(cells) + " |"


def engine(doc: dict) -> list[str]:
    """The engine iteration (the coordinator's map and the slowest robot's decryption) against phe's."""
    return [_engine_row(V, r) for V, r in sorted(doc["results"].items(), key=lambda kv: int(kv[0]))]


ENGINE_HEADER = ["| V | engine iter | coordinator (share of the iteration) | robot round: first of a step / later "
                 "| offline | phe baseline iter | baseline offline | speedup | single process | dense points |",
                 "|---|---|---|---|---|---|---|---|---|---|"]


_KEYS_ROWS = (("keygen", "keygen_one_s", "keygen_per_robot_s", "s", 2),
              ("`pmpc provision`, keygen excluded (best of 3)", "provision_shared_key_s", "provision_per_robot_s",
               "s", 3),
              ("engine offline set-up (tables, pools, trackers)", "offline_shared_s", "offline_per_robot_s", "s", 2),
              ("engine iteration (coordinator + slowest robot)", "iteration_shared_ms", "iteration_per_robot_ms",
               "ms", 2),
              ("a middle robot's obfuscators per step", "robot_refill_per_step_today_ms", "robot_refill_per_step_ms",
               "ms", 1),
              ("contribution frame", "contribution_frame_v4_bytes", "contribution_frame_bytes", "B", 0),
              ("sealed blob", "sealed_blob_v4_bytes", "sealed_blob_bytes", "B", 0),
              ("Welcome frame (once per connection)", "welcome_frame_v4_bytes", "welcome_frame_bytes", "B", 0))


def keys(doc: dict) -> list[str]:
    lines = []
    for V, r in sorted(doc["results"].items(), key=lambda kv: int(kv[0])):
        lines += [f"| V = {V} | one fleet key | one key per robot | ratio |", "|---|---|---|---|"]
        for label, one, per, unit, digits in _KEYS_ROWS:
            ratio = r[per] / r[one] if r[one] else float("nan")
            lines.append(f"| {label} | {r[one]:.{digits}f} {unit} | {r[per]:.{digits}f} {unit} | {ratio:.2f} |")
        lines.append(f"| an obfuscator under a neighbour's key: full `r^n` / short exponent / own key by CRT "
                     f"| | {r['obfuscator_neighbour_full_ms']:.2f} / {r['obfuscator_neighbour_short_exp_ms']:.2f} / "
                     f"{r['obfuscator_own_crt_ms']:.2f} ms | |")
    return lines


def network(doc: dict) -> list[str]:
    r = doc["results"]
    lat, ov = r["latency_ms"], r["overhead_per_round_ms"]
    return ["| V | steps | step latency median / p99 / max | wall | rounds total / max | network overhead per round, "
            "median (p90) |",
            "|---|---|---|---|---|---|",
            f"| {r['vehicles']} | {r['steps']} | {lat['median']:.1f} / {lat['p99']:.1f} / {lat['max']:.1f} ms "
            f"| {r['wall_s']:.1f} s | {r['rounds']['total']} / {r['rounds']['max']} "
            f"| {ov['median']:.2f} ms ({ov['p90']:.2f} ms) |"]


def fusion(doc: dict) -> list[str]:
    s = doc["results"]
    lines = ["| run | speed RMS fused | finite-differenced encoders | ratio | gap RMS fused | one raw front sensor "
             "| ratio |", "|---|---|---|---|---|---|---|"]
    for label, r in (("nominal", s["nominal"]), (f"{s['degraded']['fail_rate']:.0%} failed reads", s["degraded"])):
        lines.append(f"| {label} | {1e3 * r['speed_rms_fused']:.2f} mm/s | {1e3 * r['speed_rms_fd']:.2f} mm/s "
                     f"| {r['speed_ratio']:.2f} | {1e3 * r['gap_rms_fused']:.2f} mm | {1e3 * r['gap_rms_raw']:.2f} mm "
                     f"| {r['gap_ratio']:.2f} |")
    lines.append("")
    lines.append(f"Degraded against nominal error: {s['degraded_factor']:.2f}x.")
    return lines


def sim(doc: dict) -> list[str]:
    r = doc["results"]
    return ["| robots | simulated | wall | faster than real time | stalls |", "|---|---|---|---|---|",
            f"| {r['vehicles']} | {r['sim_s']:.1f} s | {r['wall_s']:.2f} s | {r['ratio']:.1f}x | {r['stalls']} |"]


KINDS: dict[str, Callable[[dict], list[str]]] = {"engine": engine, "decrypt": decrypt, "keys": keys, "network": network,
                                                 "fusion": fusion, "sim": sim}


def main(argv: list[str]) -> int:
    if len(argv) < 2 or argv[0] not in KINDS:
        print(f"usage: bench_tables.py {{{','.join(KINDS)}}} JSON...", file=sys.stderr)
        return 2
    notes = []
    if argv[0] == "engine":  # one table from several files (platoon sizes run apart)
        print("\n".join(ENGINE_HEADER))
    for path in argv[1:]:
        with open(path) as fh:
            doc = json.load(fh)
        print("\n".join(KINDS[argv[0]](doc)))
        notes.append(machine(path, doc))
    print()
    print("\n".join(notes))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
