"""Wheel drive like the ROSbot firmware's: per-side speed PID behind a set-point ramp.

The stock firmware (RosbotDrive) runs one PID per wheel at ``pid_rate_hz``
(100 Hz) toward a wheel-speed set-point that is itself slewed at
``ramp_mps2`` and capped at ``max_speed_mps``; the PID measures speed from
encoder tick differences, so it sees quantisation, not the true speed. We
keep that structure because the onboard stack's fusion and its tuning see
exactly these artefacts (a ramped response, tick-quantised speed).

The DC motor is a first-order lag from the PID's output (expressed as the
no-load surface speed that voltage would give, in m/s) to the wheel surface
speed, so the loop has the same kind of lag as the real one. The battery
scales the available voltage; sag under load is optional (``sag_ohm``).

Everything here is per side (left = FL+RL, right = FR+RR): the two wheels of
a side share one H-bridge command on a skid-steer base and turn together.
Pure state machine, no pymunk: the world couples wheel speed to the body.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["DriveParams", "SideDrive", "Drive", "Battery"]


@dataclass(frozen=True)
class DriveParams:
    """Motor-model constants; the defaults give a stiff loop like the firmware's.

    ``noload_mps`` is the surface speed at full battery voltage with no load;
    it must exceed ``max_speed_mps`` so the PID has headroom.
    """

    wheel_radius_m: float
    ticks_per_rev: float
    max_speed_mps: float
    ramp_mps2: float
    pid_rate_hz: float
    kp: float = 2.0
    ki: float = 12.0
    kff: float = 1.0
    tau_s: float = 0.03
    noload_mps: float = 1.4
    integral_limit: float = 0.5

    #: PID period (s) and surface distance of one encoder tick (m), derived.
    dt: float = field(init=False)
    m_per_tick: float = field(init=False)

    def __post_init__(self) -> None:
        # Hot-loop constants as plain attributes (properties cost a call per PID period).
        object.__setattr__(self, "dt", 1.0 / self.pid_rate_hz)
        object.__setattr__(self, "m_per_tick", 2.0 * math.pi * self.wheel_radius_m / self.ticks_per_rev)


@dataclass
class Battery:
    """Battery voltage: open-circuit minus optional sag proportional to load.

    ``load`` is the mean absolute PID output (0..1 of the no-load speed) of the
    drive; ``sag_ohm`` times a nominal 2 A at full load gives the drop.
    """

    v_nominal: float = 12.0
    v_open: float = 12.3
    sag_ohm: float = 0.0
    load: float = 0.0

    @property
    def voltage(self) -> float:
        """Terminal voltage under the current load."""
        return self.v_open - self.sag_ohm * 2.0 * self.load

    @property
    def scale(self) -> float:
        """Available drive fraction relative to nominal voltage."""
        return max(0.0, self.voltage / self.v_nominal)


@dataclass
class SideDrive:
    """One side's set-point ramp, PID and motor lag; integrates wheel angle.

    ``ticks`` is the integer encoder count the firmware would read; the PID
    measures speed from its change per period.
    """

    p: DriveParams
    target: float = 0.0
    setpoint: float = 0.0
    speed: float = 0.0
    angle: float = 0.0
    ticks: int = 0
    measured: float = 0.0
    integral: float = 0.0
    output: float = 0.0
    _alpha: float = field(init=False, default=0.0)

    def __post_init__(self) -> None:
        self._alpha = 1.0 - math.exp(-self.p.dt / self.p.tau_s)

    def command(self, speed_mps: float) -> None:
        """New wheel-speed target (m/s), capped like the firmware."""
        cap = self.p.max_speed_mps
        self.target = min(cap, max(-cap, float(speed_mps)))

    def preset(self, speed_mps: float) -> None:
        """Start already rolling at ``speed_mps`` (scenario start speeds)."""
        self.command(speed_mps)
        self.setpoint = self.speed = self.measured = self.target
        self.output = self.target
        self.integral = (self.target - self.p.kff * self.target) / self.p.ki if self.p.ki else 0.0

    def update(self, scale: float = 1.0) -> None:
        """One PID period: ramp the set-point, run the PID, move the motor, count ticks."""
        p = self.p
        dt = p.dt
        step = p.ramp_mps2 * dt
        diff = self.target - self.setpoint
        sp = self.setpoint + (step if diff > step else -step if diff < -step else diff)
        self.setpoint = sp
        err = sp - self.measured
        lim = p.integral_limit
        integ = self.integral + err * dt
        integ = lim if integ > lim else -lim if integ < -lim else integ
        self.integral = integ
        u = p.kff * sp + p.kp * err + p.ki * integ
        avail = p.noload_mps * scale
        u = avail if u > avail else -avail if u < -avail else u
        self.output = u
        self.speed += (u - self.speed) * self._alpha
        self._advance(self.speed * dt)

    def _advance(self, distance_m: float) -> None:
        p = self.p
        self.angle += distance_m / p.wheel_radius_m
        ticks = math.floor(self.angle * p.ticks_per_rev / (2.0 * math.pi))
        self.measured = (ticks - self.ticks) * p.m_per_tick / p.dt
        self.ticks = ticks

    @property
    def angle_measured(self) -> float:
        """Wheel angle (rad) as the firmware reports it: from the integer tick count."""
        return self.ticks * 2.0 * math.pi / self.p.ticks_per_rev


class Drive:
    """Both sides of a skid-steer base plus the battery; ``twist`` like cmd_vel."""

    def __init__(self, params: DriveParams, track_width_m: float, battery: Battery | None = None):
        self.params = params
        self.track = track_width_m
        self.left = SideDrive(params)
        self.right = SideDrive(params)
        self.battery = battery or Battery()

    def twist(self, linear_x: float, angular_z: float) -> None:
        """Split a body twist into side speeds (differential kinematics)."""
        half = angular_z * self.track / 2.0
        self.left.command(linear_x - half)
        self.right.command(linear_x + half)

    def preset(self, speed_mps: float) -> None:
        """Both sides already at ``speed_mps`` (no ramp), as a rolling start."""
        self.left.preset(speed_mps)
        self.right.preset(speed_mps)

    def update(self) -> None:
        """One PID period on both sides; load feeds the battery sag."""
        scale = self.battery.scale
        self.left.update(scale)
        self.right.update(scale)
        noload = self.params.noload_mps
        self.battery.load = (abs(self.left.output) + abs(self.right.output)) / (2.0 * noload)

    @property
    def surface_speed(self) -> float:
        """Mean wheel surface speed: what the tread pushes the body toward."""
        return 0.5 * (self.left.speed + self.right.speed)
