"""Sensor fusion against a synthetic truth: quantised encoders, noisy range sensors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.fusion import Fusion, FusionConfig, RangeMount, range_to_gap

MOUNT_L = RangeMount(x_m=0.0926, y_m=0.05, yaw_deg=12.5, fov_deg=25.0, min_m=0.03, max_m=0.9, noise_m=0.005)
MOUNT_R = RangeMount(x_m=0.0926, y_m=-0.05, yaw_deg=-12.5, fov_deg=25.0, min_m=0.03, max_m=0.9, noise_m=0.005)
TICKS = 1632.7
RADIUS = 0.0425
FRONT = 0.10


def cfg(leader=False):
    return FusionConfig(wheel_radius_m=RADIUS, ticks_per_rev=TICKS, front_x_m=FRONT,
                        mounts={"fl": MOUNT_L, "fr": MOUNT_R}, leader=leader)


def truth(seconds=20.0, dt=0.001, seed=0):
    """Own and ahead speed profiles with accelerations within the firmware's ramp."""
    t = np.arange(0, seconds, dt)
    v = 0.6 + 0.15 * np.sin(2 * np.pi * t / 6.0)
    v_ahead = 0.6 + 0.1 * np.sin(2 * np.pi * t / 4.0 + 1.0)
    p = np.cumsum(v) * dt
    gap = 0.5 + np.cumsum(v_ahead - v) * dt
    a = np.gradient(v, dt)
    return t, p, v, gap, a


def run(fail_rate=0.0, seed=1):
    rng = np.random.default_rng(seed)
    t, p, v, gap, a = truth()
    f = Fusion(cfg(), t0=0.0, v0=v[0], gap0=None)
    rad_per_tick = 2 * math.pi / TICKS
    est_v, est_gap, fd_v, raw_gap, true_v, true_gap = [], [], [], [], [], []
    last_angle, last_t = 0.0, 0.0
    for k in range(0, len(t), 5):  # 200 Hz loop in truth time
        tk = t[k]
        ms = round(tk * 1000)
        if ms % 100 == 0:  # control tick: commanded accel = true accel (perfect plan)
            f.set_command(a[k])
        if ms % 50 == 0:  # joint_states 20 Hz, quantised angles
            angle = math.floor(p[k] / RADIUS / rad_per_tick) * rad_per_tick
            f.update_wheels(tk, [angle] * 4)
            if tk > 0:
                fd_v.append((angle - last_angle) * RADIUS / (tk - last_t))
                e = f.estimate()
                est_v.append(e.v)
                true_v.append(v[k])
            last_angle, last_t = angle, tk
        if ms % 100 == 50:  # range 10 Hz
            for name, m in (("fl", MOUNT_L), ("fr", MOUNT_R)):
                r = (gap[k] + FRONT - m.x_m) + rng.normal(0, m.noise_m)
                if rng.random() < fail_rate:
                    r = -1.0
                f.update_range(tk, name, r)
                if name == "fl" and r > 0:
                    raw_gap.append((range_to_gap(r, m, FRONT), gap[k]))
            e = f.estimate()
            est_gap.append((e.gap, gap[k]))
    skip = 20
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    return {
        "speed_rms": rms(np.array(est_v[skip:]) - np.array(true_v[skip:])),
        "fd_speed_rms": rms(np.array(fd_v[skip:]) - np.array(true_v[skip:])),
        "gap_rms": rms([e - g for e, g in est_gap[skip:]]),
        "raw_gap_rms": rms([e - g for e, g in raw_gap[skip:]]),
        "fusion": f,
    }


def test_geometry_correction():
    # the cone edge of a +-12.5 deg sensor with a 25 deg cone points straight ahead
    assert range_to_gap(0.5, MOUNT_L, FRONT) == pytest.approx(0.5 - (FRONT - 0.0926))
    tilted = RangeMount(0.0926, 0.05, 30.0, 20.0, 0.03, 0.9, 0.005)
    assert range_to_gap(0.5, tilted, FRONT) == pytest.approx(0.5 * math.cos(math.radians(20.0)) - 0.0074)


def test_speed_and_gap_beat_the_raw_signals():
    r = run()
    assert r["speed_rms"] <= 0.5 * r["fd_speed_rms"]
    assert r["gap_rms"] <= 0.7 * r["raw_gap_rms"]


def test_bounded_with_20_percent_failed_reads():
    nominal, degraded = run(), run(fail_rate=0.2, seed=2)
    assert degraded["gap_rms"] <= 2 * nominal["gap_rms"]
    assert degraded["speed_rms"] <= 2 * nominal["speed_rms"]
    health = degraded["fusion"].health["fl"]
    assert health.rejected > 0 and health.accepted > health.rejected


@pytest.mark.parametrize("reading, reason", [(-1.0, "failed read"), (8.19, "no target"),
                                             (0.01, "out of range"), (0.95, "out of range"),
                                             (float("nan"), "not a number")])
def test_bad_readings_are_rejected_not_averaged(reading, reason):
    f = Fusion(cfg(), t0=0.0, v0=0.5, gap0=0.5)
    before = f.estimate().gap
    assert f.update_range(0.0, "fl", reading) is False
    assert f.health["fl"].last_reason == reason
    assert f.estimate().gap == pytest.approx(before)


def test_outlier_gated():
    f = Fusion(cfg(), t0=0.0, v0=0.5, gap0=0.5)
    for k in range(1, 10):
        f.update_range(0.1 * k, "fl", 0.5074)
    assert f.update_range(1.0, "fl", 0.2074) is False  # a 30 cm jump in 0.1 s
    assert f.health["fl"].last_reason == "outlier"
    assert f.estimate().gap == pytest.approx(0.5, abs=0.02)


def test_sensor_that_keeps_failing_is_reported_and_sensing_lost():
    f = Fusion(cfg(), t0=0.0, v0=0.5, gap0=0.5)
    for k in range(1, 11):
        f.update_range(0.1 * k, "fl", -1.0)
        f.update_range(0.1 * k, "fr", -1.0)
    assert set(f.failing_sensors()) == {"fl", "fr"}
    assert f.estimate().sensing_ok is False


def test_leader_needs_only_its_speed():
    f = Fusion(cfg(leader=True), t0=0.0, v0=0.0)
    for k in range(1, 41):  # constant 0.5 m/s
        f.update_wheels(0.05 * k, [0.5 * 0.05 * k / RADIUS] * 4)
    e = f.estimate()
    assert e.gap is None and e.sensing_ok
    assert e.v == pytest.approx(0.5, abs=0.02)


def test_covariance_stays_symmetric_positive():
    r = run(fail_rate=0.2, seed=5)
    P = r["fusion"].P
    assert np.allclose(P, P.T) and np.all(np.linalg.eigvalsh(P) > 0)


def test_no_target_is_a_clear_road_when_the_robot_ahead_may_be_out_of_range():
    """A follower that fell behind sees its robot ahead leave the 0.9 m range."""
    f = Fusion(cfg(), t0=0.0, v0=0.0, gap0=0.5)
    for k in range(1, 9):  # standing still; the robot ahead pulls away at 0.5 m/s
        f.update_range(0.1 * k, "fl", 0.5 + 0.05 * k + (FRONT - MOUNT_L.x_m))
    for k in range(9, 20):  # ... and leaves the range
        f.update_range(0.1 * k, "fl", 8.19)
        f.update_range(0.1 * k, "fr", 8.19)
    e = f.estimate()
    assert e.sensing_ok and f.failing_sensors() == []
    reach = range_to_gap(MOUNT_L.max_m, MOUNT_L, FRONT)
    assert e.gap >= reach - 0.05 and e.std_gap < 0.08


def test_no_target_contradicting_a_close_robot_is_rejected():
    f = Fusion(cfg(), t0=0.0, v0=0.5, gap0=0.5)
    for k in range(1, 40):  # four seconds of a sensor pair stuck at "no target"
        f.update_range(0.1 * k, "fl", 8.19)
        f.update_range(0.1 * k, "fr", 8.19)
    assert f.health["fl"].last_reason == "no target"
    assert f.estimate().sensing_ok is False  # the supervisor brakes


def _closing_error(outliers_to_reset: int) -> float:
    from dataclasses import replace

    f = Fusion(replace(cfg(), outliers_to_reset=outliers_to_reset), t0=0.0, v0=0.8, gap0=0.5)
    for k in range(1, 6):
        f.update_wheels(0.1 * k, [0.8 * 0.1 * k / RADIUS] * 4)
        f.update_range(0.1 * k, "fl", 0.5 + (FRONT - MOUNT_L.x_m))
    gap = 0.5
    for k in range(6, 11):  # the robot ahead brakes hard: the gap closes at 0.6 m/s at once
        t, gap = 0.1 * k, gap - 0.06
        f.update_wheels(t, [0.8 * t / RADIUS] * 4)
        f.update_range(t, "fl", gap + (FRONT - MOUNT_L.x_m))
        f.update_range(t, "fr", gap + (FRONT - MOUNT_R.x_m))
    return abs(f.estimate().gap - gap)


def test_a_gap_closing_faster_than_the_model_is_not_locked_out():
    """Valid readings the gate keeps rejecting re-anchor the estimate (soak run: 0.33 vs 0.10 m)."""
    assert _closing_error(outliers_to_reset=3) < 0.01
    assert _closing_error(outliers_to_reset=10**6) > 0.2  # without re-anchoring the filter lags


def test_a_stack_started_with_nothing_in_range_sees_a_clear_road():
    """A stack (re)started while the robot ahead is beyond the 0.9 m range has no belief
    that "no target" could contradict: it is the observation "gap >= reach" (the fault
    tests' restarted r3 otherwise kept its 0.5 m prior and braked for good)."""
    f = Fusion(cfg(), t0=0.0, v0=0.0, gap0=None)
    for k in range(1, 5):
        f.update_range(0.1 * k, "fl", 8.19)
        f.update_range(0.1 * k, "fr", 8.19)
    e = f.estimate()
    reach = range_to_gap(MOUNT_L.max_m, MOUNT_L, FRONT)
    assert e.sensing_ok and e.gap >= reach - 0.01 and e.std_gap < 0.08
    # the robot ahead comes into range at 0.6 m: the estimate follows (re-anchored)
    for k in range(5, 12):
        f.update_range(0.1 * k, "fl", 0.6 + (FRONT - MOUNT_L.x_m))
        f.update_range(0.1 * k, "fr", 0.6 + (FRONT - MOUNT_R.x_m))
    assert abs(f.estimate().gap - 0.6) < 0.02



def test_a_robot_ahead_leaving_the_range_is_far_not_lost():
    """Found in the real-time demos: a standing follower whose robot ahead drove off from
    0.80 m saw one reading gated out and then "no target"; it froze its gap at 0.80 m, lost
    its sensing and braked while the true gap grew to 2.5 m. Beyond the reach it is "far"."""
    f = Fusion(cfg(), t0=0.0, v0=0.0, gap0=0.80)
    reach = range_to_gap(MOUNT_L.max_m, MOUNT_L, FRONT)
    for ms in range(0, 3001, 50):
        t = ms / 1000.0
        f.update_wheels(t, [0.0] * 4)
        if ms % 100 == 0:
            gap = 0.80 + 0.65 * t
            r = gap + FRONT - MOUNT_L.x_m
            for name in ("fl", "fr"):
                f.update_range(t, name, r if r <= MOUNT_L.max_m else 8.19)
            est = f.estimate()
            assert est.sensing_ok, (t, gap, est)
            if gap > reach + 0.1:   # far: at the reach, the one thing known, never more
                assert abs(est.gap - reach) < 0.03 and est.std_gap < 0.08, (t, gap, est)
