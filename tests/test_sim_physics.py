"""Physics of the plant simulator against the ROSbot's figures and hand geometry."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import hw_config
from plant_sim.firmware import Firmware
from plant_sim.runner import SimOptions, Simulator
from plant_sim.sensors import READ_FAILED
from plant_sim.trace import load_trace
from plant_sim.world import World


@pytest.fixture(scope="module")
def robot():
    return hw_config.load_robot(hw_config.bundled("robots/rosbot2.yaml"))


def run(world: World, seconds: float) -> None:
    for _ in range(round(seconds * 1000 / world.pid_period_ms)):
        world.pid_tick()


def test_commanded_toward_wall_stops_with_range_reading_at_truth(robot):
    world = World(robot, ["r1"], [], [0.0], seed=3)
    wall_x = 0.8
    world.add_wall(wall_x)
    r = world.robots[0]
    r.drive.twist(0.4, 0.0)
    run(world, 4.0)
    # It has stopped against the wall (front touching it) while the wheels still turn (slip).
    assert abs(r.speed) < 1e-3
    assert r.front_x == pytest.approx(wall_x, abs=2e-3)
    ticks = r.drive.left.ticks
    run(world, 0.5)
    assert r.drive.left.ticks > ticks + 100
    # Truth by hand: the fl cone spans yaw 12.5 +- 12.5 deg, so its shortest ray is straight
    # ahead: wall x minus the mount's x.
    mount = robot.range_sensors["fl"]
    truth = wall_x - (r.x + mount.x_m)
    sensor = r.sensors["fl"]
    assert sensor.true_range(world.space) == pytest.approx(truth, abs=1e-3)
    readings = [sensor.read(world.space, r.rng) for _ in range(20)]
    assert abs(np.mean(readings) - truth) < 0.01
    assert abs(readings[0] - truth) < 0.01 + 3 * mount.noise_m
    assert np.std(readings) == pytest.approx(mount.noise_m, rel=0.6)


def test_range_conventions_no_target_and_failed_reads(robot):
    sensors = {k: dataclasses.replace(v, fail_rate=1.0) if k == "fr" else v
               for k, v in robot.range_sensors.items()}
    cfg = dataclasses.replace(robot, range_sensors=sensors)
    world = World(cfg, ["r1"], [], [0.0], seed=0)
    r = world.robots[0]
    assert r.sensors["fl"].read(world.space, r.rng) == pytest.approx(8.19)
    assert r.sensors["fr"].read(world.space, r.rng) == READ_FAILED
    # A wall beyond max range (0.9 m from the mount) is not seen.
    world.add_wall(r.x + 0.0926 + 0.95)
    assert r.sensors["fl"].true_range(world.space) is None
    world.add_wall(r.x + 0.0926 + 0.5)
    assert r.sensors["fl"].true_range(world.space) == pytest.approx(0.5, abs=1e-6)


def test_speed_ramp_and_cap(robot):
    world = World(robot, ["r1"], [], [0.0])
    r = world.robots[0]
    r.drive.twist(2.0, 0.0)  # above the 1.0 m/s cap
    samples = []
    for _ in range(200):
        world.pid_tick()
        samples.append((world.time_s, r.speed))
    t, v = np.array(samples).T
    # The ramp: 1.5 m/s^2 while accelerating (slope fitted between 0.2 and 0.5 s).
    sel = (t >= 0.2) & (t <= 0.5)
    assert np.polyfit(t[sel], v[sel], 1)[0] == pytest.approx(robot.ramp_mps2, rel=0.05)
    # The cap: the set-point stops at 1.0 m/s; the speed loop overshoots it by < 3 %.
    assert r.drive.left.setpoint == pytest.approx(robot.max_speed_mps)
    assert v.max() <= robot.max_speed_mps * 1.03
    assert v[t >= 1.5].mean() == pytest.approx(robot.max_speed_mps, rel=0.01)


def test_traction_limits_acceleration(robot):
    cfg = dataclasses.replace(robot, traction_accel_mps2=0.5, ramp_mps2=3.0)
    world = World(cfg, ["r1"], [], [0.0])
    r = world.robots[0]
    r.drive.twist(0.8, 0.0)
    run(world, 0.4)
    # Wheels ramp at 3 m/s^2 but the body can only gain 0.5 m/s^2 (it slips).
    assert r.speed == pytest.approx(0.5 * 0.4, rel=0.05)
    assert r.drive.surface_speed > 0.7


def test_collision_recorded_with_relative_speed(robot):
    world = World(robot, ["r1", "r2"], [0.1], [0.0, 0.5], seed=0)
    world.robots[0].drive.twist(0.0, 0.0)
    world.robots[1].drive.twist(0.5, 0.0)
    run(world, 0.5)
    assert len(world.collisions) >= 1
    c = world.collisions[0]
    assert {c.a, c.b} == {"r1", "r2"}
    assert c.t_s == pytest.approx(0.1 / 0.5, abs=0.02)
    assert c.rel_speed_mps == pytest.approx(0.5, abs=0.03)


def test_gaps_are_bumper_to_bumper(robot):
    world = World(robot, ["r1", "r2", "r3"], [0.65, 0.75], [0.0, 0.0, 0.0])
    assert world.gaps() == pytest.approx([0.65, 0.75])
    x = [r.x for r in world.robots]
    assert x[0] - x[1] == pytest.approx(0.65 + robot.body_length_m)


def test_odometry_pose_follows_encoders(robot):
    world = World(robot, ["r1"], [], [0.0])
    fw = Firmware(world.robots[0], world, joint_states_on=True)
    fw.cmd_vel(0, 0.3, 0.0)
    poses = []
    for _ in range(150):
        world.pid_tick()
        poses += [m for k, m in fw.tick(world.time_ms) if k == "pose"]
    assert len(poses) == 1.5 * 20
    assert poses[-1].pose.position.x == pytest.approx(world.robots[0].x, abs=2e-3)
    assert poses[-1].header.stamp.secs == 1 and poses[-1].header.stamp.nsecs == 500_000_000


def _trace_run(robot, tmp_path, name: str, seed: int) -> list[str]:
    path = tmp_path / f"{name}.jsonl"
    opt = SimOptions(use_ptys=False, trace_path=path, seed=seed)
    with Simulator(robot, ["r1", "r2"], [0.3], [0.3, 0.5], 3.0, options=opt) as sim:
        while not sim.done:  # a host's commands, re-sent every period (else the watchdog stops them)
            sim.firmwares[0].cmd_vel(sim.world.time_ms, 0.3, 0.0)
            sim.firmwares[1].cmd_vel(sim.world.time_ms, 0.5, 0.0)
            sim.run_period()
    lines = path.read_text().splitlines()
    assert '"kind":"end"' in lines[-1]
    return lines[:-1]


def test_same_seed_same_trace_and_loader(robot, tmp_path):
    a = _trace_run(robot, tmp_path, "a", seed=7)
    b = _trace_run(robot, tmp_path, "b", seed=7)
    c = _trace_run(robot, tmp_path, "c", seed=8)
    assert a == b
    assert a != c  # sensor noise differs
    tr = load_trace(tmp_path / "a.jsonl")
    assert tr.robots == ["r1", "r2"] and tr.header["seed"] == 7
    assert tr.x.shape == (300, 2) and tr.gap.shape == (300, 1)
    assert tr.t[-1] == pytest.approx(3.0)
    assert tr.gap[0, 0] == pytest.approx(0.3 - 0.2 * 0.01, abs=0.001)  # r2 closes at 0.2 m/s
    assert tr.collisions and {tr.collisions[0]["a"], tr.collisions[0]["b"]} == {"r1", "r2"}
    assert len(tr.ranges) == 2 * 30
    assert tr.end is not None


def test_load_trace_rejects_other_files(tmp_path):
    p = tmp_path / "x.jsonl"
    p.write_text('{"kind":"header","format":"other"}\n')
    with pytest.raises(ValueError):
        load_trace(p)
    p.write_text("not json\n")
    with pytest.raises(ValueError):
        load_trace(p)


def test_script_leader_follows_profile(robot):
    fleet = hw_config.load_fleet(hw_config.bundled("fleets/platoon2-robot.yaml"))
    scen = hw_config.load_scenario(hw_config.bundled("scenarios/brake.yaml"))
    from plant_sim.runner import from_configs
    opt = SimOptions(use_ptys=False, script_leader=True)
    with from_configs(fleet, scen, opt) as sim:
        # No host is expected for a scripted leader; r2's host would be. Drive r2 by hand.
        speeds = []
        while not sim.done:
            sim.firmwares[1].cmd_vel(sim.world.time_ms, 0.0, 0.0)
            sim.run_period()
            speeds.append((sim.world.time_s, sim.world.robots[0].speed))
        t, v = np.array(speeds).T
        sp = np.array([scen.leader.setpoint(x) for x in t])
        cruise = (t > 1.0) & (t < scen.leader.brake_at_s)
        # Cruise at the profile's speed, brake to a stop after brake_at_s (one period of lag).
        assert np.max(np.abs(v[cruise] - sp[cruise])) < 0.02
        assert np.max(np.abs(v - sp)[t > 1.0]) < 0.2
        stopped = t > scen.leader.brake_at_s + 1.0
        assert np.all(np.abs(v[stopped]) < 0.02)
        assert math.isclose(v[-1], 0.0, abs_tol=0.01)
