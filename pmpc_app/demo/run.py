"""One demo run: provision, start every process as on real robots, score, report.

The parts run exactly as deployed, each its own process:

- ``pmpc sim``: the pymunk world and one emulated CORE2 board per robot
  behind its own pty (the robots' ``/dev/ttyS1``);
- ``pmpc coordinator serve``: the untrusted cloud coordinator, with only
  the coordinator bundle (public key, encrypted matrices) — PMPC runs only;
- ``pmpc onboard`` per robot: gets only its own key store, its pty and the
  coordinator's address.

The fleet is provisioned fresh into a temporary folder (real keys of the
requested size) that is removed afterwards unless ``keep`` is set.
"""

from __future__ import annotations

import json
import shutil
import socket
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from pmpc_app.demo.metrics import compute_metrics, load_onboard_trace
from pmpc_app.demo.processes import ProcessSet, pmpc_command
from pmpc.dualstep import DEFAULT_SOLVER
from pmpc.errors import UserError

__all__ = ["DemoOptions", "run_demo", "clear_previous_run", "SCENARIOS"]

SCENARIOS = ("join", "brake", "sinusoid", "tram")


@dataclass(frozen=True)
class DemoOptions:
    vehicles: int = 4
    scenario: str = "join"
    controller: str = "pmpc"
    realtime: bool = False
    key_bits: int = 2048
    out: Path = Path("pmpc-demo-join")
    keep: bool = False
    port: int | None = None
    max_iter_per_step: int | None = 8
    solver: str = DEFAULT_SOLVER
    step_budget_ms: float | None = None
    robot_cpu_factor: float = 1.0
    #: Real time: the robots' computer (``--robot-cpu`` spec; None: the robot file's, a Tinker Board).
    #: Lockstep always runs at host speed (its results do not depend on the robots' timing).
    robot_cpu: str | None = None
    #: The host's measured half decryption for the emulation (None: measured at the run's start).
    robot_cpu_host_ms: float | None = None
    own_randomness: str = "uniform"   # the robots' own-key randomness (pmpc onboard --own-randomness)
    reservoir: bool = True            # real time: fill each robot's obfuscator reservoir before it starts
    duration_s: float | None = None
    end_with_stop: bool = True       # the mission ends at duration_s: the platoon stops before the processes do
    seed: int | None = None
    progress: bool = True
    coordinators: int = 1            # 2: a primary and a standby shard behind HAProxy (pmpc_app.demo.failover)
    kill_coordinator_at_s: float | None = None  # with 2: SIGKILL the primary at this simulated time
    firmware: str = "0.13"           # the boards' firmware: a key of ROBOT_FILES
    # Hooks for fault-injection harnesses (tests/faults); the defaults change nothing.
    sim_args: tuple[str, ...] = ()                     # extra ``pmpc sim`` arguments (e.g. --faults FILE)
    coordinator_addresses: dict[str, str] | None = None  # robot -> HOST:PORT it dials (e.g. a proxy)
    on_running: Callable[[ProcessSet], None] | None = None  # called every ~50 ms while the run is on


def stop_tail_s(fleet) -> float:
    """How long after the mission's end the run goes on: the leader's set-point ramps from
    the fastest set-point to zero (``onboard.runtime.mission_end``), then 2 s for the
    followers to stand too."""
    from onboard.runtime import MISSION_END_DECEL_MPS2

    ctl, own = fleet.controller, [fleet.params_of(i) for i in range(fleet.vehicles)]
    v = max(ctl.v_lead, ctl.v_follow, ctl.v_platoon, own[0].v_cap, *(p.v_set for p in own))
    return round(v / MISSION_END_DECEL_MPS2 + 2.0, 1)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def check_port(port: int) -> None:
    """A port already in use is a user error, found before anything starts."""
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            raise UserError(f"--port {port}: already in use on 127.0.0.1") from None


def _lockstep_robot_budget_ms() -> float:
    """How long a lockstep robot waits for its step (onboard's own default; the demo does not set it)."""
    import dataclasses

    from onboard.service import ServiceConfig

    field = next(f for f in dataclasses.fields(ServiceConfig) if f.name == "lockstep_budget_s")
    return float(field.default) * 1000.0


def step_deadlines_ms(opts: DemoOptions) -> dict[str, float] | None:
    """The deadlines a step is held to: the coordinator's budget, then each robot's own wait.

    The coordinator's comes first, so that its late broadcast (the current
    mu) still reaches the robots in time. In lockstep the world waits for
    every step: both are long, and only a hung peer ever misses them.
    """
    if opts.controller != "pmpc":
        return None
    coordinator = int(opts.step_budget_ms or (65 if opts.realtime else 10_000))
    robot = (opts.step_budget_ms or 65) + 20 if opts.realtime else _lockstep_robot_budget_ms()
    return {"coordinator": coordinator, "robot": robot}


#: ``pmpc demo --firmware``: the bundled robot file of each board firmware the demo can run on.
ROBOT_FILES = {"0.13": "robots/rosbot2.yaml", "0.16": "robots/rosbot2-fw016.yaml",
               "micro-ros": "robots/rosbot2-microros.yaml"}


def fleet_file(vehicles: int, folder: Path, robot_file: str = ROBOT_FILES["0.13"]) -> Path:
    """The bundled robot-scale fleet of that size, or one written for it; on ``robot_file``'s robots."""
    import yaml

    from hw_config import ConfigError, bundled

    try:
        bundled_fleet = bundled(f"fleets/platoon{vehicles}-robot.yaml")
    except ConfigError:
        bundled_fleet = None
    if bundled_fleet is not None and robot_file == ROBOT_FILES["0.13"]:
        return bundled_fleet
    if bundled_fleet is not None:   # the same platoon on other boards
        doc = yaml.safe_load(bundled_fleet.read_text())
        doc["robot"] = str(bundled(robot_file))
    else:
        base = yaml.safe_load(bundled("fleets/platoon4-robot.yaml").read_text())
        ctl = base["controller"]
        doc = {
            "kind": "fleet", "name": f"platoon{vehicles}-robot", "scale": "robot",
            "robot": str(bundled(robot_file)),
            "robots": [f"r{i + 1}" for i in range(vehicles)], "controller": ctl,
            "start_gaps_m": [0.65] + [0.75] * (vehicles - 2),
            "start_speeds_mps": [ctl["v_lead"]] + [ctl["v_follow"]] * (vehicles - 1),
        }
    path = folder / f"platoon{vehicles}-robot.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


#: What a run writes into its folder; a reused folder's copies from an earlier run are removed first.
RUN_FILES = ("sim-trace.jsonl", "metrics.json", "report.png", "sim.log", "coordinator.log", "onboard-*.jsonl",
             "onboard-*.log", "coordinator-standby.log", "router.log")


def clear_previous_run(out: Path) -> list[Path]:
    """Remove an earlier run's traces, logs and metrics from ``out`` (nothing else).

    The progress lines read the robots' traces while the new processes are
    still starting: an old trace there showed the previous run's last
    ``t = 29.9 s`` as the first progress line of the new one.
    """
    removed = []
    for pattern in RUN_FILES:
        for path in out.glob(pattern):
            if path.is_file():
                path.unlink()
                removed.append(path)
    return removed


def _say(opts: DemoOptions, text: str) -> None:
    if opts.progress:
        print(text, file=sys.stderr, flush=True)


def _progress_line(out: Path, robots: list[str]) -> str | None:
    last = {}
    for name in robots:
        p = out / f"onboard-{name}.jsonl"
        try:
            with open(p, "rb") as fh:
                fh.seek(0, 2)
                fh.seek(max(0, fh.tell() - 600))
                lines = fh.read().decode(errors="replace").strip().splitlines()
            last[name] = json.loads(lines[-1]) if lines else None
        except (OSError, json.JSONDecodeError, IndexError):
            last[name] = None
    got = [r for r in last.values() if r]
    if not got:
        return None
    t = min(r["t"] for r in got)
    lat = max(r.get("latency_ms", 0.0) for r in got)
    modes = " ".join(f"{n}:{(r or {}).get('mode', '-')}" for n, r in last.items())
    return f"  t={t:5.1f}s  {modes}  step latency {lat:5.1f} ms"


def run_demo(opts: DemoOptions) -> dict:
    """Run one scenario with one controller; returns its metrics (also in ``opts.out``)."""
    from hw_config import bundled, load_fleet, load_scenario

    scenario_path = bundled(f"scenarios/{opts.scenario}.yaml")
    scenario = load_scenario(scenario_path)
    out = opts.out
    out.mkdir(parents=True, exist_ok=True)
    clear_previous_run(out)
    work = Path(tempfile.mkdtemp(prefix="pmpc-demo-"))
    t_start = time.monotonic()
    try:
        robot_file = ROBOT_FILES[opts.firmware]
        fleet_path = fleet_file(opts.vehicles, work, robot_file)
        fleet = load_fleet(fleet_path)
        robots = list(fleet.robots)
        _say(opts, f"provisioning {opts.vehicles} robots with {opts.key_bits}-bit keys into {work} ...")
        from pmpc.provision import provision

        provision(fleet_path, work / "fleet", key_bits=opts.key_bits, solver=opts.solver)
        mission = opts.duration_s or scenario.duration_s
        duration = mission + (stop_tail_s(fleet) if opts.end_with_stop else 0.0)
        periods = int(round(duration / fleet.controller.dt_s))
        cpu_args = _robot_cpu_args(opts)   # one robot file read, one calibration, for every robot
        if "--robot-cpu-host-ms" in cpu_args:
            _say(opts, f"robot CPU: host half decryption {cpu_args[-1]} ms (calibrated once, for every robot)")
        filled = _fill_reservoirs(opts, work, robots, periods, cpu_args)
        with ProcessSet(out) as procs:
            links = work / "links"
            sim_args = ["sim", "--fleet", str(fleet_path), "--scenario", str(scenario_path), "--links", str(links),
                        "--trace", str(out / "sim-trace.jsonl"), "--duration", str(duration)]
            if opts.realtime:
                sim_args.append("--realtime")
            if opts.seed is not None:
                sim_args += ["--seed", str(opts.seed)]
            sim_args += list(opts.sim_args)
            procs.start("sim", pmpc_command(*sim_args))
            _wait_links(procs, links, robots)
            coord = tier = None
            if opts.controller == "pmpc":
                port = opts.port or free_port()
                budget = step_deadlines_ms(opts)["coordinator"]
                serve_args = ["--step-budget-ms", str(budget), "--metrics"]
                if opts.max_iter_per_step:
                    serve_args += ["--max-iter-per-step", str(opts.max_iter_per_step)]
                if opts.coordinators == 2:
                    from pmpc_app.demo.failover import start_tier

                    tier = start_tier(procs, work, out, work / "fleet" / "coordinator", serve_args, port,
                                      opts.kill_coordinator_at_s)
                else:
                    coord = procs.start("coordinator", pmpc_command(
                        "coordinator", "serve", "--bundle", str(work / "fleet" / "coordinator"),
                        "--listen", f"127.0.0.1:{port}", *serve_args))
                    _wait_listening(procs, coord, port)
            for i, name in enumerate(robots):
                o_args = ["onboard", "--robot", str(bundled(robot_file)),
                          "--keystore", str(work / "fleet" / "robots" / name), "--port", str(links / name),
                          "--clock", "realtime" if opts.realtime else "lockstep", "--controller", opts.controller,
                          "--periods", str(periods), "--trace", str(out / f"onboard-{name}.jsonl"),
                          "--status-interval", "0", "--robot-cpu-factor", str(opts.robot_cpu_factor),
                          # the log tells the run's story (connected, joined, mode changes, port closed)
                          "--log-level", "info",
                          "--cpu-report", str(out / f"cpu-{name}.json"), *cpu_args]
                if opts.own_randomness != "uniform":
                    o_args += ["--own-randomness", opts.own_randomness]
                # the reservoir filled above (the key store's), or none: never one from elsewhere
                o_args += ["--reservoir", str(work / "fleet" / "robots" / name / "reservoir.sealed")
                           if filled is not None else "none"]
                if opts.controller == "pmpc":
                    address = (opts.coordinator_addresses or {}).get(name, tier.router if tier else f"127.0.0.1:{port}")
                    o_args += ["--coordinator", address]
                    # (lockstep: onboard waits its own lockstep budget, this value is unused)
                    robot_budget = step_deadlines_ms(opts)["robot"] if opts.realtime else 80
                    o_args += ["--step-budget-ms", str(robot_budget)]
                if i == 0:
                    o_args += ["--scenario", str(scenario_path)]
                    if opts.end_with_stop:
                        o_args += ["--mission-end-s", str(mission)]
                procs.start(f"onboard-{name}", pmpc_command(*o_args))
            stop = f" + {duration - mission:.1f} s to stop" if opts.end_with_stop else ""
            _say(opts, f"running {opts.scenario} ({mission:.0f} s simulated{stop}, "
                       f"{'real time' if opts.realtime else 'lockstep'}) with {opts.controller} ...")
            _supervise(opts, procs, out, robots, tier)
        wall = time.monotonic() - t_start
    finally:
        if opts.keep:
            _say(opts, f"kept the provisioned fleet and keys in {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    return _score(opts, out, fleet, wall, mission, tier, filled)


def _fill_reservoirs(opts: DemoOptions, work: Path, robots: list[str], periods: int, cpu_args: list[str]):
    """Real time with pmpc: every robot's reservoir for the run, before anything starts (None: not filled)."""
    if not (opts.realtime and opts.reservoir and opts.controller == "pmpc"):
        return None
    from pmpc_app.demo.reservoir import fill_fleet, line

    f_c = max(1.0, opts.robot_cpu_factor)   # the expert stretch, else the profile's calibrated factor
    if "--robot-cpu-host-ms" in cpu_args:
        from hw_config.cpu import parse_cpu_spec
        from onboard.cpu_emulation import derive

        f_c = derive(parse_cpu_spec(cpu_args[1]), float(cpu_args[-1]))[0]
    filled = fill_fleet(work / "fleet" / "robots", robots, periods, f_c, opts.own_randomness)
    _say(opts, line(filled))
    return filled


def _wait_links(procs: ProcessSet, links: Path, robots: list[str], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if all((links / r).exists() for r in robots):
            return
        dead = procs.dead()
        if dead:
            raise UserError(f"{dead[0].name} exited early:\n{dead[0].tail()}")
        time.sleep(0.05)
    raise UserError("the simulator did not create its ptys within 30 s")


def _wait_listening(procs: ProcessSet, coord, port: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        if not coord.alive():
            raise UserError(f"the coordinator exited early:\n{coord.tail()}")
        time.sleep(0.05)
    raise UserError(f"the coordinator did not listen on port {port} within {timeout_s:.0f} s")


def _supervise(opts: DemoOptions, procs: ProcessSet, out: Path, robots: list[str], tier=None) -> None:
    """Wait for the simulator to finish, showing progress; then stop everyone."""
    sim = procs.children[0]
    last = 0.0
    while sim.alive():
        time.sleep(0.25 if opts.on_running is None and tier is None else 0.05)
        if opts.on_running is not None:
            opts.on_running(procs)
        if tier is not None:
            tier.tick(procs, out)
        for c in procs.children[1:]:
            if not c.alive() and c.popen.returncode not in (0, None):
                raise UserError(f"{c.name} failed (exit {c.popen.returncode}):\n{c.tail()}")
        if opts.progress and time.monotonic() - last > 2.0:
            line = _progress_line(out, robots)
            if line:
                _say(opts, line)
            last = time.monotonic()
    if sim.popen.returncode not in (0, None):
        raise UserError(f"the simulator failed (exit {sim.popen.returncode}):\n{sim.tail()}")
    procs.stop([c.name for c in procs.children if c.name.startswith("onboard")])
    procs.stop()
    _reap_cpu_groups()


def _robot_cpu_args(opts: DemoOptions) -> list[str]:
    """The onboard processes' ``--robot-cpu``: host speed in lockstep, else as asked (or the robot file's).

    An emulated profile comes with the host's half-decryption time, measured
    here once before any process of the run starts: robots that calibrated
    themselves would start together on the same few cores and each time a
    different share of them (factors 4.7-9.5 in one run on 2 cores)."""
    if not opts.realtime:
        return ["--robot-cpu", "host"]
    if opts.robot_cpu is not None:
        spec = opts.robot_cpu
    else:
        from hw_config import bundled, load_robot

        robot = load_robot(bundled(ROBOT_FILES[opts.firmware]))
        spec = robot.cpu.spec() if robot.cpu is not None else "host"
    from hw_config.cpu import parse_cpu_spec

    if not parse_cpu_spec(spec).emulated or opts.robot_cpu_factor > 1.0:
        return ["--robot-cpu", spec]
    host_ms = opts.robot_cpu_host_ms if opts.robot_cpu_host_ms is not None else calibrate_host()
    return ["--robot-cpu", spec, "--robot-cpu-host-ms", f"{host_ms:.4f}"]


def calibrate_host() -> float:
    """The host's half decryption for a run's robots: the best over 2 s, so that a slow
    spell of the (virtual) host does not make the emulated board too fast."""
    from onboard.cpu_emulation import host_half_decrypt_ms

    return host_half_decrypt_ms(reps=50, min_s=2.0)


def _reap_cpu_groups() -> None:
    """Remove the CPU-quota groups of robots that ended without removing theirs (killed)."""
    from onboard.cpu_quota import quota_unavailable, reap_stale

    if quota_unavailable() is None:
        reap_stale()


def robot_cpu_reports(out: Path, robots: list[str]) -> dict:
    """Per robot: the CPU emulation it applied and its budget in board cores (``cpu-<robot>.json``)."""
    found = {}
    for name in robots:
        try:
            found[name] = json.loads((out / f"cpu-{name}.json").read_text())
        except (OSError, ValueError):
            continue
    return found


def reservoir_use(filled: dict | None, robot_cpu: dict) -> dict:
    """Per robot: obfuscators taken from the reservoir and computed online (refill and misses), all pools."""
    use = {}
    for name, rep in robot_cpu.items():
        pools = (rep.get("obfuscators") or {}).values()
        use[name] = {"from_reservoir": sum(p.get("from_reservoir", 0) for p in pools),
                     "computed_online": sum(p.get("computed", 0) + p.get("misses", 0) for p in pools)}
    return {"filled": filled, "robots": use}


#: The parts of a coordinator step, in the order they happen; they partition its wall time.
STEP_PARTS = {
    "contrib_ms": "contributions",                                # until every robot's encrypted share is in
    "compute_ms": "coordinator compute",                          # encrypted affine map (worker thread)
    "wait_ms": "round trips (robots' decryption and network)",    # requests out until every answer is in
    "other_ms": "other (thread hand-offs, waiting for a CPU, combining answers)",  # the rest of the wall time
}


def _metrics_rows(log: Path) -> list[dict]:
    """The coordinator's ``--metrics`` lines as rows (unparsable lines skipped)."""
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return []
    rows = []
    for line in lines:
        if not line.startswith("metrics "):
            continue
        fields = dict(kv.split("=", 1) for kv in line.split()[1:] if "=" in kv)
        try:
            rows.append({"step": int(fields["step"]), "status": fields["status"], "rounds": int(fields["rounds"]),
                         **{k: float(fields[k]) for k in ("compute_ms", "wait_ms", "contrib_ms", "wall_ms")}})
        except (KeyError, ValueError):
            continue
    return rows


def worst_coordinator_step(log: Path, start_step: int | None = None, times: dict[int, float] | None = None,
                           dt: float = 0.1) -> dict | None:
    """Where the slowest step's time went, from the coordinator's ``--metrics`` lines.

    The parts (:data:`STEP_PARTS`) partition the step: contributions +
    compute + round trips + other = wall. (The coordinator's own
    ``network_ms`` is wall minus compute, so it overlaps the contributions
    and the round trips; it is not used.) ``step`` counts from the run's
    first step ``start_step`` (else the log's first): in real time the
    protocol numbers steps on the wall clock's 0.1 s grid, ``coordinator_step``
    keeps that number for finding the step in ``coordinator.log``; ``t_s``
    is its simulated time (from ``times``, the robots' ``k -> t``).
    """
    rows = _metrics_rows(log)
    if not rows:
        return None
    first = rows[0]["step"] if start_step is None else start_step
    w = max(rows, key=lambda r: r["wall_ms"])
    other = max(0.0, w["wall_ms"] - w["contrib_ms"] - w["compute_ms"] - w["wait_ms"])
    rel = w["step"] - first
    t = (times or {}).get(w["step"], rel * dt)
    return {"step": rel, "t_s": round(float(t), 3), "coordinator_step": w["step"], "status": w["status"],
            "rounds": w["rounds"], "wall_ms": w["wall_ms"], "contrib_ms": w["contrib_ms"],
            "compute_ms": w["compute_ms"], "wait_ms": w["wait_ms"], "other_ms": round(other, 2)}


def _follower_spacing(fleet) -> dict:
    """Each follower's ``d_safe`` and headway (its own parameters), for the gap excess."""
    params = [fleet.params_of(i) for i in range(1, fleet.vehicles)]
    return {"d_safe_each": [p.d_safe_m for p in params], "headway": [p.headway_s for p in params]}


def _score(opts: DemoOptions, out: Path, fleet, wall: float, mission_s: float | None = None, tier=None,
           filled: dict | None = None) -> dict:
    from plant_sim.trace import load_trace

    trace = load_trace(out / "sim-trace.jsonl")
    onboard = {}
    for name in trace.robots:
        p = out / f"onboard-{name}.jsonl"
        onboard[name] = load_onboard_trace(p) if p.exists() else []
    metrics = compute_metrics(trace, onboard, scenario=opts.scenario, controller=opts.controller,
                              key_bits=opts.key_bits if opts.controller == "pmpc" else None, wall_s=wall,
                              d_safe=fleet.controller.d_safe_m, dt=fleet.controller.dt_s,
                              ramp_mps2=fleet.robot.ramp_mps2,
                              mission_end_s=mission_s if opts.end_with_stop else None,
                              **_follower_spacing(fleet))
    metrics["realtime"] = opts.realtime
    metrics["deadline_ms"] = step_deadlines_ms(opts)
    if opts.controller == "pmpc" and not opts.realtime:
        metrics["windows"]["deadline_misses"] += (" (lockstep: the world waits for every step, so only a "
                                                  "step slower than deadline_ms, a hung peer, is late)")
        metrics["windows"]["step_latency_ms"] += (" (lockstep: every process shares this machine's cores "
                                                  "while the world waits, so this is no deadline test)")
    metrics["robot_cpu_factor"] = opts.robot_cpu_factor
    metrics["robot_cpu"] = robot_cpu_reports(out, trace.robots)
    metrics["reservoir"] = reservoir_use(filled, metrics["robot_cpu"])
    metrics["max_iter_per_step"] = opts.max_iter_per_step
    metrics["solver"] = opts.solver if opts.controller == "pmpc" else None
    firsts = [rows[0]["k"] for rows in onboard.values() if rows]
    times = {r["k"]: r["t"] for r in onboard.get(trace.robots[0], [])} if trace.robots else {}
    metrics["worst_step"] = worst_coordinator_step(out / "coordinator.log", min(firsts) if firsts else None,
                                                   times, fleet.controller.dt_s)
    if tier is not None:
        from pmpc_app.demo.failover import failover_metrics

        metrics["failover"] = failover_metrics(tier, onboard, out)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics
