"""Each robot's CPU time per round (first / later) at several platoon sizes and problem variants.

Why: ``pmpc bench`` reports the *slowest* robot per round; to see what grows
with V one needs every robot's figure, and the layout
facts (int bits, slot width, blocks per robot) that explain it. Variants:
``hard`` (the bench's thesis problem, hard constraints), ``soft`` (as
``pmpc provision`` builds it: ``PlatoonParams.soft()``), each at full scale
or robot scale (1/20).

    PYTHONPATH=. python3 scripts/per_robot_rounds.py --vehicles 4,50 --variants full-hard,robot-soft
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def _qp(V: int, variant: str):
    from pmpc.control.qp import PlatoonParams, build_qp

    scale, kind = variant.split("-")
    p = PlatoonParams(V)
    if kind == "soft":
        p = p.soft()
    if scale == "robot":
        p = p.scaled(1 / 20)
    return build_qp(p)


def _points(qp, steps: int = 60):
    """The plaintext closed loop's steps, recorded as the bench replays them."""
    from pmpc_app.commands.bench import recorded_steps

    return recorded_steps(qp, steps, qp.params.d_safe / 10.0)


def measure(V: int, variant: str, keys, steps: int) -> dict:
    """Per robot: median first / later round CPU (ms), blocks owned; layout facts."""
    from pmpc_app.engine import Engine

    qp = _qp(V, variant)
    traj = _points(qp, steps)
    eng = Engine(qp, [keys], coord_workers=1, pool_size=4)
    try:
        n0 = len(eng.stats.robot_cpu_s)
        for states, mu0, ys in traj:
            eng.begin_step(states, mu0)
            for y in ys:
                eng.affine(y)
        first = [[] for _ in eng.robots]
        later = [[] for _ in eng.robots]
        for is_first, per in eng.stats.robot_cpu_s[n0:]:
            for i, t in enumerate(per):
                (first if is_first else later)[i].append(t)
        lay = eng.layout
        robots = [{"index": i, "blocks": len(lay.blocks_of(i)),
                   "cols": sum(len(lay.blocks[b].cols) for b in lay.blocks_of(i)),
                   "first_ms": 1e3 * float(np.median(first[i])),
                   "later_ms": 1e3 * float(np.median(later[i])) if later[i] else None}
                  for i in range(len(eng.robots))]
        return {"V": V, "variant": variant, "int_bits": lay.int_bits, "slot_bits": lay.slot_width,
                "blocks": len(lay.blocks), "robots": robots, "load_1m": os.getloadavg()[0]}
    finally:
        eng.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", default="4,50")
    ap.add_argument("--variants", default="full-hard,full-soft,robot-hard,robot-soft")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--key-bits", type=int, default=2048)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from phe import paillier

    keys = paillier.generate_paillier_keypair(n_length=args.key_bits)
    rows = []
    for variant in args.variants.split(","):
        for V in (int(v) for v in args.vehicles.split(",")):
            t0 = time.perf_counter()
            r = measure(V, variant, keys, args.steps)
            rows.append(r)
            worst = max(x["later_ms"] or 0 for x in r["robots"])
            lead, mid = r["robots"][0], r["robots"][len(r["robots"]) // 2]
            print(f"{variant:10s} V={V:2d} int_bits={r['int_bits']} slot={r['slot_bits']} "
                  f"leader blocks={lead['blocks']} cols={lead['cols']} later={lead['later_ms']:.3f} ms "
                  f"first={lead['first_ms']:.3f}; mid later={mid['later_ms']:.3f}; slowest later={worst:.3f} ms "
                  f"(load {r['load_1m']:.2f}, {time.perf_counter() - t0:.0f} s)", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
