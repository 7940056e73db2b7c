"""``pmpc sim``: run the plant simulator, one emulated CORE2 per robot on a pty."""

from __future__ import annotations

import argparse
import signal
import sys
from typing import Any

NAME = "sim"
HELP = "simulate a ROSbot platoon; each robot's CORE2 board is a pty speaking rosserial"
DESCRIPTION = """\
Simulate a platoon of ROSbots in pymunk. Each robot gets a pty that behaves
like its CORE2 board running the stock firmware (rosserial at the robot's
baud rate): point the onboard stack at the printed path (or at DIR/<robot>
with --links DIR).

Lockstep (default): simulated time advances one control period (0.1 s) once
every connected host has sent a cmd_vel; the `pose` message stamped at the
period's end is the last of the period. --realtime paces time to the wall clock
from the moment the control stacks drive (every host connected and sent a
first cmd_vel). Like the real board, an emulated board publishes as soon as its
host's rosserial handshake is done. While time has not started, a line a second
says which boards are still waiting and for what.

--start all (default) waits for every robot's host; --start any starts with the
first one, so one robot's stack can be tried against the simulator alone (the
others roll on uncommanded from their start speeds until their firmware's
cmd_vel watchdog stops them; the June 2019 firmware has none).

Examples:
  pmpc sim --fleet platoon4-robot --scenario join --links /tmp/pmpc-ptys
  pmpc sim --fleet platoon2-robot --scenario brake --script-leader --trace run.jsonl
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fleet", required=True, help="fleet YAML file or bundled name (e.g. platoon4-robot)")
    parser.add_argument("--scenario", required=True, help="scenario YAML file or bundled name (e.g. join)")
    parser.add_argument("--realtime", action="store_true", help="pace simulated time to the wall clock")
    parser.add_argument("--links", metavar="DIR", help="create stable symlinks DIR/<robot> to the ptys")
    parser.add_argument("--trace", metavar="PATH", help="write the trace (JSON lines) to PATH")
    parser.add_argument("--duration", type=float, metavar="S", help="override the scenario's duration (s)")
    parser.add_argument("--script-leader", action="store_true",
                        help="the simulator drives the leader from the scenario's profile")
    parser.add_argument("--joint-states-on", action="store_true",
                        help="publish joint_states without waiting for the config call EJSM 1")
    parser.add_argument("--period", type=float, default=0.1, metavar="S",
                        help="lockstep control period (s, multiple of 0.05; default 0.1)")
    parser.add_argument("--stall-timeout", type=float, default=5.0, metavar="S",
                        help="lockstep: run a period anyway after S wall seconds held (0 = never; default 5)")
    parser.add_argument("--start", choices=("all", "any"), default="all",
                        help="start time once every robot's host (all, default) or the first one (any) is up")
    parser.add_argument("--strict-baud", action="store_true",
                        help="like a real UART: ignore a host whose port is set to another baud than the robot file's")
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument("--faults", metavar="FILE",
                        help="inject sensor/serial faults from a JSON/YAML schedule (see plant_sim.faults)")


def _resolve(value: str, folder: str) -> Any:
    from hw_config import resolve

    return resolve(value, folder)  # a missing one: the same message as every other command's


def _options(args: argparse.Namespace) -> Any:
    from pmpc.errors import UserError
    from plant_sim.runner import SimOptions

    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration must be positive, got {args.duration:g}")
    period_ms = round(args.period * 1000)
    if not args.period > 0 or abs(period_ms - args.period * 1000) > 1e-6:
        raise UserError(f"--period must be a positive whole number of ms, got {args.period:g}")
    if args.stall_timeout < 0:
        raise UserError(f"--stall-timeout must be >= 0, got {args.stall_timeout:g}")
    faults, faults_seed = _faults(args)
    return SimOptions(faults=faults, faults_seed=faults_seed, realtime=args.realtime, period_ms=period_ms, duration_s=args.duration,
                      links_dir=args.links, trace_path=args.trace, script_leader=args.script_leader,
                      joint_states_on=args.joint_states_on,
                      stall_timeout_s=args.stall_timeout or None, seed=args.seed,
                      start_when=getattr(args, "start", "all"), strict_baud=getattr(args, "strict_baud", False))


def _faults(args: argparse.Namespace) -> tuple[list, int]:
    """The fault schedule of ``--faults`` (robot names are checked once the fleet is known)."""
    if not getattr(args, "faults", None):
        return [], 0
    from pmpc.errors import UserError
    from plant_sim.faults import FaultError, load_schedule

    try:
        return load_schedule(args.faults, getattr(args, "robot_names", None))
    except FaultError as exc:
        raise UserError(f"--faults {exc}") from None


def _waiting_text(waits: dict[str, str], start: str) -> str:
    what = "; ".join(f"{robot}: {why}" for robot, why in waits.items())
    return f"waiting for {'any of ' if start == 'any' and len(waits) > 1 else ''}{what}"


def _waiting_reporter(sim: Any, start: str, every_s: float = 1.0) -> Any:
    """A ``should_stop`` hook for ``Simulator.run`` that, until time starts, prints once a second
    which boards are still waiting (a silent "0 s simulated" told the user nothing)."""
    import time

    last = [time.monotonic()]

    def hook() -> bool:
        now = time.monotonic()
        if now - last[0] >= every_s and not sim.started:
            last[0] = now
            waits = sim.waiting_for()
            if waits:
                print(_waiting_text(waits, start), flush=True)
        return False

    return hook


def run(args: argparse.Namespace) -> int:
    from hw_config import load_fleet, load_scenario
    from pmpc.errors import UserError
    from plant_sim.runner import from_configs

    fleet = load_fleet(_resolve(args.fleet, "fleets"))
    scenario = load_scenario(_resolve(args.scenario, "scenarios"))
    args.robot_names = list(fleet.robots)
    try:
        sim = from_configs(fleet, scenario, _options(args))
    except ValueError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        raise UserError(f"cannot create ptys or links: {exc}") from None
    previous = {s: signal.signal(s, lambda *_: sim.stop()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for name, (path, link) in sim.paths.items():
            print(f"{name} {path}" + (f" {link}" if link else ""), flush=True)
        print(f"running {scenario.name} with {fleet.name} for {sim.duration_ms / 1000:g} s "
              f"({'real time' if args.realtime else 'lockstep'}, CORE2 firmware {_firmware_text(fleet.robot)})",
              flush=True)
        sim.run(should_stop=_waiting_reporter(sim, args.start))
        t = sim.world.time_s
        ratio = f", {t / sim.wall_s:.1f}x real time" if sim.wall_s and t else ""
        never = "" if sim.started else f" (time never started: {_waiting_text(sim.waiting_for(), args.start)})"
        print(f"done: {t:g} s simulated in {sim.wall_s:.2f} s{ratio}, "
              f"{len(sim.world.collisions)} collisions, {sim.clock.stalls} stalls{never}", flush=True)
    finally:
        sim.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0


if __name__ == "__main__":  # pragma: no cover
    from pmpc_app.cli import main

    sys.exit(main(["sim", *sys.argv[1:]]))


def _firmware_text(robot) -> str:
    """Which firmware the emulated boards run, for the start line."""
    from pmpc.wire.microros_firmware import MICRO_ROS

    if robot.firmware == MICRO_ROS:
        return "micro-ROS 0.x (husarion/rosbot_ros2_firmware 2f0351a, Micro XRCE-DDS)"
    from plant_sim.board import profile_of

    fw = profile_of(robot)
    return f"{fw.version} of {fw.commit}"
