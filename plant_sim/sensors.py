"""VL53L0X-like distance sensors as ray casts from their mounts.

A time-of-flight sensor reports the nearest return within its field of view,
so one sensor is a fan of ``rays`` ray casts across ``fov_deg`` and the
reading is the shortest hit. Each ray is ``Space.segment_query_first`` from
the mount with a ``ShapeFilter`` of the robot's own group, so the sensor
never sees its own body. The reading then goes through the firmware's
conventions: ``-1`` on a failed read (probability ``fail_rate``),
``no_target_m`` (8.19 m, the VL53L0X out-of-range code / 1000) when nothing
is within ``max_m``, otherwise truth plus gaussian noise ``noise_m``.

``true_range`` is exposed separately so tests compare a reading against the
ray-cast truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymunk

__all__ = ["RangeMount", "RangeSensor", "READ_FAILED"]

READ_FAILED = -1.0


@dataclass(frozen=True)
class RangeMount:
    """Sensor pose in the body frame and its datasheet figures (SI, radians)."""

    x_m: float
    y_m: float
    yaw_rad: float
    min_m: float
    max_m: float
    fov_rad: float
    noise_m: float
    fail_rate: float
    no_target_m: float

    @classmethod
    def from_config(cls, cfg: Any) -> "RangeMount":
        """Build from a ``hw_config`` RangeSensorConfig (degrees -> radians)."""
        return cls(
            x_m=cfg.x_m, y_m=cfg.y_m, yaw_rad=math.radians(cfg.yaw_deg), min_m=cfg.min_m,
            max_m=cfg.max_m, fov_rad=math.radians(cfg.fov_deg), noise_m=cfg.noise_m,
            fail_rate=cfg.fail_rate, no_target_m=cfg.no_target_m,
        )


class RangeSensor:
    """One mounted sensor on one body; ``read(rng)`` gives the firmware's value."""

    def __init__(self, mount: RangeMount, body: pymunk.Body, shape_filter: pymunk.ShapeFilter,
                 rays: int = 3):
        self.mount = mount
        self.body = body
        self.filter = shape_filter
        if rays < 1:
            raise ValueError("a range sensor needs at least one ray")
        half = mount.fov_rad / 2.0
        if rays == 1:
            offsets = [0.0]
        else:
            offsets = [-half + i * (2 * half / (rays - 1)) for i in range(rays)]
        self._dirs = [(math.cos(mount.yaw_rad + o), math.sin(mount.yaw_rad + o)) for o in offsets]

    def true_range(self, space: pymunk.Space) -> float | None:
        """Shortest ray-cast hit within ``max_m`` (metres), or None when nothing is there."""
        m = self.mount
        origin = self.body.local_to_world((m.x_m, m.y_m))
        angle = self.body.angle
        ca, sa = math.cos(angle), math.sin(angle)
        best: float | None = None
        for dx, dy in self._dirs:
            wx, wy = ca * dx - sa * dy, sa * dx + ca * dy
            end = (origin.x + wx * m.max_m, origin.y + wy * m.max_m)
            hit = space.segment_query_first(origin, end, 0.0, self.filter)
            if hit is not None:
                d = hit.alpha * m.max_m
                if best is None or d < best:
                    best = d
        return best

    def read(self, space: pymunk.Space, rng: np.random.Generator) -> float:
        """One measurement with the firmware's conventions (see module docstring)."""
        m = self.mount
        # Draw both numbers every read so the random stream does not depend on the scene.
        fail = rng.random() < m.fail_rate
        noise = rng.normal(0.0, m.noise_m) if m.noise_m > 0 else 0.0
        if fail:
            return READ_FAILED
        truth = self.true_range(space)
        if truth is None:
            return m.no_target_m
        return max(0.0, truth + noise)
