"""What could overlap, measured (docs/overlap.md has the findings).

Why a script and not a ``pmpc bench`` mode: these are one-off questions
(does it pay?), answered once for the docs; the bench keeps the figures
docs/performance.md tracks. Three parts:

``encrypt``  what a robot's contribution costs on the step's critical path
             today (pooled obfuscators), part by part, against what the pool
             computes off it;
``lever9``   one obfuscator: CRT with the own key (lever 12), a full ``r^n``
             from the public modulus alone (a neighbour's key), and DJN's
             short exponent (:mod:`pmpc.crypto.short_exp`) at several windows;
``log``      a demo folder's coordinator log and traces: how long the
             coordinator waits between the first and the last contribution,
             what round 1 costs it (the most that starting round 1 per block
             could win), how steps end (cut by the deadline, the cap, or
             converged: what deadline-aware stepping, lever 10, could win).

    PYTHONPATH=. python3 scripts/overlap_bench.py encrypt lever9
    PYTHONPATH=. python3 scripts/overlap_bench.py log --dir OUT   # after `pmpc demo --realtime --out OUT`

Every figure is CPU time of this thread (``time.thread_time``) unless it
says wall; the 1-minute load average is printed beside each part.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import time
from pathlib import Path
from typing import Callable

import numpy as np


def _cpu(fn: Callable[[], object], reps: int) -> float:
    """Median CPU seconds of ``fn`` over ``reps`` calls (one warm-up)."""
    fn()
    out = []
    for _ in range(reps):
        c0 = time.thread_time()
        fn()
        out.append(time.thread_time() - c0)
    return float(np.median(out))


def _keys(bits: int):
    from phe import paillier

    return paillier.generate_paillier_keypair(n_length=bits)


def part_encrypt(bits: int, reps: int) -> dict:
    """A follower's contribution (robot-scale V = 4 fleet): the whole ``encrypt_share`` and its
    parts, with pooled obfuscators as the client uses them; and one pooled obfuscator's cost."""
    import gmpy2

    from pmpc.control.qp import PlatoonParams, build_qp
    from pmpc_app.engine import Engine

    qp = build_qp(PlatoonParams(4).soft().scaled(1 / 20))
    pk, sk = _keys(bits)
    eng = Engine(qp, [(pk, sk)], pool_size=4 * reps + 8)
    try:
        robot = eng.robots[1]
        share = np.linspace(-0.3, 0.4, qp.n_mu)
        lay, key = robot.layout, robot.key
        b = robot.contrib_blocks[0]
        blk = lay.blocks[b]
        m = lay.encode_contribution(b, share[list(blk.rows)])
        ob = key.obfuscator()
        step = iter(range(10**6))
        row = {
            "ciphertexts_per_contribution": len(robot.contrib_blocks),
            "encrypt_share_ms": 1e3 * _cpu(lambda: robot.encrypt_share(share, next(step)), reps),
            "encode_ms": 1e3 * _cpu(lambda: lay.encode_contribution(b, share[list(blk.rows)]), reps),
            "mulmod_ms": 1e3 * _cpu(lambda: key.encrypt_with(m, ob), reps),
            "invert_mod_p2_ms": 1e3 * _cpu(lambda: gmpy2.invert(ob % key.p2, key.p2), reps),
            "pooled_obfuscator_crt_ms": 1e3 * _cpu(key.obfuscator, max(3, reps // 5)),
        }
        if robot.sealer is not None:
            owner = lay.blocks[robot.contrib_blocks[-1]].owner
            if owner != robot.index:
                row["seal_ms"] = 1e3 * _cpu(lambda: robot.sealer.seal(1, robot.contrib_blocks[-1], owner, 12345), reps)
        return row
    finally:
        eng.close()


def part_lever9(bits: int, reps: int) -> dict:
    """One obfuscator by each method; DJN's table build time and size per modulus."""
    import gmpy2

    from pmpc.crypto.paillier_raw import RawPrivateKey
    from pmpc.crypto.short_exp import ShortExponentRandomness, full_obfuscator

    pk, sk = _keys(bits)
    key = RawPrivateKey(pk, sk)
    slow = max(3, reps // 5)
    row = {"crt_own_key_ms": 1e3 * _cpu(key.obfuscator, slow),
           "full_rn_public_key_ms": 1e3 * _cpu(lambda: full_obfuscator(pk.n), slow)}
    for label, kw in (("djn_w4", {"window": 4}), ("djn_w6", {"window": 6}), ("djn_w8", {"window": 8}),
                      ("short256_w6", {"window": 6, "exponent_bits": 256, "allow_shorter": True})):
        c0 = time.thread_time()
        src = ShortExponentRandomness(pk.n, **kw)
        build = time.thread_time() - c0
        entries = sum(len(r) for r in src._rows)
        row[f"{label}_ms"] = 1e3 * _cpu(src.obfuscator, reps)
        row[f"{label}_build_s"] = build
        row[f"{label}_table_mb"] = entries * (2 * bits // 8) / 1e6
        assert sk.raw_decrypt(int(src.obfuscator())) == 0
    row["djn_w6_speedup_vs_full_rn"] = row["full_rn_public_key_ms"] / row["djn_w6_ms"]
    row["djn_w6_speedup_vs_crt"] = row["crt_own_key_ms"] / row["djn_w6_ms"]
    del gmpy2
    return row


_METRICS = re.compile(r"metrics fleet=\S+ step=(\d+) status=(\w+) rounds=(\d+) compute_ms=([\d.]+) "
                      r"network_ms=([\d.]+) wait_ms=([\d.]+) contrib_ms=([\d.]+) wall_ms=([\d.]+)")


def _q(a) -> dict:
    a = np.asarray(a, dtype=float)
    if not a.size:
        return {}
    return {"median": round(float(np.median(a)), 3), "p90": round(float(np.percentile(a, 90)), 3),
            "p99": round(float(np.percentile(a, 99)), 3), "n": int(a.size)}


def part_log(folder: Path) -> dict:
    """From a demo folder: the contributions' spread, the compute per round, how steps end."""
    rows = [m.groups() for m in _METRICS.finditer((folder / "coordinator.log").read_text())]
    contrib = [float(r[6]) for r in rows]
    per_round = [float(r[3]) / (int(r[2]) + 1) for r in rows if int(r[2]) > 0]  # fold + rounds
    status: dict[str, int] = {}
    for r in rows:
        status[r[1]] = status.get(r[1], 0) + 1
    m = json.loads((folder / "metrics.json").read_text())
    cap = int(m.get("max_iter_per_step") or 0)
    lat = m.get("step_latency_ms", {})
    # A step cut with fewer rounds than the cap was cut by round admission (the deadline):
    # what a longer budget (lever 10) could have given more rounds, and how many.
    short = [cap - int(r[2]) for r in rows if r[1] in ("cut", "late") and cap and int(r[2]) < cap]
    return {"steps": len(rows), "status": status, "cap": cap,
            "cut_before_cap": len(short), "rounds_lost_to_deadline": int(sum(short)),
            "contrib_spread_ms": _q(contrib), "compute_per_round_ms": _q(per_round),
            "step_latency_ms": {k: lat.get(k) for k in ("median", "p99", "max")},
            "late_robot_steps": m.get("deadline_misses"), "robot_steps": m.get("robot_steps"),
            "iterations_max": m.get("iterations_max"), "steps_cut": m.get("steps_cut")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("parts", nargs="+", choices=["encrypt", "lever9", "log"])
    ap.add_argument("--key-bits", type=int, default=2048)
    ap.add_argument("--reps", type=int, default=50)
    ap.add_argument("--dir", type=Path, default=None, help="demo output folder for 'log'")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    out = {}
    for part in args.parts:
        load = os.getloadavg()[0]
        if part == "encrypt":
            out[part] = part_encrypt(args.key_bits, args.reps)
        elif part == "lever9":
            out[part] = part_lever9(args.key_bits, args.reps)
        else:
            out[part] = part_log(args.dir)
        out[part]["load_1m_before"] = round(load, 2)
        out[part]["load_1m_after"] = round(os.getloadavg()[0], 2)
        print(part, json.dumps(out[part], indent=1), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
