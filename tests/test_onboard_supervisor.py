"""Supervisor mode logic, command shaping and the AUTOTRAC fallback law."""

from __future__ import annotations

from dataclasses import replace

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
    assert sh.from_accel(0.1, 0.7, cap=0.7) == pytest.approx(0.7)  # the plan would give 0.71
    sh.v_ref = 0.71  # the reference leads a lagging estimate
    assert sh.from_accel(0.0, 0.70, cap=0.7) == pytest.approx(0.7)
    sh.reset(0.7)
    # the limit drops by more than the ramp sheds in a period: as fast as the ramp allows
    assert sh.from_accel(0.0, 0.7, cap=0.3) == pytest.approx(0.55)
    sh.reset(0.5)
    assert sh.from_accel(1.0, 0.5, cap=0.7) == pytest.approx(0.6)  # below the limit: untouched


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
    assert follower._command(Mode.PMPC, 0.2, est, 5.0) == pytest.approx(0.72)      # followers have no cap of their own


def test_plan_shifts_then_runs_out():
    plan = Plan()
    assert plan.replace(np.array([0.1, 0.2, 0.3])) == 0.1
    assert plan.shifted() == 0.2 and plan.shifted() == 0.3 and plan.shifted() is None


def _stop_distance_left(sup: Supervisor, gap: float, v: float, v_ahead: float, t_r: float) -> float:
    """The gap left when the robot ahead brakes at the ramp from now on and we, at speed
    ``v``, start our own brake ``t_r`` later: an independent check of the cap's formula."""
    a = sup.cfg.brake_decel_mps2
    return gap - (v * t_r + v * v / (2 * a)) + v_ahead * v_ahead / (2 * a)


@pytest.mark.parametrize("ahead, t_r", [("pmpc", 0.1), ("fallback", 0.4), ("brake", 0.4), ("absent", 0.4),
                                        ("unknown", 0.4)])
@pytest.mark.parametrize("gap, v_ahead", [(0.5, 0.7), (0.4, 0.3), (0.35, 0.0), (0.9, 0.0)])
def test_speed_cap_stops_just_above_the_hard_minimum(ahead, t_r, gap, v_ahead):
    sup = Supervisor(SupervisorConfig(hard_min_gap_m=0.3, cap_margin_m=0.02, reaction_s=0.1,
                                      blind_reaction_s=0.4))
    cap = sup.safe_speed(gap, v_ahead, ahead)
    assert cap is not None and cap > 0
    if ahead == "brake":   # it says it brakes: it may already stand, whatever its sensed speed
        v_ahead = 0.0
    assert _stop_distance_left(sup, gap, cap, v_ahead, t_r) == pytest.approx(0.32, abs=1e-9)
    assert _stop_distance_left(sup, gap, cap + 0.01, v_ahead, t_r) < 0.32


def test_speed_cap_is_tighter_behind_a_robot_off_the_plan_and_absent_for_the_leader():
    sup = Supervisor(SupervisorConfig(hard_min_gap_m=0.3))
    in_plan, off_plan = sup.safe_speed(0.5, 0.7, "pmpc"), sup.safe_speed(0.5, 0.7, "fallback")
    assert off_plan < 0.7 < in_plan            # at d_safe and 0.7 m/s: slow down behind it only
    assert sup.safe_speed(0.29, 0.0, "pmpc") == 0.0
    assert sup.safe_speed(None, 0.7, "pmpc") is None
    assert Supervisor(SupervisorConfig(), leader=True).safe_speed(0.5, 0.7, "pmpc") is None


@pytest.mark.parametrize("ahead", ["fallback", "brake", "absent", "unknown"])
def test_a_robot_ahead_off_the_plan_hands_over_to_fallback_and_back(ahead):
    sup = Supervisor(SupervisorConfig(ok_steps_to_return=1))
    feed(sup, [OK])
    assert sup.mode is Mode.PMPC
    assert sup.update(1.0, 0.5, 0.01, True, OK, ahead=ahead) is Mode.FALLBACK
    assert sup.transitions[-1].reason == f"robot ahead does not drive the plan ({ahead})"
    assert sup.update(1.1, 0.5, 0.01, True, OK, ahead="pmpc") is Mode.PMPC
    leader = Supervisor(SupervisorConfig(ok_steps_to_return=1), leader=True)
    feed(leader, [OK])
    assert leader.update(1.0, None, None, True, OK, ahead=ahead) is Mode.PMPC


def test_a_standing_robot_above_the_hard_minimum_leaves_the_brake():
    """Behind a standing robot at 0.31-0.34 m a follower stayed in brake for
    the rest of the run (the release margin wanted 0.35 m). Standing there is safe."""
    sup = Supervisor(SupervisorConfig(hard_min_gap_m=0.3, release_margin_m=0.05, ok_steps_to_return=1))
    feed(sup, [OK])
    assert sup.update(0.0, 0.29, 0.01, True, OK, speed_mps=0.3) is Mode.BRAKE
    assert sup.update(0.1, 0.32, 0.01, True, OK, speed_mps=0.3) is Mode.BRAKE   # moving: margin
    assert sup.update(0.2, 0.32, 0.01, True, OK, speed_mps=0.0) is not Mode.BRAKE  # standing: released
    assert sup.update(0.3, 0.29, 0.01, True, OK, speed_mps=0.0) is Mode.BRAKE   # the floor itself holds


def test_intent_says_brake_before_the_step_when_sensing_demands_it():
    sup = Supervisor(SupervisorConfig(hard_min_gap_m=0.3, ok_steps_to_return=1))
    feed(sup, [OK])
    assert sup.intent(0.5, 0.01, True, 0.0, 0.7) is Mode.PMPC
    assert sup.intent(0.5, 0.01, False, 0.0, 0.7) is Mode.BRAKE
    assert sup.intent(0.35, 0.01, True, 0.3, 0.7) is Mode.BRAKE  # worst case below the floor
    assert sup.mode is Mode.PMPC                                 # intent changes nothing


def test_command_shaper_holds_a_cap_reached_at_the_ramp():
    sh = CommandShaper(dt=0.1, max_speed=1.0, ramp=1.5)
    sh.reset(0.7)
    assert sh.from_accel(0.5, 0.7, cap=0.8) == pytest.approx(0.75)   # cap not binding
    assert sh.from_accel(0.5, 0.75, cap=0.5) == pytest.approx(0.6)   # ramps down toward the cap
    assert sh.toward(0.9, 0.6, cap=0.5) == pytest.approx(0.5)        # ... and holds it
    assert sh.toward(0.3, 0.5, cap=0.5) == pytest.approx(0.35)       # a lower target still ramps


def test_a_mission_end_ramps_the_set_point_to_a_stop():
    from onboard.runtime import leader_speed_cap, mission_end

    prof = mission_end(lambda t: 0.65, t_end=10.0, decel=0.5)
    assert prof(9.9) == 0.65 and prof(10.0) == 0.65
    assert prof(11.0) == pytest.approx(0.15) and prof(11.3) == 0.0 and prof(50.0) == 0.0
    # a scenario's own stop before the end is kept (never above the original profile)
    braking = mission_end(lambda t: 0.65 if t < 10.5 else 0.0, t_end=10.0, decel=0.5)
    assert braking(10.6) == 0.0
    cap = leader_speed_cap(prof, 0.65, 0.7)
    assert cap(5.0) == pytest.approx(0.7) and cap(11.0) == pytest.approx(0.7 * 0.15 / 0.65) and cap(12.0) == 0.0


def test_the_pmpc_stacks_fallback_does_not_speed_into_a_slow_robot_ahead():
    """The soak's case: gap 0.52 m behind a leader at 0.38 m/s. AUTOTRAC alone asks ~0.74 m/s."""
    from types import SimpleNamespace

    from onboard.fallback import AutotracController

    sv = _service(leader=False)
    sv.fallback = AutotracController(0.65, 0.786, d_platoon=0.5, d_stop=0.35)
    close = SimpleNamespace(v=0.38, gap=0.52, v_ahead=0.38)
    assert sv.fallback.speed(0.52) > 0.7
    assert sv._fallback_target(close) == pytest.approx(0.40)
    far = SimpleNamespace(v=0.6, gap=0.85, v_ahead=0.65)   # fell behind: catch up as AUTOTRAC does
    assert sv._fallback_target(far) == pytest.approx(sv.fallback.speed(0.85))
    assert sv._fallback_target(SimpleNamespace(v=0.3, gap=0.35, v_ahead=0.0)) == 0.0
    baseline = _service(leader=False)
    baseline.cfg = replace(baseline.cfg, speed_cap=False)   # --controller baseline: the thesis's law
    baseline.fallback = sv.fallback
    assert baseline._fallback_target(close) == pytest.approx(sv.fallback.speed(0.52))


def test_one_short_interruption_returns_after_two_good_steps_a_flapping_link_after_five():
    sup = Supervisor(SupervisorConfig(ok_steps_to_return=5, quick_return_steps=2))
    feed(sup, [OK] * 6)
    assert sup.mode is Mode.PMPC
    # one degraded step at t = 2.0 s: back on the plan two good steps later
    modes = feed(sup, [DEG, OK, OK], t0=2.0)
    assert modes == [Mode.FALLBACK, Mode.FALLBACK, Mode.PMPC]
    # a second departure 3 s later is flapping: five good steps again
    modes = feed(sup, [DEG] + [OK] * 5, t0=5.0)
    assert modes == [Mode.FALLBACK] * 5 + [Mode.PMPC]
    # a long outage is not short: five good steps after it
    sup2 = Supervisor(SupervisorConfig(ok_steps_to_return=5, quick_return_steps=2))
    feed(sup2, [OK] * 6)
    modes = feed(sup2, [DOWN] * 15 + [OK] * 5, t0=2.0)
    assert modes[15:] == [Mode.FALLBACK] * 4 + [Mode.PMPC]


def test_a_step_late_in_a_later_round_counts_as_cut_one_late_in_its_first_as_late():
    from onboard.pmpc_client import _link_status
    from pmpc.wire.messages import StepResult

    def res(status, rounds):
        return StepResult(fleet_id="f", step=3, mu=(0.0,), rounds=rounds, status=status, reason="",
                          modes=("pmpc",))

    assert _link_status(res("late", 2)) is LinkStatus.OK
    assert _link_status(res("cut", 3)) is LinkStatus.OK
    assert _link_status(res("late", 0)) is LinkStatus.LATE
    assert _link_status(res("cut", 0)) is LinkStatus.LATE
    assert _link_status(res("degraded", 2)) is LinkStatus.DEGRADED


def test_a_robot_ahead_that_says_it_brakes_is_taken_as_standing_for_the_cap():
    sup = Supervisor(SupervisorConfig())
    moving = sup.safe_speed(0.58, 0.6, "fallback")
    braking = sup.safe_speed(0.58, 0.6, "brake")
    assert braking == pytest.approx(sup.safe_speed(0.58, 0.0, "fallback"))
    assert braking < 0.5 < moving
