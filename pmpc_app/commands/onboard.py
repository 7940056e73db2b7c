"""``pmpc onboard``: the long-lived service on each robot's Tinker Board."""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import time
from pathlib import Path

from pmpc.errors import UserError
from pmpc.event_loop import KINDS, resolve as resolve_event_loop

NAME = "onboard"
HELP = "run a robot's onboard stack: CORE2 link, fusion, encrypted PMPC client, supervisor"
DESCRIPTION = """\
Runs on the robot (or against a plant_sim pty): talks to the CORE2 board over
serial with the stock firmware's rosserial, fuses wheel encoders and the front
range sensors into gap and speed, takes part in the encrypted rounds with the
coordinator (its private key and model slice never leave the key store), and
drives the motors through cmd_vel. A safety supervisor brakes below the hard
minimum gap or when sensing is lost, and falls back to the AUTOTRAC
decentralised controller whenever the coordinator is late, degraded or gone.

Clocks: --clock lockstep waits for the board's period-closing message
(plant_sim's lockstep clock); --clock realtime runs on the wall clock (a real
robot, or plant_sim --realtime).

Board names: the CORE2's topics are matched as rosserial_python resolves them
(cmd_vel and /cmd_vel are the same topic), so firmware 0.13.x, the June 2019
build and the all-slashed 0.4-0.9 builds all work without configuration.

While the board does not answer, a line a second on stderr says so, what was
tried, and the mode the stack is in (it keeps trying; after 30 s the control
loop runs anyway and the supervisor brakes, as it has no sensing).

SIGTERM / SIGINT: the motors are commanded to zero speed, then it exits
(within a second, also while it is still waiting for the board).

Mistakes (exit code 2, one line): a --coordinator that is not HOST:PORT, a
serial port that does not exist.

Example (robot r2 of a provisioned fleet, against a simulator pty):
  pmpc onboard --robot hw_config/robots/rosbot2.yaml --keystore fleet/robots/r2 \\
      --coordinator 127.0.0.1:7400 --port /tmp/pmpc-sim/r2
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robot", required=True, help="robot description (hw_config robots/*.yaml)")
    parser.add_argument("--keystore", required=True, help="this robot's key store directory (from pmpc provision)")
    parser.add_argument("--coordinator", help="coordinator HOST:PORT (not needed with --controller baseline)")
    parser.add_argument("--server-name", help="TLS name of the coordinator (default: its host)")
    parser.add_argument("--port", help="serial device of the CORE2 board (default: from the robot file, /dev/ttyS1)")
    parser.add_argument("--baud", type=int, help="serial baud rate (default: from the robot file, 500000)")
    parser.add_argument("--clock", choices=("lockstep", "realtime"), default="realtime",
                        help="period source (default realtime; lockstep for plant_sim's lockstep clock)")
    parser.add_argument("--controller", choices=("pmpc", "baseline"), default="pmpc",
                        help="pmpc: encrypted MPC with fallback; baseline: AUTOTRAC controller only")
    parser.add_argument("--scenario", help="scenario file whose leader profile sets this robot's speed set-point "
                                           "(leader only; default: the provisioned set-point)")
    parser.add_argument("--passphrase-file", help="file holding the key store passphrase (or env PMPC_KEY_PASSPHRASE)")
    parser.add_argument("--step-budget-ms", type=float, default=80.0,
                        help="realtime: how long a step may wait for the coordinator (default 80)")
    parser.add_argument("--robot-cpu", metavar="PROFILE",
                        help="emulate the robot's own computer: tinker-board, tinker-board:half_ms=28 (a slower "
                             "board), host (none); calibrated against this host's half decryption, applied as "
                             "per-thread CPU quotas (cgroups, as root) or else by sleeping (default: host, no "
                             "emulation: on the robot its own computer is the real one)")
    parser.add_argument("--robot-cpu-host-ms", type=float, metavar="MS",
                        help="with --robot-cpu: this host's 2048-bit half-decryption time, measured once by the "
                             "caller (the demo and the bench calibrate before starting their robots) instead of "
                             "by this process at start")
    parser.add_argument("--robot-cpu-factor", type=float, default=1.0,
                        help="expert: stretch this robot's cryptographic work by F relative to this host, by "
                             "sleeping (overrides --robot-cpu)")
    parser.add_argument("--cpu-report", metavar="PATH",
                        help="write the CPU emulation applied and the robot's CPU budget measured from /proc "
                             "(board cores per thread) to this JSON file at exit")
    parser.add_argument("--neighbour-randomness", choices=("full", "short-exponent"), default="short-exponent",
                        help="pmpc: randomness of the shares encrypted under the robot ahead's or behind's key "
                             "(short-exponent: DJN's h^a with a k/2-bit a and fixed-base tables, ~30x cheaper than "
                             "r^n, semantic security under DCR plus DJN's short-exponent assumption, see "
                             "docs/threat-model-randomness.md; full: a uniform r^n, DCR alone, a full "
                             "exponentiation per share; default short-exponent)")
    parser.add_argument("--own-randomness", choices=("uniform", "short-exponent"), default="uniform",
                        help="pmpc: randomness of the shares under the robot's own key (uniform: r^n by CRT, DCR "
                             "alone; short-exponent: DJN's h^a by CRT, ~4x cheaper, the neighbour shares' "
                             "assumption; default uniform)")
    parser.add_argument("--reservoir", metavar="PATH",
                        help="pmpc: the sealed obfuscator reservoir filled while parked (pmpc keys reservoir): "
                             "taken whole at start and removed before use, obfuscators drawn from it first, the "
                             "unused rest sealed back at a clean exit (default STATE_DIR/reservoir.sealed, "
                             "without --state-dir KEYSTORE/reservoir.sealed, if present; none: compute every "
                             "obfuscator online)")
    parser.add_argument("--state-dir", default=os.environ.get("STATE_DIRECTORY") or None, metavar="DIR",
                        help="pmpc: where the robot keeps the newest signed key statements it has seen, so a "
                             "restart cannot be handed a re-keyed neighbour's retired key (default: systemd's "
                             "$STATE_DIRECTORY; none: the key store's statements are the floor)")
    parser.add_argument("--event-loop", choices=KINDS, default="auto",
                        help="pmpc: the client's event loop (auto: uvloop where installed, on Debian "
                             "python3-uvloop, else asyncio; uvloop: it or an error; asyncio: the standard "
                             "library's; default auto)")
    parser.add_argument("--periods", type=int, help="stop after this many control periods")
    parser.add_argument("--mission-end-s", type=float, metavar="S",
                        help="leader only: the mission ends at S seconds; its set-point (and the platoon "
                             "with it, through the speed cap) then ramps down to a stop at 0.5 m/s^2")
    parser.add_argument("--trace", help="write one JSON line per control period to this file")
    parser.add_argument("--status-interval", type=float, default=2.0,
                        help="seconds between status lines on stderr (0: none)")
    parser.add_argument("--log-level", default="WARNING", help="logging level (default WARNING)")


def _passphrase(args) -> str | None:
    import os

    if args.passphrase_file:
        try:
            return Path(args.passphrase_file).read_text().rstrip("\n")
        except OSError as exc:
            raise UserError(f"--passphrase-file {args.passphrase_file}: {exc.strerror}") from None
    return os.environ.get("PMPC_KEY_PASSPHRASE")


def status_line(robot: str, rec, board_up: bool, misses: int) -> str:
    """The periodic status line. Without the board the fusion has only its prior (a gap of
    0.500 that nobody measured), so gap and speed show as ``-`` and the board as down."""
    gap = "-" if rec.gap is None or not board_up else f"{rec.gap:.3f}"
    v = f"{rec.v:.3f}" if board_up else "-"
    board = "" if board_up else " board=not connected"
    return (f"{robot} t={rec.t:6.1f}s mode={rec.mode:8s} gap={gap} v={v} cmd={rec.v_cmd:.3f} "
            f"rounds={rec.rounds} lat={rec.latency_ms:.1f}ms link={rec.link} misses={misses}{board}")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.controller == "pmpc" and not args.coordinator:
        raise UserError("--coordinator HOST:PORT is required with --controller pmpc")
    if args.controller == "pmpc":
        resolve_event_loop(args.event_loop)  # a missing uvloop is said before anything is loaded
    if args.robot_cpu_factor < 1.0:
        raise UserError(f"--robot-cpu-factor must be >= 1, got {args.robot_cpu_factor}")
    if args.robot_cpu:
        from hw_config.cpu import parse_cpu_spec

        parse_cpu_spec(args.robot_cpu)  # a mistake is found before anything is loaded
    host_ms = args.robot_cpu_host_ms
    if host_ms is not None and not (0.01 <= host_ms <= 10_000):
        raise UserError(f"--robot-cpu-host-ms must be 0.01..10000 ms, got {host_ms:g}")
    if args.mission_end_s is not None and not 0.0 <= args.mission_end_s <= 1e7:
        raise UserError(f"--mission-end-s must be 0..1e7 seconds, got {args.mission_end_s}")
    from pmpc_app.commands._args import host_port, serial_port

    if args.coordinator is not None:
        host_port(args.coordinator)

    from hw_config import load_robot, load_scenario
    from onboard.runtime import build_runtime
    from pmpc.crypto.keystore import load_robot_store

    robot = load_robot(args.robot)
    if args.port:
        serial_port(args.port)
    else:
        serial_port(robot.serial_device, f"serial_device {robot.serial_device!r} of {args.robot}: the port")
    store = load_robot_store(args.keystore, _passphrase(args))
    scenario = load_scenario(args.scenario) if args.scenario else None
    emulation, quotas = _emulate(args, robot)
    try:
        rt = build_runtime(args, robot, store, scenario, crypto_stretch=emulation.sleep_factor,
                           latency_floor=emulation.latency_floor, python_floor=emulation.python_floor)
        return _serve(args, rt, store, emulation, quotas)
    finally:
        if quotas is not None:
            quotas.close()


def _emulate(args, robot):
    """The robot CPU emulation for this process (see :mod:`onboard.cpu_emulation`), said in one line."""
    import atexit

    from hw_config.cpu import CPU_PROFILES, parse_cpu_spec
    from onboard.cpu_emulation import start_emulation

    # On the robot itself its computer is the real one: emulation only when asked (the demo and the
    # bench ask for the robot file's cpu: entry).
    profile = parse_cpu_spec(args.robot_cpu) if args.robot_cpu else CPU_PROFILES["host"]
    emulation, quotas = start_emulation(profile, args.robot_cpu_factor, host_ms=args.robot_cpu_host_ms)
    if quotas is not None:
        atexit.register(quotas.close)
    if emulation.method != "none":
        print(emulation.line(), file=sys.stderr, flush=True)
    return emulation, quotas


def _cpu_sample(rt) -> tuple[dict, float, dict]:
    """(per-thread CPU from /proc, the client's big-number CPU, its pools' counts) now."""
    from onboard.thread_cpu import thread_times

    client = rt.client
    return (thread_times(), 0.0 if client is None else client.bignum_cpu_s,
            {} if client is None else client.pool_counts())


def _write_cpu_report(path: str, emulation, quotas, before: tuple, after: tuple, wall_s: float,
                      periods: int, event_loop: str | None = None) -> None:
    """cpu-<robot>.json: the emulation (factors, method, each thread's quota, the client's event
    loop), the budget in board cores with the factor used per thread, and the obfuscators taken and
    computed per step."""
    from onboard.thread_cpu import budget

    emu = emulation.as_dict()
    if event_loop is not None:
        emu["event_loop"] = event_loop
    if quotas is not None:
        emu["quotas"] = quotas.by_name()
    bignum = {"client": after[1] - before[1]}
    pools = {}
    for name, now in after[2].items():
        was = before[2].get(name, {})
        d = {k: now.get(k, 0) - was.get(k, 0) for k in ("taken", "from_reservoir", "computed", "misses")}
        d["per_step"] = {k: round(v / periods, 3) for k, v in d.items()} if periods else {}
        pools[name] = d
    doc = {"emulation": emu, "budget": budget(before[0], after[0], wall_s, emulation.crypto_factor,
                                              emulation.python_factor, bignum),
           "obfuscators": pools, "periods": periods}
    Path(path).write_text(json.dumps(doc, indent=1) + "\n")


def _serve(args, rt, store, emulation, quotas=None) -> int:
    from onboard.thread_cpu import name_threads

    stopped_by: list[str] = []

    def _stop(signum, frame):  # noqa: ARG001
        stopped_by.append(signal.Signals(signum).name)
        rt.request_stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    trace = open(args.trace, "w") if args.trace else None
    last_status = [0.0]

    last_board = [0.0]

    def say(text: str) -> None:
        print(f"{store.info.robot}: {text}", file=sys.stderr, flush=True)

    def on_tick(rec) -> None:
        if trace is not None:
            trace.write(json.dumps(rec.__dict__) + "\n")
            trace.flush()
        now = time.monotonic()
        board_up = rt.link.status().connected
        if not board_up and now - last_board[0] >= 1.0:
            last_board[0] = now
            say(rt.waiting_line(f"mode {rec.mode}"))
        if args.status_interval and now - last_status[0] >= args.status_interval:
            last_status[0] = now
            print(status_line(store.info.robot, rec, board_up, rt.service.supervisor.counts.get("late", 0)),
                  file=sys.stderr, flush=True)

    rt.service.on_tick = on_tick
    try:
        rt.start(say)
        name_threads()
        before, t0, k0 = _cpu_sample(rt), time.monotonic(), rt.service.periods
        rt.service.run(args.periods)
        if args.cpu_report:
            _write_cpu_report(args.cpu_report, emulation, quotas, before, _cpu_sample(rt), time.monotonic() - t0,
                              rt.service.periods - k0, None if rt.client is None else rt.client.event_loop)
    finally:
        rt.close()
        if trace is not None:
            trace.close()
    # The log's last line says why the stack stopped, so a clean end never reads like a fault.
    why = f"on {stopped_by[0]}" if stopped_by else "after its periods" if args.periods else "its loop ended"
    logging.getLogger("pmpc.onboard").info("stopped %s", why)
    return 0
