"""Validated configuration as frozen dataclasses, in SI units.

Field names are a shared contract (see the team brief): the simulator, the
onboard package and the provisioning tool read them directly. Instances come
from :mod:`hw_config.loader`, which has already checked every value, so the
classes themselves stay plain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hw_config.cpu import CpuProfile

__all__ = [
    "RangeSensorConfig",
    "RobotConfig",
    "ControllerConfig",
    "RobotParams",
    "ROBOT_PARAM_KEYS",
    "FleetConfig",
    "TramSegment",
    "LeaderProfile",
    "ScenarioConfig",
    "LEADER_KINDS",
]

LEADER_KINDS = ("constant", "brake", "sinusoid", "tram")


@dataclass(frozen=True)
class RangeSensorConfig:
    """One VL53L0X time-of-flight sensor: mount pose in the robot frame and reading model."""

    x_m: float
    y_m: float
    yaw_deg: float
    min_m: float
    max_m: float
    fov_deg: float
    noise_m: float
    fail_rate: float
    no_target_m: float


@dataclass(frozen=True)
class RobotConfig:
    """Physical and firmware facts of one robot type (what plant_sim emulates, what onboard expects)."""

    name: str
    mass_kg: float
    body_length_m: float
    body_width_m: float
    wheel_diameter_m: float
    track_width_m: float
    encoder_ticks_per_rev: float
    max_speed_mps: float
    ramp_mps2: float
    pid_rate_hz: float
    traction_accel_mps2: float
    watchdog_s: float
    serial_device: str
    serial_baud: int
    joint_states_default_on: bool
    rates_hz: dict[str, float]
    range_sensors: dict[str, RangeSensorConfig]
    #: Which CORE2 firmware build the board runs (``"0.13"``: v0.13.1, ``"2019-06"``: v0.1.0 of
    #: June 2019, ``"0.9"``: v0.9.2, every name slashed); plant_sim emulates what it announces and does.
    firmware: str = "0.13"
    #: The robot's own computer (:mod:`hw_config.cpu`); without a ``cpu:`` entry, the host itself.
    cpu: "CpuProfile | None" = None


@dataclass(frozen=True)
class ControllerConfig:
    """Platoon MPC parameters (thesis chapter 5), already at the fleet's scale."""

    horizon: int
    dt_s: float
    q_lead: float
    q_follow: float
    r: float
    v_lead: float
    v_follow: float
    v_platoon: float
    d_safe_m: float
    delta: float
    #: Time headway of the coupling constraint: a follower keeps ``d_safe_m + headway_s * v``
    #: (0: the thesis's constant spacing). See ``pmpc.control.qp.PlatoonParams.headway``.
    headway_s: float = 0.0
    #: A follower's speed set-point is its own speed plus this margin,
    #: ``min(v_follow, v + follow_margin_mps)``; ``None``: the fixed ``v_follow`` (thesis).
    follow_margin_mps: float | None = None
    #: The followers' AUTOTRAC fallback speed at ``d_safe`` (each may override it in
    #: ``robot_params``). ``None``: ``v_lead``, which then sits in every follower's key
    #: store as its own fallback speed; the bundled fleets set it explicitly.
    fallback_v_mps: float | None = None


#: Keys of a fleet file's ``robot_params.<name>`` section, and who may set them:
#: ``"all"``, ``"leader"`` or ``"follower"`` (a follower's coupling constraint and
#: fallback; the leader's speed cap). Unknown keys are errors.
ROBOT_PARAM_KEYS: dict[str, str] = {
    "q": "all",                  # speed-error weight (default q_lead / q_follow)
    "r": "all",                  # input (acceleration) weight (default r)
    "v_set": "all",              # speed set-point, m/s (default v_lead / v_follow)
    "d_safe_m": "all",           # follower: its coupling constraint; leader: its supervisor's margin only
    "v_cap": "leader",           # the leader's speed cap, m/s (default v_platoon)
    "headway_s": "follower",     # time headway of its coupling constraint (default headway_s)
    "follow_margin_mps": "follower",  # its set-point's margin over its own speed (default follow_margin_mps)
    "fallback_v_mps": "follower",     # its AUTOTRAC fallback's speed at d_safe (default v_lead)
}


@dataclass(frozen=True)
class RobotParams:
    """One robot's own controller parameters: the fleet's ``controller`` defaults with
    its ``robot_params`` overrides applied. A key store carries these and no other robot's.

    The QP's model is a double integrator (the input is the acceleration): it
    has no mass and no time constant, so neither is a parameter here.
    """

    index: int
    q: float
    r: float
    v_set: float
    d_safe_m: float
    v_cap: float | None               # leader only
    headway_s: float                  # followers; 0 for the leader (no coupling row)
    follow_margin_mps: float | None   # followers; None for the leader
    fallback_v_mps: float | None      # followers; None for the leader

    @property
    def leader(self) -> bool:
        return self.index == 0


@dataclass(frozen=True)
class FleetConfig:
    """A platoon: which robot type, which robots (leader first), controller and start state."""

    name: str
    scale: str
    robot: RobotConfig
    robots: list[str]
    controller: ControllerConfig
    start_gaps_m: list[float]
    start_speeds_mps: list[float]
    #: Per-robot overrides of the controller defaults (robot name -> key -> value,
    #: keys from :data:`ROBOT_PARAM_KEYS`), already validated.
    robot_params: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def vehicles(self) -> int:
        """Number of robots V (the QP's vehicle count)."""
        return len(self.robots)

    def params_of(self, index: int) -> RobotParams:
        """Robot ``index``'s own parameters (see :class:`RobotParams`)."""
        c, leader = self.controller, index == 0
        o = self.robot_params.get(self.robots[index], {})
        return RobotParams(
            index=index,
            q=float(o.get("q", c.q_lead if leader else c.q_follow)),
            r=float(o.get("r", c.r)),
            v_set=float(o.get("v_set", c.v_lead if leader else c.v_follow)),
            d_safe_m=float(o.get("d_safe_m", c.d_safe_m)),
            v_cap=float(o.get("v_cap", c.v_platoon)) if leader else None,
            headway_s=0.0 if leader else float(o.get("headway_s", c.headway_s)),
            follow_margin_mps=None if leader else o.get("follow_margin_mps", c.follow_margin_mps),
            fallback_v_mps=None if leader else float(o.get("fallback_v_mps", c.fallback_v_mps
                                                           if c.fallback_v_mps is not None else c.v_lead)),
        )


@dataclass(frozen=True)
class TramSegment:
    """Leader set-point ``speed_mps`` from the previous segment's end until ``until_s``."""

    until_s: float
    speed_mps: float


@dataclass(frozen=True)
class LeaderProfile:
    """The leader's speed set-point over time; fields a kind does not use are None."""

    kind: str
    speed_mps: float | None = None
    brake_at_s: float | None = None
    brake_decel_mps2: float | None = None
    amplitude_mps: float | None = None
    period_s: float | None = None
    segments: list[TramSegment] | None = None

    def setpoint(self, t: float) -> float:
        """Leader speed set-point (m/s) at time ``t`` (s from the scenario start)."""
        if self.kind == "constant":
            return float(self.speed_mps)  # type: ignore[arg-type]
        if self.kind == "brake":
            return self._brake(t)
        if self.kind == "sinusoid":
            return self._sinusoid(t)
        if self.kind == "tram":
            return self._tram(t)
        raise ValueError(f"unknown leader profile kind {self.kind!r}")

    def _brake(self, t: float) -> float:
        v0, t0, a = float(self.speed_mps), float(self.brake_at_s), float(self.brake_decel_mps2)  # type: ignore[arg-type]
        if t < t0:
            return v0
        return max(0.0, v0 - a * (t - t0))

    def _sinusoid(self, t: float) -> float:
        v0, amp, period = float(self.speed_mps), float(self.amplitude_mps), float(self.period_s)  # type: ignore[arg-type]
        return v0 + amp * math.sin(2.0 * math.pi * t / period)

    def _tram(self, t: float) -> float:
        segments = self.segments or []
        for seg in segments:
            if t < seg.until_s:
                return seg.speed_mps
        return segments[-1].speed_mps if segments else 0.0

    def scaled(self, factor: float) -> LeaderProfile:
        """The same profile with speeds and accelerations times ``factor`` (times unchanged).

        Scenarios are written at robot scale; ``scaled(20)`` gives the thesis's full scale.
        """
        def s(v: float | None) -> float | None:
            return None if v is None else v * factor

        segs = None if self.segments is None else [TramSegment(g.until_s, g.speed_mps * factor) for g in self.segments]
        return LeaderProfile(self.kind, s(self.speed_mps), self.brake_at_s, s(self.brake_decel_mps2),
                             s(self.amplitude_mps), self.period_s, segs)


@dataclass(frozen=True)
class ScenarioConfig:
    """A run: duration, leader profile, optional start state (None = the fleet's) and RNG seed."""

    name: str
    duration_s: float
    leader: LeaderProfile
    start_gaps_m: list[float] | None
    start_speeds_mps: list[float] | None
    seed: int
