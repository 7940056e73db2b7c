"""A follower's first seconds in real time, replayed against a fake board and a fake clock.

The pattern is the simulator's real-time start (and a robot's whose stack
comes up before its neighbours'): the board sends its state stamped 0 as
soon as the host syncs, then holds while the world waits for every robot's
first command, then streams readings stamped from the start of time.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from onboard.fallback import AutotracController
from onboard.fusion import Fusion
from onboard.service import OnboardService, ServiceConfig
from onboard.supervisor import Supervisor, SupervisorConfig
from tests.test_onboard_fusion import FRONT, MOUNT_L, RADIUS, cfg

V0 = 0.78625
GAP0 = 0.75


class FakeClock:
    """``time`` as the service uses it, advanced by the test."""

    def __init__(self) -> None:
        self.now = 1000.0

    def monotonic(self) -> float:
        return self.now

    def time(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.now += max(0.0, s)


class FakeBoard:
    """Delivers what a board would have sent up to the wall time the test sets."""

    def __init__(self, clock: FakeClock, hold_s: float, v: float = V0, gap=lambda t: GAP0,
                 silent: tuple[float, float] = (0.0, 0.0)) -> None:
        self.clock, self.hold_s, self.v, self.gap, self.silent = clock, hold_s, v, gap, silent
        self.start = clock.now + 0.05          # the stamp-0 state comes 50 ms after the stack starts
        self.sent_until = -1.0                 # board time of the last message delivered
        self.commands: list[float] = []

    def _messages(self, t: float) -> list:
        wheel = self.v * t / RADIUS
        rng = self.gap(t) + FRONT - MOUNT_L.x_m
        vel = SimpleNamespace(linear=SimpleNamespace(x=self.v))
        out = [SimpleNamespace(topic="joint_states", stamp_s=t, msg=SimpleNamespace(position=[wheel] * 4)),
               SimpleNamespace(topic="velocity", stamp_s=t, msg=vel)]
        if round(t * 1000) % 100 == 0:
            out += [SimpleNamespace(topic=f"range/{s}", stamp_s=t, msg=SimpleNamespace(range=rng))
                    for s in ("fl", "fr")]
        return out

    def poll(self) -> list:
        wall = self.clock.now - self.start
        if wall < 0:
            return []
        board_t = 0.0 if wall < self.hold_s else wall - self.hold_s   # the world held at 0, then runs
        out = []
        for ms in range(0, int(round(board_t * 1000)) + 1, 50):      # 20 Hz
            t = ms / 1000.0
            if t > self.sent_until:
                if not self.silent[0] <= t < self.silent[1]:   # a silent board's messages are lost
                    out += self._messages(t)
                self.sent_until = t
        return out

    def send_velocity(self, linear_x: float, angular_z: float = 0.0) -> None:
        self.commands.append(linear_x)


def _follower(board: FakeBoard) -> OnboardService:
    from pmpc.control.qp import PlatoonParams, build_qp

    qp = build_qp(PlatoonParams(2).scaled(1 / 20).soft())
    scfg = ServiceConfig(dt=0.1, max_speed=1.0, ramp=1.5, clock="realtime")
    return OnboardService(scfg, board, Fusion(cfg(), t0=0.0), Supervisor(SupervisorConfig(hard_min_gap_m=0.3)),
                          AutotracController(0.65, V0, d_platoon=0.5, d_stop=0.35), None,
                          qp.robot_slice(1), lambda t: V0, False)


def _run(monkeypatch, board: FakeBoard, clock: FakeClock, seconds: float) -> list:
    import onboard.service as service

    monkeypatch.setattr(service, "time", clock)
    svc = _follower(board)
    recs = []
    while clock.now - board.start < seconds:
        svc.wait_period()
        clock.now += 0.004                    # the loop's own work
        rec = svc.tick()
        if clock.now >= board.start:          # once the board has spoken
            recs.append(rec)
    return recs


@pytest.mark.parametrize("hold_s", [0.0, 0.7, 2.0])
def test_the_real_time_start_gives_no_speed_beyond_the_robots(monkeypatch, hold_s):
    """Found in every real-time demo: the fused speeds spiked to 1.0-6.8 m/s in the first
    second and the followers braked; a robot driving steadily at 0.79 m/s is estimated so."""
    clock = FakeClock()
    board = FakeBoard(clock, hold_s)
    recs = _run(monkeypatch, board, clock, hold_s + 3.0)
    v = np.array([r.v for r in recs])
    assert np.max(np.abs(v - V0)) < 0.05, v
    assert all(r.mode != "brake" for r in recs), [(r.t, r.mode) for r in recs]


def test_a_robot_ahead_not_yet_heard_of_is_starting_and_one_that_left_is_absent():
    """Before any step result has told the robot ahead's mode it is starting (capped as a robot
    that announces its brakes), not absent. Once heard of, one step without its contribution
    (late) keeps its last mode for ``modes_valid_steps``; a robot that stays away is absent."""
    from onboard.service import StepOutcome
    from onboard.supervisor import LinkStatus

    svc = _follower(FakeBoard(FakeClock(), 0.0))
    seen = []
    gone = ("absent", "pmpc")
    for modes in [None, ("pmpc", "absent"), gone, ("fallback", "fallback"), gone, gone, gone, None, ("pmpc", "x")]:
        svc.k += 1
        seen.append(svc._ahead_mode(StepOutcome(LinkStatus.DEGRADED, modes=modes)))
    assert seen == ["starting", "pmpc", "pmpc", "fallback", "fallback", "fallback", "absent", "absent", "pmpc"]
    svc = _follower(FakeBoard(FakeClock(), 0.0))
    svc.k = 1
    assert svc._ahead_mode(StepOutcome(LinkStatus.DEGRADED, modes=("absent", "fallback"))) == "starting"
    svc.periods = svc.cfg.starting_periods   # no result has told it for 3 s: no one announces anything
    assert svc._ahead_mode(StepOutcome(LinkStatus.UNREACHABLE)) == "absent"
    svc.k += 5
    assert svc._ahead_mode(StepOutcome(LinkStatus.UNREACHABLE)) == "unknown"
    sup = Supervisor(SupervisorConfig(hard_min_gap_m=0.3))
    assert sup.safe_speed(0.75, 0.786, "starting") == pytest.approx(sup.safe_speed(0.75, 0.786, "pmpc"))
    assert sup.safe_speed(0.75, 0.786, "absent") < sup.safe_speed(0.75, 0.786, "starting") - 0.05


def test_a_first_wheel_reading_after_the_start_gives_no_speed_dip():
    """The wheels' first reading comes 40 ms after the board's first state (joint_states
    are enabled by the host's config call): we have been moving all along."""
    f = Fusion(cfg(), t0=0.0)
    f.seed_speed(V0)
    speeds = []
    for ms in range(40, 1001, 50):
        t = ms / 1000.0
        f.update_wheels(t, [V0 * t / RADIUS] * 4)
        speeds.append(f.estimate().v)
    assert max(abs(v - V0) for v in speeds) < 0.02, speeds


def test_one_degraded_step_keeps_the_plan_and_a_robot_that_stays_away_hands_over():
    """One contribution that missed the deadline made the coordinator close the step degraded and
    put every follower in its fallback for 0.5 s; it now counts as a late step."""
    from onboard.service import StepOutcome
    from onboard.supervisor import LinkStatus, Mode

    mu = np.zeros(3)
    ok, degraded = StepOutcome(LinkStatus.OK, mu=mu, rounds=3), StepOutcome(LinkStatus.DEGRADED, mu=mu)
    sup = Supervisor(SupervisorConfig(hard_min_gap_m=0.3))
    modes = []
    for k, out in enumerate([ok] * 6 + [degraded] + [ok] + [degraded] * 3):
        link = OnboardService._supervised_link(out)
        modes.append(sup.update(0.1 * k, 0.6, 0.01, True, link, speed_mps=0.65).value)
    assert modes[5:8] == ["pmpc", "pmpc", "pmpc"]
    assert modes[8:] == ["pmpc", "fallback", "fallback"]
    assert OnboardService._supervised_link(StepOutcome(LinkStatus.DEGRADED)) is LinkStatus.DEGRADED


def test_a_silent_board_is_dead_reckoned_through_the_commands_not_swung(monkeypatch):
    """Found by the serial fault tests: with the pty closed for 1 s the follower braked (its
    sensing lost), and every command was applied from its last reading on: the fused speed
    swung between -1.2 and 2.9 m/s. The commands now take effect at their own times."""
    clock = FakeClock()
    board = FakeBoard(clock, 0.0, silent=(2.0, 3.0))
    recs = _run(monkeypatch, board, clock, 4.0)
    quiet = [r for r in recs if 2.0 <= r.t < 3.0]
    assert quiet and any(r.mode == "brake" for r in quiet)     # blind: it must not drive on
    v = [r.v for r in quiet]
    assert all(-0.05 <= x <= V0 + 0.05 for x in v), v
    assert all(b <= a + 1e-6 for a, b in zip(v, v[1:])), v     # braking: the speed only falls


def test_a_run_lasts_its_periods_of_the_world_not_its_own(monkeypatch):
    """A robot up before its neighbours counted periods while the world held at stamp 0 for
    them, and stopped that much before the others, in the middle of the closing stop (seen as
    3 s on an emulated board): the others drove the rest of it on their fallback."""
    import onboard.service as service

    clock = FakeClock()
    monkeypatch.setattr(service, "time", clock)
    board = FakeBoard(clock, hold_s=1.0)
    svc = _follower(board)
    svc.run(20)
    assert svc.t_board >= 1.9, svc.t_board          # 20 periods of the world, after its hold
    assert svc.periods >= 28, svc.periods
    assert board.commands[-1] == 0.0                # and it ends with a stop command


def test_a_period_that_overran_a_little_is_followed_by_the_next_not_skipped(monkeypatch):
    """Found in the real-time runs on the emulated board: a tick that ended a few ms past the next
    boundary made the loop skip that period, so the robot's contribution was missing and the
    coordinator closed the step degraded for every robot. The step's deadline counts from the
    boundary, so the late period waits that much less."""
    import onboard.service as service
    from onboard.service import StepOutcome
    from onboard.supervisor import LinkStatus

    clock = FakeClock()
    monkeypatch.setattr(service, "time", clock)
    svc = _follower(FakeBoard(clock, 0.0))
    deadlines = []
    svc.client = SimpleNamespace(step=lambda k, share, deadline_s, mode: deadlines.append(deadline_s)
                                 or StepOutcome(LinkStatus.UNREACHABLE))
    svc.wait_period()
    k0, start = svc.k, clock.now
    svc.tick()
    clock.now = start + 0.1 + 0.005            # overran the next boundary by 5 ms
    svc.wait_period()
    assert svc.k == k0 + 1 and clock.now == start + 0.105      # run now, late, not skipped
    assert svc.tick().start_ms == pytest.approx(5.0)            # the trace says how late it began
    assert deadlines[-1] == pytest.approx(start + 0.1 + svc.cfg.step_budget_s)
    clock.now = start + 0.2 + 0.06             # overran by more than a late start can make good
    svc.wait_period()
    assert svc.k == k0 + 3
    assert clock.now == pytest.approx(start + 0.3)
    svc.tick()
    clock.now = start + 0.4 + 0.005            # on time, then a small overrun: late once more
    svc.wait_period()
    assert svc.k == k0 + 4
    svc.tick()
    clock.now = start + 0.5 + 0.005            # it would be two late starts in a row: back to the grid
    svc.wait_period()
    assert svc.k == k0 + 6 and clock.now == pytest.approx(start + 0.6)
