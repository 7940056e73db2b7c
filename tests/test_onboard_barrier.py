"""The real-time start's readiness barrier: a platoon whose last robot connects 3 s late.

Two onboard services (a leader and its follower) on one fake clock, each on
a fake board whose world holds at stamp 0 until every robot has commanded
(the simulator's start rule, :class:`plant_sim.clock.LockstepClock`), and a
fake coordinator that runs a step only with both robots' contributions (the
follower's stack is up 3 s after the leader's).
"""

from __future__ import annotations

import numpy as np

from onboard.fallback import AutotracController
from onboard.fusion import Fusion
from onboard.service import PARKED, OnboardService, ServiceConfig, StepOutcome
from onboard.supervisor import LinkStatus, Supervisor, SupervisorConfig
from plant_sim.clock import LockstepClock
from tests.test_onboard_fusion import cfg
from tests.test_onboard_startup import V0, FakeBoard, FakeClock

LATE_S = 3.0


class WorldBoard(FakeBoard):
    """A board of a world that holds at stamp 0 until every robot has commanded."""

    def __init__(self, clock: FakeClock, name: str, world: LockstepClock, started: dict) -> None:
        super().__init__(clock, hold_s=0.0)
        self.name, self.world, self.started = name, world, started
        world.set_connected(name, True)

    def poll(self) -> list:
        t0 = self.started.get("wall")
        self.hold_s = float("inf") if t0 is None else t0 - self.start
        return super().poll()

    def send_velocity(self, linear_x: float, angular_z: float = 0.0) -> None:
        super().send_velocity(linear_x)
        self.world.note_command(self.name)
        if self.world.hosts_driving() and "wall" not in self.started:
            self.started["wall"] = self.clock.now


class Coordinator:
    """Runs a step only when both robots contribute; relays the modes they stated."""

    def __init__(self, clock: FakeClock, n_mu: int, up_at: float) -> None:
        self.clock, self.n_mu, self.up_at = clock, n_mu, up_at
        self.stated: dict[int, dict[int, str]] = {}

    def client(self, index: int, up_at: float | None = None):
        coord = self

        class Client:
            def step(self, k, share, deadline_s, mode="pmpc"):
                if up_at is not None and coord.clock.now < up_at:
                    return StepOutcome(LinkStatus.UNREACHABLE)    # still calibrating, loading, connecting
                coord.stated.setdefault(k, {})[index] = mode
                modes = tuple(coord.stated[k].get(i, "absent") for i in range(2))
                if coord.clock.now < coord.up_at:
                    return StepOutcome(LinkStatus.DEGRADED, modes=modes)
                return StepOutcome(LinkStatus.OK, mu=np.zeros(coord.n_mu), rounds=3, modes=modes)
        return Client()


def _platoon(clock: FakeClock, late_s: float, park_timeout_s: float = 20.0):
    from pmpc.control.qp import PlatoonParams, build_qp

    qp = build_qp(PlatoonParams(2).scaled(1 / 20).soft())
    world, started = LockstepClock(["r1", "r2"]), {}
    coord = Coordinator(clock, qp.n_mu, clock.now + late_s)
    scfg = ServiceConfig(dt=0.1, max_speed=1.0, ramp=1.5, clock="realtime", park_timeout_s=park_timeout_s)
    robots = []
    for i, name in enumerate(("r1", "r2")):
        board = WorldBoard(clock, name, world, started)
        leader = i == 0
        fallback = AutotracController(0.65, V0, d_platoon=0.5, d_stop=0.35)
        client = coord.client(i, up_at=clock.now + late_s if not leader else None)
        svc = OnboardService(scfg, board, Fusion(cfg(leader), t0=0.0), Supervisor(
            SupervisorConfig(hard_min_gap_m=0.3), leader=leader), fallback, client, qp.robot_slice(i),
            lambda t: V0, leader)
        robots.append((svc, board))
    return robots, started


def _run(monkeypatch, clock: FakeClock, robots, seconds: float) -> dict[str, list]:
    import onboard.service as service

    monkeypatch.setattr(service, "time", clock)
    recs: dict[str, list] = {"r1": [], "r2": []}
    end = clock.now + seconds
    while clock.now < end:
        clock.now += 0.1
        for (svc, board), name in zip(robots, recs):
            svc.k += 1
            recs[name].append((clock.now, svc.tick()))
    return recs


def test_a_robot_3_s_late_holds_the_world_and_no_robot_counts_fallback_before_it(monkeypatch):
    """Found in every real-time run on the emulated board: robots whose stacks came up first
    drove (and counted) their fallback until the last one had joined, up to seconds."""
    clock = FakeClock()
    t0 = clock.now
    robots, started = _platoon(clock, LATE_S)
    recs = _run(monkeypatch, clock, robots, LATE_S + 3.0)
    assert started["wall"] >= t0 + LATE_S                     # the world did not start before the barrier
    for name, rows in recs.items():
        before = [rec for wall, rec in rows if wall < started["wall"]]
        assert all(rec.mode in (PARKED, "pmpc") for rec in before), [(rec.k, rec.mode) for rec in before]
        assert all(rec.t == 0.0 for rec in before)
        assert not any(rec.mode == "fallback" for _, rec in rows), name
        assert rows[-1][1].mode == "pmpc" and rows[-1][1].t > 2.0
    leader, follower = (svc for svc, _ in robots)
    assert leader.parked_periods >= 10 * LATE_S - 1          # the early robot waited, parked
    assert follower.parked_periods >= 10 * LATE_S - 1
    (_, b1), (_, b2) = robots
    assert len(b2.commands) <= 10 * 3.0 + 1                   # nothing commanded while parked
    assert abs(b2.commands[0] - V0) < 0.1                     # it starts from the speed it has


def test_without_a_coordinator_a_parked_robot_drives_its_fallback_after_the_timeout(monkeypatch):
    clock = FakeClock()
    robots, started = _platoon(clock, late_s=1e9, park_timeout_s=2.0)
    recs = _run(monkeypatch, clock, robots, 4.0)
    modes = [rec.mode for _, rec in recs["r2"]]
    assert modes[:19] == [PARKED] * 19 and modes[-1] == "fallback", modes
    assert "wall" in started                                   # the world started on its commands


def test_parked_periods_are_reported_apart_from_fallback_and_lateness():
    """A parked period (no command, the world not started) is neither fallback nor a late robot-step."""
    from pmpc_app.demo.metrics import compute_metrics
    from pmpc_app.demo.report import summary_text
    from tests.test_demo_spacing import _trace

    tr = _trace()
    tr.x = np.cumsum(tr.v, axis=0) * 0.01
    tr.collisions = []
    parked = [{"t": 0.0, "k": k, "mode": PARKED, "link": "degraded", "latency_ms": 70.0} for k in range(30)]
    driving = [{"t": 0.1 * k, "k": 30 + k, "mode": "pmpc" if k else "fallback", "link": "ok" if k else "late",
                "latency_ms": 50.0} for k in range(10)]
    rows = {"r1": driving, "r2": parked + driving, "r3": parked[:5] + driving}
    m = compute_metrics(tr, rows, scenario="brake", controller="pmpc", key_bits=1024, wall_s=1.0,
                        d_safe=0.5, dt=0.1, headway=0.1)
    assert m["parked_s"] == {"r1": 0.0, "r2": 3.0, "r3": 0.5}
    assert m["fallback_s"] == {"r1": 0.1, "r2": 0.1, "r3": 0.1}
    assert m["deadline_misses"] == 3 and m["robot_steps"] == 30 and m["skipped_periods"]["r1"] == 0
    rows["r1"] = driving[:4] + driving[6:]                        # r1's loop skipped two periods
    m = compute_metrics(tr, rows, scenario="brake", controller="pmpc", key_bits=1024, wall_s=1.0,
                        d_safe=0.5, dt=0.1, headway=0.1)
    assert m["skipped_periods"]["r1"] == 2 and m["deadline_misses"] == 5 and m["robot_steps"] == 30
    assert m["step_latency_ms"]["max"] == 50.0
    assert "parked before the start: r2 3.0s, r3 0.5s" in summary_text(m)


def test_a_robot_its_own_sensing_brakes_does_not_hold_the_world(monkeypatch):
    """A follower too close to start on the plan commands its brake once the protocol has run long
    enough for the platoon to be on the plan; the world starts then, not after the timeout."""
    clock = FakeClock()
    robots, started = _platoon(clock, late_s=0.0)
    robots[1][1].gap = lambda t: 0.2                            # below the hard minimum 0.3 m
    recs = _run(monkeypatch, clock, robots, 2.0)
    modes = [rec.mode for _, rec in recs["r2"]]
    assert "wall" in started and modes[-1] == "brake", modes
    assert modes.count(PARKED) <= 5 + 1 + 2, modes
    assert "fallback" not in [rec.mode for _, rec in recs["r1"]]
