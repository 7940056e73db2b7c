"""The simulator: world + one emulated board per robot + ptys + clock + trace.

Single-threaded: one loop serves every pty (``LinkLoop``), asks the clock
what may run, runs firmware ticks (PID 10 ms, physics 1 ms steps, boards
publish what is due) and writes the trace. See :mod:`plant_sim.clock` for
the lockstep rule.

Scenarios give the start state (gaps, speeds: the robots start rolling at
those speeds) and the duration. The leader is normally driven by its own
onboard stack; ``script_leader=True`` makes the simulator command robot 0
from ``ScenarioConfig.leader.setpoint(t)`` at every control-period boundary
(so one follower stack can be tested against a scripted leader).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable, Sequence

from plant_sim.board import Board
from plant_sim.microros_board import MicroRosBoard
from plant_sim.clock import LockstepClock, RealtimeClock
from plant_sim.firmware import Firmware
from plant_sim.pty_link import LinkLoop, PtyLink
from plant_sim.trace import TraceWriter
from plant_sim.world import World
from pmpc.wire.microros_firmware import MICRO_ROS

__all__ = ["SimOptions", "Simulator"]


@dataclass
class SimOptions:
    """How to run; the defaults are the CI setting (lockstep, no ptys' links)."""

    realtime: bool = False
    period_ms: int = 100
    duration_s: float | None = None
    links_dir: str | Path | None = None
    trace_path: str | Path | None = None
    trace_every_ms: int = 10
    script_leader: bool = False
    joint_states_on: bool = False
    stall_timeout_s: float | None = 5.0
    start_when: str = "all"
    seed: int | None = None
    rays: int = 3
    sag_ohm: float = 0.0
    walls_x: Sequence[float] = field(default_factory=tuple)
    use_ptys: bool = True
    faults: Sequence[Any] = field(default_factory=tuple)   # plant_sim.faults.Fault schedule
    faults_seed: int = 0
    strict_baud: bool = False   # a host at another baud than the robot file's is not heard (like a UART)


class Simulator:
    """Builds everything from a fleet and a scenario; ``run()`` until done or stopped."""

    def __init__(self, robot_cfg: Any, names: Sequence[str], gaps_m: Sequence[float],
                 speeds_mps: Sequence[float], duration_s: float, leader: Any = None,
                 seed: int = 0, options: SimOptions | None = None, meta: dict[str, Any] | None = None):
        self.opt = options or SimOptions()
        opt = self.opt
        self.names = list(names)
        self.leader = leader
        self.duration_ms = int(round(1000 * (opt.duration_s if opt.duration_s is not None else duration_s)))
        seed = opt.seed if opt.seed is not None else seed
        self.world = World(robot_cfg, self.names, gaps_m, speeds_mps, seed=seed, rays=opt.rays,
                           sag_ohm=opt.sag_ohm)
        for x in opt.walls_x:
            self.world.add_wall(x)
        self.tick_ms = self.world.pid_period_ms
        self.firmwares = [Firmware(r, self.world, opt.joint_states_on) for r in self.world.robots]
        self._check_period()
        self.links: list[PtyLink] = []
        self.boards: list[Any] = []   # Board | MicroRosBoard
        self._build_boards()
        scripted = {self.names[0]} if opt.script_leader else set()
        self.clock = LockstepClock(self.names, [n for n in self.names if n not in scripted],
                                   opt.period_ms, opt.stall_timeout_s, opt.start_when)
        self.rt = RealtimeClock(self.tick_ms)
        self.loop = LinkLoop(self.links) if self.links else None
        self._trace_file: IO[str] | None = None
        self.trace: TraceWriter | None = None
        self._n_collisions = 0
        self._stop = False
        self.wall_start: float | None = None
        self.wall_s = 0.0
        self._open_trace(meta or {}, seed)
        self.faults = self._fault_injector() if opt.faults else None

    # -- construction --------------------------------------------------------
    def _check_period(self) -> None:
        p = self.opt.period_ms
        pose_ms = self.firmwares[0].periods["pose"]
        if p <= 0 or p % self.tick_ms or p % pose_ms:
            raise ValueError(f"control period {p} ms must be a multiple of the firmware tick "
                             f"({self.tick_ms} ms) and of the pose period ({pose_ms} ms)")

    def _build_boards(self) -> None:
        opt = self.opt
        baud = float(self.world.robots[0].cfg.serial_baud)
        for i, (name, fw) in enumerate(zip(self.names, self.firmwares)):
            if opt.use_ptys:
                link_path = Path(opt.links_dir) / name if opt.links_dir is not None else None
                link = PtyLink(name, link_path, bytes_per_s=baud / 10.0 if opt.realtime else None,
                               baud=int(baud) if opt.strict_baud else None)
                send: Callable[[bytes], None] = link.send
                self.links.append(link)
            else:
                send = lambda data: None  # noqa: E731  (physics-only runs)
            cls = MicroRosBoard if fw.cfg.firmware == MICRO_ROS else Board
            board = cls(name, fw, send, accept_commands=not (opt.script_leader and i == 0))
            self._wire(board, self.links[-1] if opt.use_ptys else None)
            self.boards.append(board)

    def _wire(self, board: Board, link: PtyLink | None) -> None:
        name = board.name

        def on_command(lin: float, ang: float) -> None:
            self.clock.note_command(name)
            self._record("cmd", robot=name, linear_x=lin, angular_z=ang,
                         source="host" if board.accept_commands else "ignored")

        def on_connection(up: bool) -> None:
            self.clock.set_connected(name, up and (link is None or link.is_open))

        board.on_command = on_command
        board.on_connection = on_connection
        # Lockstep: the stamp-0 state goes out once the start rule is met (see _start_publishing).
        board.may_publish_on_sync = lambda: self.opt.realtime or self.clock.started
        board.on_event = lambda what, detail: self._record("event", robot=name, what=what, detail=detail)
        if link is not None:
            link.on_data = board.receive
            link.on_close = board.host_closed
            link.on_open = lambda: self._record("event", robot=name, what="port_open", detail=link.path)

    def _fault_injector(self) -> Any:
        """Sensor and serial faults from the schedule (:mod:`plant_sim.faults`), recorded in the trace."""
        from plant_sim.faults import FaultInjector

        inj = FaultInjector(self.opt.faults, self.opt.faults_seed,
                            record=lambda **kw: self._record("event", **kw))
        inj.attach(self.boards)
        by_name = {lk.name: lk for lk in self.links}

        def unplug(name: str) -> None:
            link = by_name.get(name)
            if link is not None and self.loop is not None:
                self.loop.forget(link)
                link.unplug()

        def plug(name: str) -> None:
            link = by_name.get(name)
            if link is not None:
                link.plug()
                self._record("event", robot=name, what="pty_plugged", detail=link.path)

        inj.close_link, inj.open_link = unplug, plug
        boards = {b.name: b for b in self.boards}
        inj.reset_board = lambda name: boards[name].reset() if name in boards else None
        return inj

    def _open_trace(self, meta: dict[str, Any], seed: int) -> None:
        if self.opt.trace_path is None:
            return
        try:
            self._trace_file = open(self.opt.trace_path, "w", encoding="utf-8")
        except OSError as exc:
            raise ValueError(f"cannot write trace {self.opt.trace_path}: {exc.strerror}") from None
        self.trace = TraceWriter(self._trace_file)
        self.trace.header(robots=self.names, seed=seed, clock="realtime" if self.opt.realtime else "lockstep",
                          period_s=self.opt.period_ms / 1000.0, sample_s=self.opt.trace_every_ms / 1000.0,
                          body_length_m=self.world.robots[0].length, **meta)

    def _record(self, kind: str, **fields: Any) -> None:
        if self.trace is not None:
            self.trace.write(kind, t=self.world.time_s, **fields)

    # -- running -------------------------------------------------------------
    @property
    def paths(self) -> dict[str, tuple[str, str | None]]:
        """Robot name -> (pty slave path, stable symlink or None)."""
        return {lk.name: (lk.path, str(lk.link) if lk.link else None) for lk in self.links}

    @property
    def started(self) -> bool:
        """Whether simulated time has begun (the start rule of the clock in use is met)."""
        return self.rt.started if self.opt.realtime else self.clock.started

    def waiting_for(self) -> dict[str, str]:
        """Robot -> what its board still waits for before time can start (empty once started)."""
        if self.started:
            return {}
        waits = self.clock.waiting_for(need_command=self.opt.realtime)
        by_name = {lk.name: lk for lk in self.links}
        for robot, why in waits.items():
            link = by_name.get(robot)
            if link is not None and not link.is_open:
                waits[robot] = f"nobody has {link.link or link.path} open"
        return waits

    @property
    def done(self) -> bool:
        return self.world.time_ms >= self.duration_ms

    def stop(self) -> None:
        """Ask ``run`` to return after the current tick (signal handlers call this)."""
        self._stop = True

    def run_tick(self) -> None:
        """One firmware loop: script, PID + physics, boards, trace."""
        t_next = self.world.time_ms + self.tick_ms
        if self.faults is not None:
            self.faults.tick(t_next)
        if self.opt.script_leader and self.leader is not None and self.world.time_ms % self.opt.period_ms == 0:
            v = float(self.leader.setpoint(self.world.time_s))
            self.firmwares[0].cmd_vel(self.world.time_ms, v, 0.0)
            self._record("cmd", robot=self.names[0], linear_x=v, angular_z=0.0, source="script")
        self.world.pid_tick()
        assert self.world.time_ms == t_next
        for board in self.boards:
            due = board.tick(t_next)
            if self.trace is not None and any(k.startswith("range/") for k, _ in due):
                self._record("range", robot=board.name, **board.firmware.last_ranges)
        self._trace_tick()

    def _trace_tick(self) -> None:
        w = self.world
        for c in w.collisions[self._n_collisions:]:
            if self.trace is not None:
                self.trace.write("collision", t=c.t_s, a=c.a, b=c.b, rel_speed_mps=c.rel_speed_mps)
        self._n_collisions = len(w.collisions)
        if self.trace is None or w.time_ms % self.opt.trace_every_ms:
            return
        rs = w.robots
        self._record("sample", x=[r.x for r in rs], v=[r.speed for r in rs], gap=w.gaps(),
                     wheel=[r.drive.surface_speed for r in rs],
                     target=[0.5 * (r.drive.left.target + r.drive.right.target) for r in rs])

    def run_period(self) -> None:
        """One lockstep control period (``period_ms / tick_ms`` firmware loops)."""
        for _ in range(self.opt.period_ms // self.tick_ms):
            if self.done:
                return
            self.run_tick()

    def run(self, should_stop: Callable[[], bool] | None = None) -> None:
        """Serve the ptys and advance time until the duration is reached or ``stop()``."""
        self.wall_start = time.monotonic()
        try:
            while not self._stop and not self.done:
                if should_stop is not None and should_stop():
                    break
                self.step_loop()
        finally:
            self.wall_s = time.monotonic() - self.wall_start

    def step_loop(self, max_wait: float | None = 0.05) -> None:
        """One turn of the loop: run what is due, then wait for I/O up to the clock's hint."""
        now = time.monotonic()
        if self.opt.realtime:
            if not self.rt.started and (self.clock.hosts_driving() or not self.clock.expected):
                self.rt.start(now)
            for _ in range(self.rt.due(now)):
                if self.done:
                    break
                self.run_tick()
                self.rt.tick_done()
            hint = self.rt.wait_hint(time.monotonic())
        else:
            if not self.clock.started and self.clock.may_advance_start(now):
                self._start_publishing()
                hint = 0.0
            elif self.clock.may_advance(now):
                if self.clock.is_stall():
                    self._record("event", robot=None, what="stall", detail="")
                self.run_period()
                self.clock.advanced(time.monotonic())
                hint = 0.0
            else:
                hint = self.clock.wait_hint(now)
        timeout = max_wait if hint is None else min(hint, max_wait if max_wait is not None else hint)
        if self.loop is not None:
            self.loop.run_once(timeout, time.monotonic)
        elif timeout:
            time.sleep(timeout)
        now = time.monotonic()
        for board in self.boards:
            board.poll(now)

    def _start_publishing(self) -> None:
        """The lockstep start rule is met: every connected board sends its stamp-0 state now.

        The hosts then run their first period on it and command; no period
        runs uncommanded (that was the 1-5 s start stall).
        """
        for board in self.boards:
            if board.connected:
                board.publish_now()

    def close(self) -> None:
        """Write the end record, close the trace and every pty."""
        if self.trace is not None:
            sim_s = self.world.time_s
            self._record("end", wall_s=self.wall_s, ratio=(sim_s / self.wall_s) if self.wall_s else None,
                         collisions=len(self.world.collisions), stalls=self.clock.stalls)
            self.trace.close()
        if self._trace_file is not None:
            self._trace_file.close()
            self._trace_file = None
            self.trace = None
        if self.loop is not None:
            self.loop.close()
            self.loop = None

    def __enter__(self) -> "Simulator":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def from_configs(fleet: Any, scenario: Any, options: SimOptions | None = None) -> Simulator:
    """A simulator for ``fleet`` running ``scenario`` (robot-scale fleets only)."""
    from hw_config import start_state

    if fleet.scale != "robot":
        raise ValueError(f"fleet {fleet.name} is at {fleet.scale} scale; plant_sim simulates ROSbots "
                         f"(use a robot-scale fleet, e.g. platoon4-robot)")
    gaps, speeds = start_state(fleet, scenario)
    meta = {"fleet": fleet.name, "scenario": scenario.name}
    return Simulator(fleet.robot, fleet.robots, gaps, speeds, scenario.duration_s, scenario.leader,
                     scenario.seed, options, meta)
