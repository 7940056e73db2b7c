"""Supervisor mode logic, command shaping and the AUTOTRAC fallback law."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.command import CommandShaper, Plan
from onboard.fallback import AutotracController
from onboard.supervisor import LinkStatus, Mode, Supervisor, SupervisorConfig

OK, LATE, DEG, DOWN = LinkStatus.OK, LinkStatus.LATE, LinkStatus.DEGRADED, LinkStatus.UNREACHABLE


def feed(sup, seq, gap=0.5, std=0.01, sensing=True, t0=0.0):
    modes = []
    for k, link in enumerate(seq):
        modes.append(sup.update(t0 + 0.1 * k, gap, std, sensing, link))
    return modes


def test_starts_in_fallback_and_returns_to_pmpc_with_hysteresis():
    sup = Supervisor(SupervisorConfig(ok_steps_to_return=5))
    modes = feed(sup, [OK] * 6)
    assert modes[:4] == [Mode.FALLBACK] * 4 and modes[4] == Mode.PMPC
    assert sup.transitions[-1].reason == "5 good steps in a row"


def test_two_late_steps_hand_over_to_fallback_within_0_2_s():
    sup = Supervisor(SupervisorConfig(ok_steps_to_return=1))
    feed(sup, [OK])
    assert sup.mode is Mode.PMPC
    modes = feed(sup, [LATE, LATE], t0=1.0)
    assert modes == [Mode.PMPC, Mode.FALLBACK]  # the first late step rides the shifted plan


@pytest.mark.parametrize("link", [DEG, DOWN])
def test_degraded_or_unreachable_is_immediate_fallback(link):
    sup = Supervisor(SupervisorConfig(ok_steps_to_return=1))
    feed(sup, [OK])
    assert feed(sup, [link], t0=1.0) == [Mode.FALLBACK]


def test_brakes_below_hard_minimum_and_releases_with_margin():
    sup = Supervisor(SupervisorConfig(hard_min_gap_m=0.3, release_margin_m=0.05, ok_steps_to_return=1))
    feed(sup, [OK])
    assert feed(sup, [OK], gap=0.29) == [Mode.BRAKE]
    assert feed(sup, [OK], gap=0.33) == [Mode.BRAKE]  # inside the margin: stay braking
    assert feed(sup, [OK], gap=0.36) == [Mode.PMPC]


def test_brakes_early_when_the_robot_ahead_brakes_hard():
    """The soak's case: 0.44 m behind a robot slowing from 0.7 to 0.23 m/s, at 0.65 m/s.

    Looking only at the closing speed (0.42 m/s) the gap left after our own
    brake seems 0.34 m; if the robot ahead keeps braking to a stop it is
    0.44 - 0.065 - (0.65^2 - 0.23^2) / 3 = 0.25 m: brake now.
    """
    cfg = SupervisorConfig(hard_min_gap_m=0.3, brake_decel_mps2=1.5, reaction_s=0.1, ok_steps_to_return=1)
    closing_only, with_speed = Supervisor(cfg), Supervisor(cfg)
    for sup in (closing_only, with_speed):
        feed(sup, [OK])
    assert closing_only.update(1.0, 0.437, 0.01, True, OK, closing_mps=0.42) is Mode.PMPC
    assert with_speed.update(1.0, 0.437, 0.01, True, OK, closing_mps=0.42, speed_mps=0.65) is Mode.BRAKE
    assert with_speed.worst_case_gap(0.437, 0.42, 0.65) == pytest.approx(0.437 - 0.065 - (0.65**2 - 0.23**2) / 3)
    # cruising together at 0.7 m/s, 0.5 m apart: only the reaction distance counts, no brake
    sup = Supervisor(cfg)
    feed(sup, [OK])
    assert sup.update(1.0, 0.5, 0.01, True, OK, closing_mps=0.0, speed_mps=0.7) is Mode.PMPC
    assert sup.worst_case_gap(0.5, 0.0, 0.7) == pytest.approx(0.43)
    # the robot ahead pulling away never makes the gap look larger than it is minus the reaction
    assert sup.worst_case_gap(0.5, -0.3, 0.7) == pytest.approx(0.43)


def test_sensing_lost_or_uncertain_brakes():
    sup = Supervisor(SupervisorConfig())
    assert feed(sup, [OK], sensing=False) == [Mode.BRAKE]
    sup = Supervisor(SupervisorConfig(max_gap_std_m=0.05))
    assert feed(sup, [OK], std=0.2) == [Mode.BRAKE]
    assert "uncertain" in sup.transitions[-1].reason


def test_leader_ignores_gap():
    sup = Supervisor(SupervisorConfig(ok_steps_to_return=1), leader=True)
    assert feed(sup, [OK], gap=None, std=None) == [Mode.PMPC]


def test_every_change_counted_and_time_in_mode_accumulates():
    sup = Supervisor(SupervisorConfig(ok_steps_to_return=2))
    feed(sup, [OK, OK, DOWN, OK, OK, OK])
    assert sup.counts["fallback->pmpc"] == 2 and sup.counts["pmpc->fallback"] == 1
    assert sum(sup.time_in_mode.values()) == pytest.approx(0.5)


def test_autotrac_law():
    c = AutotracController(v_lead=0.65, v_follow=0.786, d_platoon=0.5, d_stop=0.25)
    assert c.speed(0.5) == pytest.approx(0.65)  # leader's speed at the platoon distance
    assert c.speed(0.25) == 0.0 and c.speed(0.1) == 0.0
    assert c.speed(5.0) == pytest.approx(0.786)  # capped at cruise speed
    assert c.speed(None) == pytest.approx(0.786)
    speeds = [c.speed(g) for g in np.linspace(0, 1, 50)]
    assert all(b >= a for a, b in zip(speeds, speeds[1:]))  # monotone in the gap


def test_command_shaper_respects_ramp_cap_and_band():
    sh = CommandShaper(dt=0.1, max_speed=1.0, ramp=1.5)
    sh.reset(0.5)
    assert sh.from_accel(1.0, 0.5) == pytest.approx(0.6)
    assert sh.from_accel(5.0, 0.6) == pytest.approx(0.75)  # ramp-limited to 1.5 m/s^2
    sh.reset(0.99)
    assert sh.from_accel(1.0, 0.99) == 1.0  # capped
    sh.reset(0.5)
    # wheels stuck at 0.2 m/s: the reference cannot run away from the estimate
    for _ in range(20):
        v = sh.from_accel(1.0, 0.2)
    assert v <= 0.2 + 0.08 + 0.15 + 1e-9
    assert sh.stop() == 0.0
    sh.reset(0.0)
    assert sh.toward(0.7, 0.0) == pytest.approx(0.15)


def test_command_shaper_holds_a_speed_limit_but_sheds_no_faster_than_the_ramp():
    sh = CommandShaper(dt=0.1, max_speed=1.0, ramp=1.5)
    sh.reset(0.7)
    assert sh.from_accel(0.1, 0.7, v_max=0.7) == pytest.approx(0.7)  # the plan would give 0.71
    sh.v_ref = 0.71  # the reference leads a lagging estimate
    assert sh.from_accel(0.0, 0.70, v_max=0.7) == pytest.approx(0.7)
    sh.reset(0.7)
    # the limit drops by more than the ramp sheds in a period: as fast as the ramp allows
    assert sh.from_accel(0.0, 0.7, v_max=0.3) == pytest.approx(0.55)
    sh.reset(0.5)
    assert sh.from_accel(1.0, 0.5, v_max=0.7) == pytest.approx(0.6)  # below the limit: untouched


def _service(leader: bool, speed_cap=None):
    from onboard.service import OnboardService, ServiceConfig
    from pmpc.control.qp import PlatoonParams, build_qp

    qp = build_qp(PlatoonParams(2).scaled(1 / 20).soft())
    cfg = ServiceConfig(dt=0.1, max_speed=1.0, ramp=1.5)
    return OnboardService(cfg, None, None, None, None, None, qp.robot_slice(0 if leader else 1),
                          lambda t: 0.65, leader, speed_cap=speed_cap)


def test_leader_never_commands_above_its_own_cap():
    """A cut step's plan may accelerate the leader past v_platoon; its command stays at the cap."""
    from types import SimpleNamespace

    from onboard.runtime import leader_speed_cap

    est = SimpleNamespace(v=0.7)
    lead = _service(leader=True)
    lead.shaper.reset(0.7)
    assert lead._command(Mode.PMPC, 0.2, est, 5.0) == pytest.approx(0.7)
    braking = _service(leader=True, speed_cap=leader_speed_cap(lambda t: 0.65 if t < 10 else 0.3, 0.65, 0.7))
    braking.shaper.reset(0.7)
    assert braking._command(Mode.PMPC, 0.2, est, 9.85) == pytest.approx(0.7)       # cap due at 9.95: 0.7
    braking.shaper.reset(0.7)
    assert braking._command(Mode.PMPC, 0.0, est, 9.95) == pytest.approx(0.55)      # 0.32 due: ramp-limited
    follower = _service(leader=False)
    follower.shaper.reset(0.7)
    assert follower._command(Mode.PMPC, 0.2, est, 5.0) == pytest.approx(0.72)      # followers have no cap


def test_plan_shifts_then_runs_out():
    plan = Plan()
    assert plan.replace(np.array([0.1, 0.2, 0.3])) == 0.1
    assert plan.shifted() == 0.2 and plan.shifted() == 0.3 and plan.shifted() is None
