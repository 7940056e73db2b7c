"""The physical world: one pymunk space with the robots on a straight lane.

Why it is built this way:

- One ``pymunk.Space``, a fixed 1 ms physics step, a single thread and a
  numpy ``Generator`` per robot seeded from ``SeedSequence(seed)``: the same
  seed and the same commands give the same trajectory bit for bit.
- Time is an integer count of milliseconds, so periods and message
  schedules never drift through float rounding.
- The lane is the x axis, robots face +x, the leader (index 0) is in front.
  Bodies have infinite moment (they stay aligned with the lane).
- Wheel-ground contact follows pymunk's top-down-friction idiom: each robot
  has a kinematic "tread" body moving at the wheels' surface speed, tied to
  the robot by a ``PivotJoint`` with ``max_bias = 0`` (it only removes
  relative velocity) and ``max_force = mass * traction_accel_mps2`` (the
  traction limit). Wheels can thus slip: pushed robots slide, a robot held
  by a wall spins its wheels and its encoders keep counting, as on the floor.
- The drive model (:mod:`plant_sim.motor`) runs at ``pid_rate_hz`` and holds
  the tread speed between its updates, like the firmware's PWM output.
- Robot-robot and robot-wall contacts are recorded by ``Space.on_collision``
  (pymunk 7) ``begin`` callbacks with time, robots and closing speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import pymunk

from plant_sim.motor import Battery, Drive, DriveParams
from plant_sim.sensors import RangeMount, RangeSensor

__all__ = ["PHYSICS_DT_MS", "Collision", "SimRobot", "World", "SENSOR_ORDER"]

PHYSICS_DT_MS = 1
COLLISION_ROBOT = 1
COLLISION_WALL = 2
SENSOR_ORDER = ("fl", "fr", "rl", "rr")
WALL_NAME = "wall"


@dataclass(frozen=True)
class Collision:
    """A contact that began: when, between whom, and how fast they closed (m/s)."""

    t_s: float
    a: str
    b: str
    rel_speed_mps: float


class SimRobot:
    """One robot: body, footprint, tread constraint, drive, sensors, random stream."""

    def __init__(self, index: int, name: str, cfg: Any, x_m: float, speed_mps: float,
                 rng: np.random.Generator, rays: int, sag_ohm: float = 0.0):
        self.index = index
        self.name = name
        self.cfg = cfg
        self.rng = rng
        self.length = float(cfg.body_length_m)
        self.body = pymunk.Body(float(cfg.mass_kg), math.inf)
        self.body.position = (x_m, 0.0)
        self.body.velocity = (speed_mps, 0.0)
        self.filter = pymunk.ShapeFilter(group=index + 1)
        self.shape = pymunk.Poly.create_box(self.body, (cfg.body_length_m, cfg.body_width_m))
        self.shape.filter = self.filter
        self.shape.collision_type = COLLISION_ROBOT
        self.shape.friction = 0.0
        self.shape.elasticity = 0.2
        self.tread = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.tread.position = (x_m, 0.0)
        self.tread.velocity = (speed_mps, 0.0)
        self.joint = pymunk.PivotJoint(self.tread, self.body, (0.0, 0.0), (0.0, 0.0))
        self.joint.max_bias = 0.0
        self.joint.max_force = float(cfg.mass_kg) * float(cfg.traction_accel_mps2)
        self.joint.collide_bodies = False
        self.drive = Drive(_drive_params(cfg), float(cfg.track_width_m), Battery(sag_ohm=sag_ohm))
        self.drive.preset(speed_mps)
        self.sensors = {key: RangeSensor(RangeMount.from_config(cfg.range_sensors[key]),
                                         self.body, self.filter, rays)
                        for key in SENSOR_ORDER if key in cfg.range_sensors}

    def add_to(self, space: pymunk.Space) -> None:
        """Put body, shape, tread and joint into the space."""
        space.add(self.body, self.shape, self.tread, self.joint)

    def update_drive(self) -> None:
        """One PID period; the tread then moves at the new wheel surface speed."""
        self.drive.update()
        self.tread.velocity = (self.drive.surface_speed, 0.0)

    @property
    def x(self) -> float:
        """Centre position along the lane (m)."""
        return float(self.body.position.x)

    @property
    def speed(self) -> float:
        """True speed along the lane (m/s)."""
        return float(self.body.velocity.x)

    @property
    def front_x(self) -> float:
        return self.x + self.length / 2.0

    @property
    def rear_x(self) -> float:
        return self.x - self.length / 2.0


def _drive_params(cfg: Any) -> DriveParams:
    return DriveParams(
        wheel_radius_m=float(cfg.wheel_diameter_m) / 2.0,
        ticks_per_rev=float(cfg.encoder_ticks_per_rev),
        max_speed_mps=float(cfg.max_speed_mps),
        ramp_mps2=float(cfg.ramp_mps2),
        pid_rate_hz=float(cfg.pid_rate_hz),
    )


def lane_positions(length_m: float, gaps_m: Sequence[float], leader_x: float = 0.0) -> list[float]:
    """Centre x of each robot: the leader at ``leader_x``, each next one ``gap`` behind.

    A gap is bumper to bumper: robot i-1's rear to robot i's front.
    """
    xs = [leader_x]
    for gap in gaps_m:
        xs.append(xs[-1] - length_m - float(gap))
    return xs


class World:
    """The space, the robots and the integer-millisecond clock of the physics."""

    def __init__(self, robot_cfg: Any, names: Sequence[str], gaps_m: Sequence[float],
                 speeds_mps: Sequence[float], seed: int = 0, rays: int = 3,
                 sag_ohm: float = 0.0):
        if len(gaps_m) != len(names) - 1 or len(speeds_mps) != len(names):
            raise ValueError("need len(names)-1 gaps and len(names) start speeds")
        pid_period_ms = 1000.0 / float(robot_cfg.pid_rate_hz)
        if abs(pid_period_ms - round(pid_period_ms)) > 1e-9 or round(pid_period_ms) < 1:
            raise ValueError("pid_rate_hz must divide 1000 (whole-millisecond PID period)")
        self.pid_period_ms = int(round(pid_period_ms))
        self.space = pymunk.Space()
        self.space.iterations = 10
        self.time_ms = 0
        self.collisions: list[Collision] = []
        self._wall_count = 0
        streams = np.random.SeedSequence(seed).spawn(len(names))
        xs = lane_positions(float(robot_cfg.body_length_m), gaps_m)
        self.robots = [SimRobot(i, n, robot_cfg, xs[i], float(speeds_mps[i]),
                                np.random.default_rng(streams[i]), rays, sag_ohm)
                       for i, n in enumerate(names)]
        for r in self.robots:
            r.add_to(self.space)
        self._by_shape = {r.shape: r.name for r in self.robots}
        self.space.on_collision(COLLISION_ROBOT, COLLISION_ROBOT, begin=self._on_begin)
        self.space.on_collision(COLLISION_ROBOT, COLLISION_WALL, begin=self._on_begin)

    @property
    def time_s(self) -> float:
        return self.time_ms / 1000.0

    def add_wall(self, x_m: float, half_width_m: float = 1.0) -> pymunk.Segment:
        """A static wall across the lane at ``x_m`` (a thin segment along y)."""
        seg = pymunk.Segment(self.space.static_body, (x_m, -half_width_m), (x_m, half_width_m), 0.0)
        seg.collision_type = COLLISION_WALL
        seg.elasticity = 0.0
        seg.friction = 0.0
        self.space.add(seg)
        self._by_shape[seg] = WALL_NAME
        self._wall_count += 1
        return seg

    def _on_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        sa, sb = arbiter.shapes
        va, vb = sa.body.velocity, sb.body.velocity
        n = arbiter.normal
        rel = abs((va.x - vb.x) * n.x + (va.y - vb.y) * n.y)
        a, b = self._by_shape.get(sa, "?"), self._by_shape.get(sb, "?")
        self.collisions.append(Collision(self.time_s, a, b, rel))

    def pid_tick(self) -> None:
        """One firmware PID period: update every drive, then step physics 1 ms at a time."""
        for r in self.robots:
            r.update_drive()
        step = PHYSICS_DT_MS / 1000.0
        for _ in range(self.pid_period_ms // PHYSICS_DT_MS):
            self.space.step(step)
            self.time_ms += PHYSICS_DT_MS

    def gaps(self) -> list[float]:
        """True bumper-to-bumper gaps: robot i-1's rear minus robot i's front (len V-1)."""
        rs = self.robots
        return [rs[i - 1].rear_x - rs[i].front_x for i in range(1, len(rs))]
