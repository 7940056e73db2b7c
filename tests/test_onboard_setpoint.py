"""A follower's speed set-point (``follow_margin_mps``): its own speed plus the margin."""

from __future__ import annotations

import pytest

from onboard.fusion import Estimate
from onboard.service import OnboardService, ServiceConfig

V_FOLLOW = 0.78625


def _service(margin, leader=False, setpoint=lambda t: V_FOLLOW):
    cfg = ServiceConfig(dt=0.1, max_speed=1.0, ramp=1.5, follow_margin=margin, follow_within_m=1.0)
    return OnboardService(cfg, None, None, None, None, None, None, setpoint, leader)


def _est(v=0.6, gap=0.55, sensing_ok=True):
    return Estimate(t=0.0, p=0.0, v=v, gap=gap, v_ahead=0.9, std_v=0.001, std_gap=0.003, sensing_ok=sensing_ok)


def test_own_speed_plus_margin_never_above_v_follow():
    svc = _service(0.1)
    assert svc.v_set(_est(v=0.6), 0.0) == pytest.approx(0.7)        # not the robot ahead's 0.9
    assert svc.v_set(_est(v=0.75), 0.0) == V_FOLLOW
    assert svc.v_set(_est(v=-0.02), 0.0) == pytest.approx(0.1)


def test_provisioned_setpoint_without_the_option_far_behind_or_blind():
    assert _service(None).v_set(_est(), 0.0) == V_FOLLOW              # the thesis
    assert _service(0.1).v_set(_est(gap=1.2), 0.0) == V_FOLLOW         # catch up first
    assert _service(0.1).v_set(_est(sensing_ok=False), 0.0) == V_FOLLOW
    assert _service(0.1).v_set(_est(gap=None), 0.0) == V_FOLLOW


def test_the_leader_follows_its_mission():
    svc = _service(0.1, leader=True, setpoint=lambda t: 0.55 + t)
    assert svc.v_set(_est(v=0.3, gap=None), 0.1) == pytest.approx(0.65)
