"""``pmpc bench``: measure the packed engine against the element-wise phe baseline.

Both run in the same process on identical problems: the reference scenario's
QP (thesis start, full scale unless ``--robot-scale``), the same key, and the
same public points ``y``: the iterations of the plaintext FISTA run's
hardest step (the join transient), in solver order, so the sparsity and the
step-to-step moves of ``y`` are the real ones. An engine iteration is the
coordinator's map plus the slowest robot's validate-decrypt-decode (by
tracking, :mod:`pmpc.crypto.tracked`; the first of a step from the sealed
randomness, carried over in the round itself here since the passes replay
one step's points); the robots' projection is plaintext vector
work and is included in neither side. The baseline runs at points spread
over the step, interleaved with the engine's same points so both see the
same machine state; ``speedup`` compares them there.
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
import os
import platform
import sys
import time
from typing import Callable

from pmpc.errors import UserError

NAME = "bench"
HELP = "benchmarks: packed engine vs phe baseline, decryption, fusion, simulator, network"
DESCRIPTION = """\
Measure the packed Paillier engine against the element-wise phe baseline, in
the same process, on the same problem and key: the reference scenario's QP
(thesis start, full scale unless --robot-scale) at the public points y of its
hardest step (the join transient), in solver order. An engine iteration is
the coordinator's encrypted map plus the slowest robot's validation,
decryption and decoding (a half decryption in a step's first round, tracking
afterwards); the robots' projection is plaintext and counted on neither side.
The baseline runs at a few of the same points, interleaved with the engine so
both see the same machine state: "speedup". "speedup_dense" repeats both at
dense points y (every entry non-zero), the engine's worst case.

One flag picks another bench instead:
  --decrypt   robot-side decryption only: half vs CRT vs phe
  --fusion    the onboard sensor fusion against the simulator's truth
  --sim       the simulator's speed, robots in lockstep, against real time
  --network   the encrypted rounds over loopback TLS, all processes here
  --keys      one key per robot vs one for the fleet (cost of per-robot keys)
  --capacity  fleets one coordinator process (and, with --workers, one host) holds at
              10 Hz, from replayed real robot traffic (V = 4 and 10 by default)

Examples:
  pmpc bench --vehicles 4 --key-bits 2048
  pmpc bench --decrypt --key-bits 2048
  pmpc bench --network --vehicles 4 --steps 100
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicles", default="2,4,10", help="comma-separated platoon sizes (default 2,4,10)")
    parser.add_argument("--key-bits", type=int, default=2048, help="Paillier modulus size (default 2048)")
    parser.add_argument("--json", metavar="PATH|-", help="also write the results as JSON ('-' = stdout)")
    parser.add_argument("--iters", type=int, default=40,
                        help="public points y per V: the hardest step's iterations (default 40)")
    parser.add_argument("--baseline-iters", type=int, default=None,
                        help="points (spread over the --iters) where the baseline runs too "
                             "(default 8 for V=2, 6 for V<=4, 3 beyond)")
    parser.add_argument("--baseline-offline-sample", type=int, default=None,
                        help="encrypt only this many baseline entries with obfuscation and extrapolate "
                             "(default: all for V <= 4, 256 beyond)")
    parser.add_argument("--no-baseline", action="store_true", help="skip the element-wise baseline")
    parser.add_argument("--robot-scale", action="store_true", help="use the 1/20 robot-scale QP")
    parser.add_argument("--window", type=int, default=None,
                        help="coordinator fixed-base window bits (default: widest that fits 192 MB)")
    parser.add_argument("--workers", type=int, default=None,
                        help="coordinator processes sharing the multiplications (default: 2 where it "
                             "pays, V >= 4 on 2+ cores); the single-process figure is printed too")
    parser.add_argument("--reps", type=int, default=50, help="repetitions for --decrypt (default 50)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--fusion", action="store_true",
                       help="sensor fusion vs plant_sim truth (speed/gap RMS against raw signals)")
    which.add_argument("--sim", action="store_true",
                       help="plant_sim speed: robots (first of --vehicles, default 10) in lockstep vs real time")
    which.add_argument("--network", action="store_true",
                       help="encrypted rounds over loopback TLS: per-step latency (first of --vehicles)")
    parser.add_argument("--seconds", type=float, default=None,
                        help="simulated seconds for --fusion (default 60), --sim (default 10) and "
                             "--realtime (default 60)")
    parser.add_argument("--steps", type=int, default=300,
                        help="control steps for --network, and replayed by --decrypt (default 300)")
    which.add_argument("--realtime", action="store_true",
                       help="the whole demo in real time at the Tinker Board profile (join 60 s, brake, "
                            "sinusoid, tram, and brake on a board with its half decryption doubled), scored "
                            "against the real-time targets, with the load beside each figure "
                            "(--seconds overrides the 60 s, --robot-cpu the profile, --case picks cases)")
    parser.add_argument("--robot-cpu", metavar="PROFILE",
                        help="--realtime: the robots' computer for every case but the slower board "
                             "(default tinker-board; host: no emulation)")
    parser.add_argument("--no-reservoir", action="store_true",
                        help="--realtime: do not fill the robots' obfuscator reservoirs before each case (every "
                             "obfuscator computed online while driving)")
    parser.add_argument("--case", action="append", metavar="NAME",
                        help="--realtime: run only the cases whose name starts with NAME (repeatable)")
    which.add_argument("--decrypt", action="store_true",
                        help="only the robot-side decryption time: half vs CRT vs phe")
    which.add_argument("--capacity", action="store_true",
                       help="fleets one coordinator holds at 10 Hz with p99 <= 80 ms and <= 0.5 %% late, "
                            "from recorded robot traffic replayed by a load generator (V: --vehicles, "
                            "default 4,10; --workers N adds an N-process host case; --seconds per load "
                            "level, default 8; --steps recorded, default 40)")
    which.add_argument("--keys", action="store_true",
                       help="one key per robot vs one for the fleet, same run: keygen, provisioning, engine "
                            "set-up and iteration, the robot's randomness, message sizes (first of --vehicles)")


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
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "gmpy2": gmpy2.version(), "phe": getattr(phe, "__version__", "1.5"),
            "load_avg_1m": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}


def _problem(V: int, robot_scale: bool, iters: int):
    """The reference scenario's hardest step: its QP, states, ``c_mu`` and public points ``y``.

    The step of the plaintext closed loop (FISTA, :func:`_trajectory`) with
    the most iterations (the join transient), so ``y`` has the real sparsity
    and signs; its points are cycled if it has fewer than ``iters``.
    """
    qp, steps = _trajectory(V, robot_scale, 300)
    states, _, seq = max(steps, key=lambda st: len(st[2]))
    ys = list(seq)
    while len(ys) < iters:
        ys.append(seq[len(ys) % len(seq)])
    return qp, states, qp.c_mu(states), ys[:iters]


def _dense_points(ys, count: int):
    """Worst-case public points: every entry non-zero, mixed signs, the real magnitude."""
    import numpy as np

    rng = np.random.default_rng(1)
    peak = max(1.0, float(np.max(np.abs(ys))))
    return [rng.uniform(-peak, peak, len(ys[0])) for _ in range(count)]


def _sample_indices(total: int, count: int) -> list[int]:
    """``count`` indices spread evenly over ``range(total)`` (first and last included)."""
    if count >= total:
        return list(range(total))
    if count == 1:
        return [0]
    return sorted({round(i * (total - 1) / (count - 1)) for i in range(count)})


def _engine_pass(eng, ys) -> list[tuple[float, float]]:
    """(coordinator, slowest robot's decrypt) per point, the points taken in solver order.

    In order, because the coordinator reuses the previous point's products
    where the difference is cheaper (as it does in a real solve).
    """
    start = len(eng.stats.coord_s)
    for y in ys:
        eng.affine(y)
    return list(zip(eng.stats.coord_s[start:], eng.stats.decrypt_s[start:]))


def _engine(qp, keys, states, args, workers: int):
    from pmpc_app.engine import Engine

    eng = Engine(qp, keys[:len(qp.G)], window=args.window, coord_workers=workers, pool_size=8)
    eng.begin_step(states)
    return eng


def _layout_facts(eng) -> dict:
    lay = eng.layout
    return {"mode": lay.mode, "slot_bits": lay.slot_width, "blocks": len(lay.blocks),
            "column_ciphertexts": sum(len(b.cols) for b in lay.blocks), "h_frac_bits": lay.h_frac_bits,
            "y_frac_bits": lay.y_frac_bits, "int_bits": lay.int_bits, "guard_bits": lay.guard_bits,
            "window": eng.coordinator.window, "coord_processes": 1 + eng.coordinator.workers}


def _default_baseline_points(V: int) -> int:
    return 8 if V <= 2 else 6 if V <= 4 else 3


def bench_packed(args, keys) -> dict:
    """Engine vs element-wise baseline per platoon size, interleaved on identical points.

    At every sampled point the baseline iteration runs and, right after it,
    the engine's (median of 3), so both see the same machine state (this
    shared VM's speed drifts by tens of percent within a minute). The engine
    runs twice: with ``--workers`` coordinator processes (the configured
    figure, ``speedup``) and with one (``speedup_single_process``).
    """
    out = {}
    for V in _parse_vehicles(args.vehicles):
        qp, states, c_mu, ys = _problem(V, args.robot_scale, max(1, args.iters))
        engines = {"configured": _engine(qp, keys, states, args, args.workers)}
        if engines["configured"].coordinator.workers:
            engines["single"] = _engine(qp, keys, states, args, 1)
        try:
            row = _measure(V, qp, keys, states, c_mu, ys, engines, args)
        finally:
            for eng in engines.values():
                eng.close()
        out[str(V)] = row
        _print_row(V, row)
    return out


def _measure(V: int, qp, keys, states, c_mu, ys, engines: dict, args) -> dict:
    import numpy as np
    from pmpc.baseline_phe import ElementwiseBaseline

    pk, sk = keys[0]  # the element-wise baseline is the thesis's: one key for the fleet
    eng = engines["configured"]
    row = {"n_mu": qp.n_mu, "engine_offline_s": eng.stats.offline_s,
           "engine_pool_fill_s": eng.stats.pool_fill_s, "engine_contrib_step_s": eng.stats.contrib_s[0],
           "y_nonzero_fraction": float(np.mean([np.count_nonzero(y) / y.size for y in ys]))}
    k = args.baseline_iters if args.baseline_iters is not None else _default_baseline_points(V)
    sample = set() if args.no_baseline else set(_sample_indices(len(ys), max(1, k)))
    base = None
    if sample:
        offline = args.baseline_offline_sample
        base = ElementwiseBaseline(qp, pk, sk, offline_sample=256 if offline is None and V > 4 else offline)
        row["baseline_contrib_step_s"] = base.begin_step(c_mu)
    # Three passes over the solve's points, each a fresh control step (new
    # contributions, so the robots' first decryption of a pass is a full
    # one); the baseline runs during the middle pass, each of its points
    # right before the engines' same point.
    passes: dict[str, list] = {name: [] for name in engines}
    base_t = []
    for p in range(3):
        runs: dict[str, list] = {name: [] for name in engines}
        for e in engines.values():
            e.begin_step(states)
        for i, y in enumerate(ys):
            if p == 1 and i in sample:
                base_t.append(base.iteration(y).iter_s)
            for name, e in engines.items():
                runs[name] += _engine_pass(e, [y])
        for name in engines:
            passes[name].append(runs[name])
    per_point = {name: np.median(np.array(v), axis=0) for name, v in passes.items()}  # (points, 2)
    all_c, all_d = per_point["configured"].T
    row.update({"engine_iter_all_s": float(np.mean(all_c + all_d)),
                "engine_coord_iter_s": float(np.mean(all_c)), "engine_decrypt_iter_s": float(np.mean(all_d)),
                "engine_decrypt_first_s": float(all_d[0]),
                "engine_decrypt_tracked_s": float(np.median(all_d[1:])) if len(all_d) > 1 else None})
    idx = sorted(sample)
    dense_pts = _dense_points(ys, 2)
    dense_eng = float(np.median([c + d for c, d in _engine_pass(eng, dense_pts * 3)]))
    row["engine_dense_iter_s"] = dense_eng
    if base is None:
        row["engine_iter_s"] = row["engine_iter_all_s"]
    else:
        bd = base.iteration(dense_pts[0]).iter_s
        paired = {name: float(np.mean(per_point[name][idx].sum(axis=1))) for name in engines}
        row.update({"engine_iter_s": paired["configured"],
                    "baseline_iter_s": float(np.mean(base_t)), "baseline_points": len(base_t),
                    "baseline_dense_iter_s": bd, "baseline_offline_s": base.offline_s,
                    "baseline_offline_extrapolated": base.offline_extrapolated})
        row["speedup"] = row["baseline_iter_s"] / row["engine_iter_s"]
        if "single" in engines:
            row["engine_single_process_iter_s"] = paired["single"]
            row["speedup_single_process"] = row["baseline_iter_s"] / paired["single"]
        row["speedup_dense"] = bd / dense_eng
    row["layout"] = _layout_facts(eng)
    return row


def _trajectory(V: int, robot_scale: bool, steps: int):
    """The reference scenario's first ``steps`` control steps: QP and, per step, (states, mu0, points).

    The plaintext FISTA closed loop, recording every step's robot states,
    warm start ``mu0`` and the public points ``y`` of its iterations in
    order, so a replay through the engine sees the real warm starts from one
    step to the next.
    """
    from pmpc.control.qp import PlatoonParams, build_qp

    scale = 1 / 20 if robot_scale else 1.0
    qp = build_qp(PlatoonParams(V) if not robot_scale else PlatoonParams(V).scaled(scale))
    return qp, recorded_steps(qp, steps, scale)


def recorded_steps(qp, steps: int, length_scale: float) -> list:
    """Per step of ``qp``'s plaintext FISTA closed loop: (states, mu0, the points ``y`` in order)."""
    import numpy as np
    from pmpc.control.closed_loop import run_closed_loop
    from pmpc.control.dual import FISTA

    out: list = []
    momentum = FISTA.new_momentum()

    def step(qp_, states, mu0, max_iter):
        c_mu = qp.c_mu(states)
        ys: list = []

        def affine(y):
            ys.append(y.copy())
            return y + qp.eta * (qp.H_mu @ y + c_mu)

        sol = FISTA.solve(qp.H_mu, c_mu, qp.eta, qp.params.delta, qp.groups, mu0, max_iter,
                          affine=affine, momentum=momentum, mu_max=qp.params.mu_max)
        out.append(([np.array(s) for s in states], np.array(mu0, dtype=float), ys))
        return sol

    run_closed_loop(qp, step, steps=steps, length_scale=length_scale)
    return out


def _quantiles(xs) -> dict:
    import numpy as np

    a = np.asarray(xs, dtype=float)
    return {"median": float(np.median(a)), "p99": float(np.quantile(a, 0.99)), "count": int(a.size)}


def _robot_rounds(eng, trajectory) -> dict:
    """Every robot's CPU time per round (validate, decrypt, decode), replaying ``trajectory``.

    Returns median and p99 over all robot-rounds, first rounds of a step and
    later rounds apart (the robots run one after another in this thread, so
    each figure is one robot's own work: ``time.thread_time``).
    """
    start, prep = len(eng.stats.robot_cpu_s), len(eng.stats.robot_prepare_cpu_s)
    for states, mu0, ys in trajectory:
        eng.begin_step(states, mu0)  # the robots prepare for mu0, as after a StepResult
        for y in ys:
            eng.affine(y)
    first, later = [], []
    for is_first, per_robot in eng.stats.robot_cpu_s[start:]:
        (first if is_first else later).extend(per_robot)
    prepare = eng.stats.robot_prepare_cpu_s[prep:]
    return {"first": _quantiles(first), "later": _quantiles(later) if later else None,
            "prepare": _quantiles(prepare) if prepare else None}


def bench_decrypt(args, keys) -> dict:
    """Robot-side decryption: a robot's CPU time per round (first of a step, later), against
    one half decryption, CRT and phe measured in the same run.

    ``round_first_*`` / ``round_later_*``: median and p99 of every robot's
    CPU time per round over the reference scenario's first ``--steps``
    control steps replayed through the engine (all rounds, the real warm
    starts), :mod:`pmpc.crypto.tracked` for every result a robot can track.
    ``round_prepare_*``: a robot's CPU time between steps carrying its
    trackers to the next step's start (off the critical path).
    ``half_s``: one half decryption (what a round costs without tracking;
    ``half_cpu_s`` its CPU time, which ``later_vs_half_median`` compares with).
    ``tracked_s``: the mean tracked result over the hardest step's
    iterations in order (kept for comparison with earlier runs).
    """
    import numpy as np
    from pmpc_app.engine import Engine

    V = _parse_vehicles(args.vehicles)[0]
    qp, states, _, ys = _problem(V, args.robot_scale, 40)
    eng = Engine(qp, keys[:V], coord_workers=1, pool_size=4)
    try:
        eng.begin_step(states)
        robot = eng.robots[-1]
        key, sk = eng.keys[robot.index], keys[robot.index][1]
        b = robot.own_blocks[0]
        results = [(eng.coordinator.apply(y)[b], eng.layout.quantize_y(y)) for y in ys]
        c = results[-1][0]
        cases: dict[str, Callable[[], object]] = {
            "half_s": lambda: key.decrypt_half(c),
            "crt_parallel_s": lambda: key.decrypt_crt(c, parallel=True),
            "crt_serial_s": lambda: key.decrypt_crt(c, parallel=False),
            "phe_raw_decrypt_s": lambda: sk.raw_decrypt(int(c)),
        }
        row: dict = {"layout_mode": eng.layout.mode}
        for name, fn in cases.items():
            fn()
            t0, cpu0 = time.perf_counter(), time.thread_time()
            for _ in range(args.reps):
                fn()
            row[name] = (time.perf_counter() - t0) / args.reps
            if name == "half_s":  # the reference of the per-round CPU figures below
                row["half_cpu_s"] = (time.thread_time() - cpu0) / args.reps
        tracker = robot.trackers.get(b)
        if tracker is not None:
            runs = []
            for _ in range(max(1, args.reps // 10)):
                tracker.reset()
                tracker.decrypt(*results[0])
                t0 = time.perf_counter()
                for ct, k in results[1:]:
                    tracker.decrypt(ct, k)
                runs.append((time.perf_counter() - t0) / max(1, len(results) - 1))
            row["tracked_s"] = float(np.median(runs))
            row["tracked_vs_half"] = row["half_s"] / row["tracked_s"]
        _, trajectory = _trajectory(V, args.robot_scale, args.steps)
        rounds = _robot_rounds(eng, trajectory)
        row["round_steps"] = len(trajectory)
        for which in ("first", "later", "prepare"):
            q = rounds[which]
            if q is None:
                continue
            row[f"round_{which}_median_s"], row[f"round_{which}_p99_s"] = q["median"], q["p99"]
            row[f"round_{which}_count"] = q["count"]
        if rounds["later"] is not None:
            row["first_vs_later_median"] = row["round_first_median_s"] / row["round_later_median_s"]
            row["later_vs_half_median"] = row["round_later_median_s"] / row["half_cpu_s"]
        _print_row(V, row)
        return {str(V): row}
    finally:
        eng.close()


def bench_fusion(args, keys) -> dict:  # noqa: ARG001 (no keys needed)
    """Onboard fusion against simulator truth (issue targets: ratios in one run)."""
    from pmpc_app.bench.fusion import format_table, run_fusion_suite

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
    from pmpc_app.bench.network import format_report, run_network_bench

    V = _parse_vehicles(args.vehicles)[0] if args.vehicles != "2,4,10" else 4
    row = run_network_bench(vehicles=V, steps=args.steps, key_bits=args.key_bits)
    print(format_report(row))
    return row


def bench_realtime(args, keys) -> dict:  # noqa: ARG001 (each case provisions its own fleet)
    """The whole demo in real time, scored against the targets (docs/performance.md, "Real time")."""
    from pmpc_app.bench.realtime import run_realtime_bench

    from dataclasses import replace

    from pmpc_app.bench.realtime import DEFAULT_CASES

    cases = [c for c in DEFAULT_CASES if not args.case or any(c.name.startswith(n) for n in args.case)]
    if not cases:
        raise UserError(f"--case {', '.join(args.case)}: no such case (cases: "
                        f"{'; '.join(c.name for c in DEFAULT_CASES)})")
    if args.robot_cpu:
        cases = [c if "doubled" in c.name else replace(c, robot_cpu=args.robot_cpu) for c in cases]
    if args.no_reservoir:
        cases = [replace(c, reservoir=False) for c in cases]
    return run_realtime_bench(cases, key_bits=args.key_bits, duration_s=args.seconds)


def bench_capacity(args, keys) -> dict:  # noqa: ARG001 (it provisions its own fleets)
    """Fleets per coordinator process and per host (:mod:`pmpc_app.bench.capacity`)."""
    from pmpc_app.bench.capacity import format_report, run_capacity_bench

    vs = [4, 10] if args.vehicles == "2,4,10" else _parse_vehicles(args.vehicles)
    cores = os.cpu_count() or 1
    workers = sorted({1, args.workers or cores})
    row = run_capacity_bench(vs, args.key_bits, record_steps=40 if args.steps == 300 else args.steps,
                             duration_s=args.seconds or 8.0, workers=workers)
    print(format_report(row))
    return row


#: Named benches; each takes (args, keys) and returns a JSON-able dict.
def bench_keys(args, keys) -> dict:  # noqa: ARG001 (it makes its own keys: timing them is part of it)
    """One key per robot vs one for the fleet, same run (:mod:`pmpc_app.bench.keys`)."""
    from pmpc_app.bench.keys import format_report, run_keys_bench

    V = _parse_vehicles(args.vehicles)[0]
    try:
        row = run_keys_bench(V, args.key_bits, iters=args.iters)
    except ValueError as exc:
        raise UserError(f"--keys: {exc}") from None
    print(format_report(V, row))
    return {str(V): row}


BENCHES: dict[str, Callable] = {"packed": bench_packed, "decrypt": bench_decrypt, "fusion": bench_fusion,
                                "sim": bench_sim, "network": bench_network, "realtime": bench_realtime,
                                "keys": bench_keys, "capacity": bench_capacity}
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


def _argv_of(args: argparse.Namespace) -> list[str]:
    """The options this run was given (``sys.argv`` after the sub-command), for the JSON's record."""
    argv = sys.argv[1:]
    return argv[argv.index("bench") + 1:] if "bench" in argv else argv


def run(args: argparse.Namespace) -> int:
    from pmpc.provision import generate_keys

    if args.key_bits < 256 or args.key_bits % 2:
        raise UserError(f"--key-bits must be an even number >= 256, got {args.key_bits}")
    if args.workers is not None and not 1 <= args.workers <= 64:
        raise UserError(f"--workers must be 1..64, got {args.workers}")
    if args.iters < 1 or args.reps < 1 or args.steps < 1:
        raise UserError("--iters, --reps and --steps must be >= 1")
    _parse_vehicles(args.vehicles)
    if getattr(args, "robot_cpu", None):
        from hw_config.cpu import parse_cpu_spec

        parse_cpu_spec(args.robot_cpu)
    env = _environment()
    for k in ("cpu", "cores", "gmpy2", "load_avg_1m"):
        print(f"{k}: {env[k]}")
    name = next((n for n in ("decrypt", "fusion", "sim", "network", "realtime", "keys", "capacity")
                 if getattr(args, n)),
                "packed")
    keys, keygen = None, 0.0
    if name in NEEDS_KEYS:
        t0 = time.perf_counter()
        # One key per robot: enough for the largest platoon the bench runs.
        vs = _parse_vehicles(args.vehicles)
        keys = generate_keys(max(vs) if name == "packed" else vs[0], args.key_bits)
        keygen = time.perf_counter() - t0
        print(f"key_bits: {args.key_bits}\nkeygen_s: {keygen:.4g} ({len(keys)} key pairs)")
    results = BENCHES[name](args, keys)
    after = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    # The command and the load after the run travel with the figures: tables made from the JSON
    # (scripts/docs_tables.py) print both beside them.
    doc = {"bench": name, "key_bits": args.key_bits, "keygen_s": keygen, **env, "load_avg_1m_after": after,
           "command": "pmpc bench " + " ".join(_argv_of(args)), "results": results}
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
