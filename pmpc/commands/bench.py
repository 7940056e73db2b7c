"""``pmpc bench``: measure the packed engine against the element-wise phe baseline.

Both run in the same process on identical problems: the reference scenario's
QP (thesis start, full scale unless ``--robot-scale``), the same key, and the
same sequence of public points ``y`` (the first iterations of the plaintext
FISTA run, so the sparsity of ``y`` is the real one). An engine iteration is
the coordinator's map plus the slowest robot's validate-decrypt-decode; the
robots' projection is plaintext vector work and is included in neither side.
``engine_dense_iter_s`` / ``baseline_dense_iter_s`` repeat both at dense
points ``y`` (every entry non-zero, mixed signs, the real magnitude): the
worst case for the engine (zero ``y_j`` cost it nothing), ``speedup_dense``.

Benches are named functions in :data:`BENCHES`; a flag selects which run
(default: ``packed``; ``--decrypt``: robot-side decryption only;
``--fusion``: the onboard sensor fusion against plant_sim truth; ``--sim``:
the simulator's speed, 10 robots in lockstep, against real time;
``--network``: the encrypted rounds over loopback TLS, all processes here).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from typing import Callable

from pmpc.errors import UserError

NAME = "bench"
HELP = "benchmarks: packed engine vs phe baseline, decryption, fusion, simulator, network"
DESCRIPTION = __doc__


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicles", default="2,4,10", help="comma-separated platoon sizes (default 2,4,10)")
    parser.add_argument("--key-bits", type=int, default=2048, help="Paillier modulus size (default 2048)")
    parser.add_argument("--json", metavar="PATH|-", help="also write the results as JSON ('-' = stdout)")
    parser.add_argument("--iters", type=int, default=20, help="engine iterations measured per V (default 20)")
    parser.add_argument("--baseline-iters", type=int, default=None,
                        help="baseline iterations per V (default 3, 1 for V > 4)")
    parser.add_argument("--baseline-offline-sample", type=int, default=None,
                        help="encrypt only this many baseline entries with obfuscation and extrapolate "
                             "(default: all for V <= 4, 256 beyond)")
    parser.add_argument("--no-baseline", action="store_true", help="skip the element-wise baseline")
    parser.add_argument("--robot-scale", action="store_true", help="use the 1/20 robot-scale QP")
    parser.add_argument("--window", type=int, default=6, help="coordinator fixed-base window bits")
    parser.add_argument("--workers", type=int, default=1, help="coordinator threads (default 1)")
    parser.add_argument("--reps", type=int, default=50, help="repetitions for --decrypt (default 50)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--fusion", action="store_true",
                       help="sensor fusion vs plant_sim truth (speed/gap RMS against raw signals)")
    which.add_argument("--sim", action="store_true",
                       help="plant_sim speed: robots (first of --vehicles, default 10) in lockstep vs real time")
    which.add_argument("--network", action="store_true",
                       help="encrypted rounds over loopback TLS: per-step latency (first of --vehicles)")
    parser.add_argument("--seconds", type=float, default=None,
                        help="simulated seconds for --fusion (default 60) and --sim (default 10)")
    parser.add_argument("--steps", type=int, default=300, help="control steps for --network (default 300)")
    which.add_argument("--decrypt", action="store_true",
                        help="only the robot-side decryption time: half vs CRT vs phe")


def _parse_vehicles(text: str) -> list[int]:
    try:
        vs = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UserError(f"--vehicles must be comma-separated integers, got {text!r}") from None
    if not vs or any(v < 2 or v > 50 for v in vs):
        raise UserError(f"--vehicles: each platoon size must be 2..50, got {text!r}")
    return vs


def _environment() -> dict:
    import gmpy2
    import phe

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import os
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "gmpy2": gmpy2.version(), "phe": getattr(phe, "__version__", "1.5"),
            "load_avg_1m": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}


def _problem(V: int, robot_scale: bool, iters: int):
    """The reference scenario's hardest step: its QP, states, ``c_mu`` and public points ``y``.

    Runs the plaintext closed loop (FISTA) and keeps the step with the most
    iterations (the join transient), so ``y`` has the real sparsity and
    signs; its points are cycled if it has fewer than ``iters``.
    """
    import numpy as np
    from pmpc.control.closed_loop import run_closed_loop
    from pmpc.control.dual import FISTA
    from pmpc.control.qp import PlatoonParams, build_qp

    scale = 1 / 20 if robot_scale else 1.0
    params = PlatoonParams(V) if not robot_scale else PlatoonParams(V).scaled(scale)
    qp = build_qp(params)
    best: dict = {"ys": []}
    momentum = FISTA.new_momentum()

    def step(qp_, states, mu0, max_iter):
        c_mu = qp.c_mu(states)
        ys: list = []

        def affine(y):
            ys.append(y.copy())
            return y + qp.eta * (qp.H_mu @ y + c_mu)

        sol = FISTA.solve(qp.H_mu, c_mu, qp.eta, params.delta, qp.groups, mu0, max_iter,
                          affine=affine, momentum=momentum)
        if len(ys) > len(best["ys"]):
            best.update(ys=ys, states=[np.array(s) for s in states], c_mu=c_mu)
        return sol

    run_closed_loop(qp, step, steps=300, length_scale=scale)
    ys, seq = list(best["ys"]), list(best["ys"])
    while len(ys) < iters:
        ys.append(seq[len(ys) % len(seq)])
    return qp, best["states"], best["c_mu"], ys[:iters]


def _dense_points(ys, count: int):
    """Worst-case public points: every entry non-zero, mixed signs, the real magnitude."""
    import numpy as np

    rng = np.random.default_rng(1)
    peak = max(1.0, float(np.max(np.abs(ys))))
    return [rng.uniform(-peak, peak, len(ys[0])) for _ in range(count)]


def _bench_engine(qp, keys, states, ys, args) -> dict:
    import numpy as np
    from pmpc.engine import Engine

    pk, sk = keys
    eng = Engine(qp, pk, sk, window=args.window, coord_workers=args.workers, pool_size=8)
    try:
        eng.begin_step(states)
        for y in ys:
            eng.affine(y)
        coord, dec = np.array(eng.stats.coord_s), np.array(eng.stats.decrypt_s)
        start = len(eng.stats.coord_s)
        for y in _dense_points(ys, max(3, len(ys) // 4)):
            eng.affine(y)
        dense = np.array(eng.stats.coord_s[start:]) + np.array(eng.stats.decrypt_s[start:])
        return {
            "engine_iter_s": float(np.mean(coord + dec)),
            "engine_coord_iter_s": float(np.mean(coord)),
            "engine_decrypt_iter_s": float(np.mean(dec)),
            "engine_dense_iter_s": float(np.mean(dense)),
            "engine_offline_s": eng.stats.offline_s,
            "engine_pool_fill_s": eng.stats.pool_fill_s,
            "engine_contrib_step_s": eng.stats.contrib_s[0],
            "y_nonzero_fraction": float(np.mean([np.count_nonzero(y) / y.size for y in ys])),
            "layout": {"mode": eng.layout.mode, "slot_bits": eng.layout.slot_width,
                       "blocks": len(eng.layout.blocks),
                       "column_ciphertexts": sum(len(b.cols) for b in eng.layout.blocks),
                       "h_frac_bits": eng.layout.h_frac_bits, "y_frac_bits": eng.layout.y_frac_bits,
                       "int_bits": eng.layout.int_bits, "guard_bits": eng.layout.guard_bits},
        }
    finally:
        eng.close()


def _bench_baseline(qp, keys, c_mu, ys, V: int, args) -> dict:
    import numpy as np
    from pmpc.baseline_phe import ElementwiseBaseline

    pk, sk = keys
    sample = args.baseline_offline_sample
    if sample is None and V > 4:
        sample = 256
    base = ElementwiseBaseline(qp, pk, sk, offline_sample=sample)
    contrib = base.begin_step(c_mu)
    k = args.baseline_iters if args.baseline_iters is not None else (3 if V <= 4 else 1)
    runs = [base.iteration(y) for y in ys[:max(1, k)]]
    dense = base.iteration(_dense_points(ys, 1)[0])
    return {"baseline_dense_iter_s": dense.iter_s,"baseline_iter_s": float(np.mean([r.iter_s for r in runs])),
            "baseline_coord_iter_s": float(np.mean([r.coord_s for r in runs])),
            "baseline_decrypt_iter_s": float(np.mean([r.decrypt_s for r in runs])),
            "baseline_offline_s": base.offline_s,
            "baseline_offline_extrapolated": base.offline_extrapolated,
            "baseline_contrib_step_s": contrib, "baseline_iters_measured": len(runs)}


def bench_packed(args, keys) -> dict:
    """Engine vs element-wise baseline per platoon size."""
    out = {}
    for V in _parse_vehicles(args.vehicles):
        qp, states, c_mu, ys = _problem(V, args.robot_scale, max(1, args.iters))
        row = {"n_mu": qp.n_mu}
        row.update(_bench_engine(qp, keys, states, ys, args))
        if not args.no_baseline:
            row.update(_bench_baseline(qp, keys, c_mu, ys, V, args))
            row["speedup"] = row["baseline_iter_s"] / row["engine_iter_s"]
            row["speedup_dense"] = row["baseline_dense_iter_s"] / row["engine_dense_iter_s"]
        out[str(V)] = row
        _print_row(V, row)
    return out


def bench_decrypt(args, keys) -> dict:
    """Robot-side decryption of one iteration's result block: half vs CRT vs phe."""
    import numpy as np
    from pmpc.engine import Engine

    V = _parse_vehicles(args.vehicles)[0]
    qp, states, _, ys = _problem(V, args.robot_scale, 2)
    pk, sk = keys
    eng = Engine(qp, pk, sk, coord_workers=1, pool_size=4)
    try:
        eng.begin_step(states)
        c = eng.coordinator.apply(ys[-1])[eng.robots[-1].own_blocks[0]]
        robot, key, b = eng.robots[-1], eng.key, eng.robots[-1].own_blocks[0]
        cases: dict[str, Callable[[], object]] = {
            "half_s": lambda: key.decrypt_half(c),
            "crt_parallel_s": lambda: key.decrypt_crt(c, parallel=True),
            "crt_serial_s": lambda: key.decrypt_crt(c, parallel=False),
            "phe_raw_decrypt_s": lambda: sk.raw_decrypt(int(c)),
            "robot_decrypt_decode_s": lambda: robot.decrypt_block(b, c),
        }
        row = {"layout_mode": eng.layout.mode}
        for name, fn in cases.items():
            fn()
            t0 = time.perf_counter()
            for _ in range(args.reps):
                fn()
            row[name] = (time.perf_counter() - t0) / args.reps
        _print_row(V, row)
        return {str(V): row}
    finally:
        eng.close()


def bench_fusion(args, keys) -> dict:  # noqa: ARG001 (no keys needed)
    """Onboard fusion against simulator truth (issue targets: ratios in one run)."""
    from pmpc.bench.fusion import format_table, run_fusion_suite

    suite = run_fusion_suite(seconds=args.seconds or 60.0)
    print(format_table(suite))
    return suite


def bench_sim(args, keys) -> dict:  # noqa: ARG001
    """plant_sim in lockstep with thin hosts in a child process: simulated / wall time."""
    from plant_sim.bench import run_sim_bench

    V = _parse_vehicles(args.vehicles)[0] if args.vehicles != "2,4,10" else 10
    row = run_sim_bench(vehicles=V, seconds=args.seconds or 10.0)
    print(f"{row['vehicles']} robots, {row['sim_s']:.1f} s simulated in {row['wall_s']:.2f} s wall: "
          f"{row['ratio']:.1f}x real time (target >= 20x), stalls {row['stalls']}")
    return row


def bench_network(args, keys) -> dict:  # noqa: ARG001 (the bench provisions its own fleet)
    """The distributed system over loopback TLS (coordinator and robot processes)."""
    from pmpc.bench.network import format_report, run_network_bench

    V = _parse_vehicles(args.vehicles)[0] if args.vehicles != "2,4,10" else 4
    row = run_network_bench(vehicles=V, steps=args.steps, key_bits=args.key_bits)
    print(format_report(row))
    return row


#: Named benches; each takes (args, keys) and returns a JSON-able dict.
BENCHES: dict[str, Callable] = {"packed": bench_packed, "decrypt": bench_decrypt, "fusion": bench_fusion,
                                "sim": bench_sim, "network": bench_network}
#: Benches that need a Paillier key pair generated up front.
NEEDS_KEYS = {"packed", "decrypt"}


def _print_row(V: int, row: dict) -> None:
    print(f"V={V}")
    for k, v in row.items():
        if isinstance(v, float):
            print(f"  {k:28s} {v:.6g}")
        elif not isinstance(v, dict):
            print(f"  {k:28s} {v}")
    sys.stdout.flush()


def run(args: argparse.Namespace) -> int:
    from phe import paillier

    if args.key_bits < 256 or args.key_bits % 2:
        raise UserError(f"--key-bits must be an even number >= 256, got {args.key_bits}")
    if args.iters < 1 or args.reps < 1:
        raise UserError("--iters and --reps must be >= 1")
    _parse_vehicles(args.vehicles)
    env = _environment()
    for k in ("cpu", "cores", "gmpy2", "load_avg_1m"):
        print(f"{k}: {env[k]}")
    name = next((n for n in ("decrypt", "fusion", "sim", "network") if getattr(args, n)), "packed")
    keys, keygen = None, 0.0
    if name in NEEDS_KEYS:
        t0 = time.perf_counter()
        keys = paillier.generate_paillier_keypair(n_length=args.key_bits)
        keygen = time.perf_counter() - t0
        print(f"key_bits: {args.key_bits}\nkeygen_s: {keygen:.4g}")
    results = BENCHES[name](args, keys)
    doc = {"bench": name, "key_bits": args.key_bits, "keygen_s": keygen, **env, "results": results}
    if args.json:
        text = json.dumps(doc, indent=2)
        if args.json == "-":
            print(text)
        else:
            try:
                with open(args.json, "w") as fh:
                    fh.write(text + "\n")
            except OSError as exc:
                raise UserError(f"cannot write {args.json}: {exc.strerror}") from None
    return 0
