"""``pmpc replicate``: the thesis's closed-loop scenario, plaintext or encrypted."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pmpc.errors import UserError

NAME = "replicate"
HELP = "run the thesis's closed-loop platoon scenario and report iterations and gaps"
DESCRIPTION = """\
Runs the reference scenario of the thesis (chapter 5): V double-integrator
vehicles, leader at 13 m/s, followers at 15.725 m/s starting 13 m then 15 m
apart, platoon speed cap 14 m/s, d_safe 10 m, 300 steps of 0.1 s, warm-started
dual solver. --scale robot divides every length and speed by 20 (ROSbot scale).

Solvers: pgs (the thesis's Algorithm 1), fista (accelerated, adaptive
restart, stop test at the extrapolated point), fista-carry (fista whose
Nesterov sequence carries on across steps; fewest iterations).

--encrypted runs every dual iteration through the packed Paillier engine with
real keys (--key-bits, 2048 by default) and reports how far its accelerations
are from the plaintext run's.

Examples:
  pmpc replicate --vehicles 4
  pmpc replicate --vehicles 10 --solver fista --max-iter-per-step 6 --json -
  pmpc replicate --vehicles 4 --plot replicate.png
  pmpc replicate --vehicles 4 --encrypted --solver fista
"""


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from pmpc.control.dual import SOLVERS

    parser.add_argument("--vehicles", "-V", type=int, default=4, help="number of vehicles (>= 2, default 4)")
    parser.add_argument("--solver", choices=sorted(SOLVERS), default="pgs",
                        help="dual solver (default pgs: the thesis's Algorithm 1, whose iteration counts this "
                             "replicates; pmpc provision and pmpc demo default to fista-carry, the fewest iterations)")
    parser.add_argument("--max-iter-per-step", type=_positive_int, default=None, metavar="K",
                        help="iteration budget per step (real-time iteration); default: until converged")
    parser.add_argument("--steps", type=_positive_int, default=300, help="control steps of 0.1 s (default 300)")
    parser.add_argument("--scale", choices=("full", "robot"), default="full",
                        help="full: thesis values; robot: every length and speed / 20")
    parser.add_argument("--json", metavar="PATH|-", help="write the summary as JSON to PATH, or - for stdout")
    parser.add_argument("--plot", metavar="PNG", help="draw speeds, gaps and iterations per step into PNG")
    parser.add_argument("--encrypted", action="store_true", help="run the dual iterations over Paillier ciphertexts")
    parser.add_argument("--key-bits", type=int, default=2048, help="Paillier modulus size for --encrypted (default 2048)")


def _check_writable(path: str | None, flag: str) -> None:
    """Fail before the run, not after it, when an output cannot be written."""
    if path is None or path == "-":
        return
    target = Path(path)
    parent = target.parent if str(target.parent) else Path(".")
    if target.is_dir():
        raise UserError(f"{flag} {path}: is a directory")
    if not parent.is_dir():
        raise UserError(f"{flag} {path}: folder {parent} does not exist")
    try:
        with open(target, "a"):
            pass
    except OSError as exc:
        raise UserError(f"{flag} {path}: cannot write ({exc.strerror})") from None


def run(args: argparse.Namespace) -> int:
    if args.vehicles < 2:
        raise UserError(f"--vehicles must be at least 2 (a platoon has a leader and a follower), got {args.vehicles}")
    if args.encrypted and args.key_bits < 512:
        raise UserError(f"--key-bits must be at least 512, got {args.key_bits}")
    _check_writable(args.json, "--json")
    _check_writable(args.plot, "--plot")

    from pmpc.control.closed_loop import plaintext_step, run_closed_loop
    from pmpc.control.dual import SOLVERS
    from pmpc.control.qp import PlatoonParams, build_qp

    scale = 1.0 if args.scale == "full" else 1.0 / 20.0
    qp = build_qp(PlatoonParams(args.vehicles).scaled(scale))
    solver = SOLVERS[args.solver]
    trace = run_closed_loop(qp, plaintext_step(solver), args.steps, scale, args.max_iter_per_step)
    summary = trace.summary(qp, solver.name)
    summary["scale"] = args.scale
    summary["max_iter_per_step"] = args.max_iter_per_step
    if args.encrypted:
        summary.update(_encrypted(args, qp, solver, scale, trace))
    _emit(summary, args)
    if args.plot:
        from pmpc.control.plots import plot_replicate

        plot_replicate(trace, qp, summary, args.plot)
        print(f"plot written to {args.plot}", file=sys.stderr)
    return 0


def _encrypted(args, qp, solver, scale, plain) -> dict:
    """Run the same loop through the packed engine and compare with ``plain``.

    Every party runs on this machine, but the roles stay apart (see
    :mod:`pmpc_app.engine`): the solver only ever sees the encrypted map.
    """
    import time

    import numpy as np

    from pmpc.control.closed_loop import run_closed_loop
    from pmpc.provision import generate_keys
    from pmpc_app.engine import Engine

    V = qp.params.vehicles
    print(f"generating {V} {args.key_bits}-bit Paillier key pairs (one per robot) ...", file=sys.stderr)
    t0 = time.perf_counter()
    keypairs = generate_keys(V, args.key_bits)
    keygen_s = time.perf_counter() - t0
    engine = Engine(qp, keypairs, background=True, robot_workers=2, coord_workers=None)
    try:
        print(f"offline set-up {engine.stats.offline_s:.2f} s; running {args.steps} encrypted steps ...",
              file=sys.stderr)
        t1 = time.perf_counter()
        enc = run_closed_loop(qp, engine.step_fn(solver), args.steps, scale, args.max_iter_per_step)
        wall = time.perf_counter() - t1
        stats = engine.stats.summary()
    finally:
        engine.close()
    same_iterations = bool(np.array_equal(enc.iterations, plain.iterations))
    return {
        "encrypted": True,
        "key_bits": engine.layout.key_bits,
        "keys": "one per robot" if engine.per_robot_keys else "one for the fleet",
        "keygen_s": round(keygen_s, 3),
        "max_accel_diff_vs_plaintext": float(np.max(np.abs(enc.accels - plain.accels))),
        "iterations_equal_plaintext": same_iterations,
        "iterations_total_encrypted": int(enc.iterations.sum()),
        "offline_s": round(stats["offline_s"], 4),
        "online_contrib_s_per_step": stats["online_contrib_s_per_step"],
        "coord_s_per_iter": stats["coord_s_per_iter"],
        "decrypt_s_per_iter": stats["decrypt_s_per_iter"],
        "encrypted_wall_s": round(wall, 3),
    }


def _emit(summary: dict, args: argparse.Namespace) -> None:
    text = json.dumps(summary, indent=2)
    if args.json == "-":
        print(text)
        return
    if args.json:
        Path(args.json).write_text(text + "\n")
    unit = "m"
    print(
        f"{summary['vehicles']} vehicles, {summary['solver']}, {summary['steps']} steps ({summary['scale']} scale):\n"
        f"  iterations: {summary['iterations_total']} in total, at most {summary['iterations_max']} in a step"
        f", {summary['steps_cut']} steps cut by the budget\n"
        f"  min gap {summary['min_gap_m']:.4f} {unit} (robots {summary['min_gap_pair'][0]}-{summary['min_gap_pair'][1]},"
        f" d_safe {summary['d_safe_m']:g} {unit}, delta {summary['delta']:g})\n"
        f"  leader speed at most {summary['max_leader_speed']:.4f} m/s;"
        f" final speeds {', '.join(f'{v:.3f}' for v in summary['final_speeds'])}\n"
        f"  wall {summary['wall_s']:.2f} s"
    )
    if "max_accel_diff_vs_plaintext" in summary:
        print(f"  encrypted ({summary['key_bits']}-bit): max |a_enc - a_plain| = {summary['max_accel_diff_vs_plaintext']:.3g},"
              f" coordinator {summary['coord_s_per_iter'] * 1e3:.2f} ms/iter,"
              f" decrypt {summary['decrypt_s_per_iter'] * 1e3:.2f} ms/iter, offline {summary['offline_s']:.2f} s")
