"""``pmpc demo``: the whole encrypted platoon, hardware-in-the-loop, with a report."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from pmpc.errors import UserError

NAME = "demo"
HELP = "run a whole encrypted platoon hardware-in-the-loop and draw a report"
DESCRIPTION = """\
Provisions a fleet with real keys, starts the plant simulator (one emulated
CORE2 board per robot behind a pty), the coordinator as its own TLS service and
one `pmpc onboard` process per robot, exactly as they run on real robots, runs
the scenario, stops everything and writes a report:

  OUT/report.png     speeds, gaps against d_safe, mode per robot, rounds and latency
  OUT/metrics.json   collisions, min gap, AUTOTRAC time gaps, distance, misses, ...
  OUT/*.jsonl        the simulator's and every robot's traces (pmpc report OUT redraws)

Scenarios (robot scale): join (followers catch up and form the platoon), brake
(the leader stops hard at t = 10 s), sinusoid (leader speed varies), tram (the
AUTOTRAC highway run, 3 minutes). --controller baseline runs the AUTOTRAC
decentralised controller instead of the encrypted MPC; --compare runs both on
the same scenario and seed, side by side.

Examples:
  pmpc demo
  pmpc demo --scenario brake --compare
  pmpc demo --realtime --robot-cpu tinker-board:half_ms=28 --max-iter-per-step 4
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from pmpc_app.demo.run import ROBOT_FILES, SCENARIOS
    from pmpc.dualstep import DEFAULT_SOLVER, SOLVER_NAMES

    parser.add_argument("--vehicles", "-V", type=int, default=4, help="robots in the platoon (default 4)")
    parser.add_argument("--scenario", default="join", help=f"one of {', '.join(SCENARIOS)} (default join)")
    parser.add_argument("--controller", choices=("pmpc", "baseline"), default="pmpc",
                        help="pmpc (encrypted MPC, default) or baseline (AUTOTRAC decentralised)")
    parser.add_argument("--compare", action="store_true", help="run pmpc and baseline, report side by side")
    parser.add_argument("--realtime", action="store_true", help="pace the simulator to the wall clock")
    parser.add_argument("--key-bits", type=int, default=2048, help="Paillier key size (default 2048)")
    parser.add_argument("--out", help="report folder (default ./pmpc-demo-<scenario>)")
    parser.add_argument("--keep", action="store_true", help="keep the provisioned fleet (keys!) instead of removing it")
    parser.add_argument("--port", type=int, help="coordinator port on 127.0.0.1 (default: a free one)")
    parser.add_argument("--max-iter-per-step", type=int, default=8,
                        help="iteration budget per step (real-time iteration; default 8, 0 = until converged)")
    parser.add_argument("--solver", choices=SOLVER_NAMES, default=DEFAULT_SOLVER,
                        help=f"dual solver the fleet is provisioned with (default {DEFAULT_SOLVER}, as pmpc provision)")
    parser.add_argument("--step-budget-ms", type=float, help="step deadline (default 80 in real time)")
    parser.add_argument("--robot-cpu", metavar="PROFILE",
                        help="real time: the robots' computer, emulated (tinker-board, tinker-board:half_ms=28, "
                             "host); default: the robot file's (a Tinker Board); lockstep runs at host speed")
    parser.add_argument("--no-reservoir", action="store_true",
                        help="real time: do not fill the robots' obfuscator reservoirs before they start (by "
                             "default they are, as while parked); every obfuscator is then computed online")
    parser.add_argument("--robot-cpu-factor", type=float, default=1.0,
                        help="expert: stretch every robot's cryptographic work by F relative to this host")
    parser.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    parser.add_argument("--seed", type=int, help="simulator seed (default: the scenario's)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--coordinators", type=int, choices=(1, 2), default=1,
                        help="2: a primary and a standby coordinator shard behind an HAProxy SNI router "
                             "(needs haproxy)")
    parser.add_argument("--kill-coordinator-at", type=float, metavar="S",
                        help="with --coordinators 2: SIGKILL the primary shard at S simulated seconds "
                             "and report the failover")
    parser.add_argument("--firmware", choices=tuple(ROBOT_FILES), default="0.13",
                        help="the emulated CORE2 firmware: ROS 1 rosserial 0.13.1 (default) or 0.16.2, "
                             "or the ROS 2 micro-ROS firmware (Micro XRCE-DDS)")


#: Limits of the values the demo hands on to its child processes (the
#: coordinator's and the simulator's own checks, found here before anything starts).
MAX_ITER_LIMIT = 65535
STEP_BUDGET_MS_LIMIT = 3_600_000
DURATION_LIMIT_S = 86400.0
#: The fleets' control period: a run shorter than one has no step to run.
PERIOD_S = 0.1
SEED_LIMIT = 2**63 - 1


def _check_values(args) -> None:
    """Every option's value on its own: nothing is created, started or bound."""
    from pmpc_app.demo.run import SCENARIOS

    if args.scenario not in SCENARIOS:
        raise UserError(f"unknown scenario {args.scenario!r} (choose from {', '.join(SCENARIOS)})")
    if args.vehicles < 2:
        raise UserError(f"--vehicles must be at least 2, got {args.vehicles}")
    if args.vehicles > 20:
        raise UserError(f"--vehicles at most 20 on one machine, got {args.vehicles}")
    if not 1024 <= args.key_bits <= 8192:
        raise UserError(f"--key-bits must be 1024..8192, got {args.key_bits}")
    if not (math.isfinite(args.robot_cpu_factor) and args.robot_cpu_factor >= 1.0):
        raise UserError(f"--robot-cpu-factor must be >= 1, got {args.robot_cpu_factor:g}")
    if args.robot_cpu is not None:
        from hw_config.cpu import parse_cpu_spec

        parse_cpu_spec(args.robot_cpu)
    if not 0 <= args.max_iter_per_step <= MAX_ITER_LIMIT:
        raise UserError(f"--max-iter-per-step must be 0..{MAX_ITER_LIMIT} (0 = until converged), "
                        f"got {args.max_iter_per_step}")
    if args.duration is not None and not PERIOD_S <= args.duration <= DURATION_LIMIT_S:
        raise UserError(f"--duration must be {PERIOD_S:g}..{DURATION_LIMIT_S:g} s (at least one control "
                        f"period), got {args.duration:g}")
    if args.step_budget_ms is not None and not 1 <= args.step_budget_ms <= STEP_BUDGET_MS_LIMIT:
        raise UserError(f"--step-budget-ms must be 1..{STEP_BUDGET_MS_LIMIT}, got {args.step_budget_ms:g}")
    if args.seed is not None and not 0 <= args.seed <= SEED_LIMIT:
        raise UserError(f"--seed must be 0..2**63-1, got {args.seed}")
    if args.port is not None and not 1 <= args.port <= 65535:
        raise UserError(f"--port must be 1..65535, got {args.port}")
    _check_tier(args)


def _check_tier(args) -> None:
    if args.kill_coordinator_at is not None:
        if args.coordinators != 2:
            raise UserError("--kill-coordinator-at needs --coordinators 2 (a standby to fail over to)")
        if not (math.isfinite(args.kill_coordinator_at) and args.kill_coordinator_at > 0):
            raise UserError(f"--kill-coordinator-at must be > 0 s, got {args.kill_coordinator_at:g}")
    if args.coordinators == 2:
        if args.compare or args.controller != "pmpc":
            raise UserError("--coordinators 2 runs the encrypted controller only (no --compare, no baseline)")
        from pmpc_app.router import haproxy_argv

        haproxy_argv("-")  # UserError in one line when haproxy is not installed


def _make_out(out: Path) -> Path:
    """Create the report folder, or remove again what this call created if it is not writable."""
    created = [p for p in (out, *out.parents) if not p.exists()]
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".pmpc-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        for p in created:  # deepest first
            try:
                p.rmdir()
            except OSError:
                pass
        raise UserError(f"--out {out}: cannot write there ({exc.strerror})") from None
    return out


def _check(args) -> Path:
    """All options, before anything is provisioned: the report folder is created last."""
    from pmpc_app.demo.run import check_port

    _check_values(args)
    if args.port is not None:
        check_port(args.port)
    return _make_out(Path(args.out or f"pmpc-demo-{args.scenario}"))


def _terminate_cleanly(signum, frame):  # noqa: ARG001
    """SIGTERM/SIGHUP unwind like Ctrl-C, so every child process is stopped and keys removed."""
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    import signal

    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _terminate_cleanly)
    out = _check(args)
    from pmpc_app.demo.report import draw_report, load_run, summary_text
    from pmpc_app.demo.run import DemoOptions, clear_previous_run, run_demo

    # An earlier run's files at the top (a single run, or a compare's report) would be taken for this one's.
    clear_previous_run(out)
    controllers = ["pmpc", "baseline"] if args.compare else [args.controller]
    runs = []
    for ctl in controllers:
        folder = out / ctl if args.compare else out
        opts = DemoOptions(vehicles=args.vehicles, scenario=args.scenario, controller=ctl, realtime=args.realtime,
                           key_bits=args.key_bits, out=folder, keep=args.keep, port=args.port,
                           max_iter_per_step=args.max_iter_per_step or None, solver=args.solver,
                           step_budget_ms=args.step_budget_ms,
                           robot_cpu_factor=args.robot_cpu_factor, robot_cpu=args.robot_cpu,
                           reservoir=not args.no_reservoir,
                           duration_s=args.duration, seed=args.seed,
                           progress=not args.quiet, coordinators=args.coordinators,
                           kill_coordinator_at_s=args.kill_coordinator_at, firmware=args.firmware)
        metrics = run_demo(opts)
        print(summary_text(metrics))
        runs.append(load_run(folder))
    draw_report(runs, out / "report.png")
    if args.compare:
        (out / "metrics.json").write_text(json.dumps({r.metrics["controller"]: r.metrics for r in runs}, indent=2))
    print(f"report: {out / 'report.png'}  metrics: {out / 'metrics.json'}")
    return 0
