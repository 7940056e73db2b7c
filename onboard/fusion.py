"""Sensor fusion: the robot's travelled distance, speed and gap to the robot ahead.

A small linear Kalman filter per robot, predicted with the commanded
acceleration and corrected asynchronously by

- the wheel encoders (``joint_states``): the mean wheel angle times the
  wheel radius is a direct, quantised measurement of the travelled distance
  ``p``; using it as a *position* measurement gives a far better speed than
  differencing the angles (the filter differentiates optimally);
- the two front range sensors (``range/fl``, ``range/fr``): each reading is
  turned into a gap with the mount geometry (below) and fused separately.

Follower state: ``[p, v, gap, v_ahead]``; the speed of the robot ahead is not
known to this robot and is estimated from how the gap changes
(``gap' = v_ahead - v``), with a random-walk model for its acceleration. The
leader has no robot ahead: its state is ``[p, v]``.

Geometry: a sensor at ``(x_s, y_s)`` with yaw ``psi`` and field of view
``fov`` sees the flat rear of the robot ahead. A VL53L0X-like sensor reports
the nearest return in its cone; the ray of its cone closest to straight ahead
makes the angle ``theta = max(0, |psi| - fov/2)``, so the gap from our front
bumper is ``r cos(theta) - (front_x - x_s)``. (For the ROSbot's +-12.5 deg
mounts and 25 deg cone ``theta = 0``: the cone's edge points straight ahead.)

Readings are rejected, never averaged in, when the sensor failed (-1), saw
nothing (~8.19 m), is outside its declared range, or is an outlier (its
innovation is beyond a chi-square gate). A sensor that keeps failing is
reported through :meth:`Fusion.health`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["RangeMount", "FusionConfig", "Fusion", "Estimate", "SensorHealth", "range_to_gap"]

#: Commands kept waiting for their time at most (10 s of 0.1 s periods without a reading).
MAX_PENDING_COMMANDS = 100


@dataclass(frozen=True)
class RangeMount:
    """Where a range sensor sits and what it can measure."""

    x_m: float
    y_m: float
    yaw_deg: float
    fov_deg: float
    min_m: float
    max_m: float
    noise_m: float


def range_to_gap(r: float, mount: RangeMount, front_x_m: float) -> float:
    """Gap from our front bumper to the robot ahead, from one sensor reading."""
    theta = math.radians(max(0.0, abs(mount.yaw_deg) - mount.fov_deg / 2.0))
    return r * math.cos(theta) - (front_x_m - mount.x_m)


@dataclass(frozen=True)
class FusionConfig:
    """Noise model and thresholds of the filter (SI units)."""

    wheel_radius_m: float
    ticks_per_rev: float
    front_x_m: float
    mounts: dict[str, RangeMount]
    leader: bool = False
    accel_noise: float = 0.05         # std of unmodelled own acceleration [m/s^2] (tuned by pmpc_app.bench.fusion)
    ahead_accel_noise: float = 1.0    # std of the robot ahead's acceleration [m/s^2]
    gate_chi2: float = 9.0            # 3-sigma innovation gate
    lost_after_s: float = 0.6         # no usable gap reading for this long: sensing lost
    range_margin_m: float = 0.05      # "no target" is believable once the estimate may be this near the reach
    outliers_to_reset: int = 3        # this many gated-out valid readings in a row re-anchor the gap
    beyond_range_std_m: float = 0.05  # how firmly "nothing in range" pins the gap at the reach
    failing_after: int = 5            # consecutive rejected readings: sensor failing
    opening_mps: float = 1.0          # fastest a gap opens (the robot ahead at the cap, we standing)
    far_window_s: float = 0.15        # "no target" this soon after a reading may mean it just left the range

    @classmethod
    def from_robot(cls, robot, leader: bool = False, **kw) -> "FusionConfig":
        """Build from a :class:`hw_config.RobotConfig` (front sensors only)."""
        mounts = {
            name: RangeMount(s.x_m, s.y_m, s.yaw_deg, s.fov_deg, s.min_m, s.max_m, max(s.noise_m, 1e-3))
            for name, s in robot.range_sensors.items()
            if name in ("fl", "fr")
        }
        return cls(
            wheel_radius_m=robot.wheel_diameter_m / 2.0,
            ticks_per_rev=robot.encoder_ticks_per_rev,
            front_x_m=robot.body_length_m / 2.0,
            mounts=mounts,
            leader=leader,
            **kw,
        )


@dataclass(frozen=True)
class Estimate:
    """The fused state at time ``t`` with 1-sigma uncertainties."""

    t: float
    p: float
    v: float
    gap: float | None
    v_ahead: float | None
    std_v: float
    std_gap: float | None
    sensing_ok: bool


@dataclass
class SensorHealth:
    """Counters of one range sensor, for the supervisor and the status line."""

    accepted: int = 0
    rejected: int = 0
    consecutive_rejected: int = 0
    last_reason: str = ""


class Fusion:
    """Kalman filter over ``[p, v(, gap, v_ahead)]``; see the module docstring."""

    def __init__(self, cfg: FusionConfig, t0: float, v0: float | None = None, gap0: float | None = None) -> None:
        """Start at ``t0``; an unknown initial speed or gap starts very uncertain."""
        self.cfg = cfg
        n = 2 if cfg.leader else 4
        self.x = np.zeros(n)
        self.x[1] = 0.0 if v0 is None else v0
        var_v = 1.0 if v0 is None else 0.05**2
        self.P = np.diag([1e-6, var_v] + ([] if cfg.leader else [0.05**2, max(var_v, 0.2**2)]))
        if not cfg.leader:
            self.x[2] = gap0 if gap0 is not None else 0.5
            self.x[3] = self.x[1]
            if gap0 is None:
                self.P[2, 2] = 1.0
        self.t = t0
        self.a_cmd = 0.0
        self._cmds: list[tuple[float, float]] = []  # (from when, acceleration) still ahead, see set_command
        self.last_gap_t = t0 if gap0 is not None else -math.inf
        self.health = {name: SensorHealth() for name in cfg.mounts}
        self._outliers = 0
        self._last_seen = (-math.inf, -math.inf)   # (time, gap) of the last valid reading, used or gated out
        self._odo_zero: float | None = None
        self._odo_var = (2 * math.pi / cfg.ticks_per_rev * cfg.wheel_radius_m) ** 2 / 12.0 + 1e-8

    def seed_speed(self, v: float) -> None:
        """Start from a speed the board reported (its ``velocity`` topic) instead of the unknown prior.

        For the first period only: a world that starts rolling (or a stack
        restarted on a moving robot) has one wheel reading then, which gives
        no speed, and a prior of 0 made the first command brake. Afterwards
        the wheel updates own the speed.
        """
        if not math.isfinite(v):
            return
        idx = [1] if self.cfg.leader else [1, 3]
        for i in idx:
            self.x[i] = v
            self.P[i, :] = 0.0
            self.P[:, i] = 0.0
        self.P[1, 1] = 0.05**2
        if not self.cfg.leader:
            self.P[3, 3] = 0.2**2

    # --- model --------------------------------------------------------------
    def set_command(self, accel: float, t: float | None = None) -> None:
        """The acceleration commanded from ``t`` on (from the filter's time if omitted).

        A real-time loop commands at the board's extrapolated "now", which is
        ahead of the last reading the filter has taken in; the readings that
        arrive next are stamped in between. Predicting the filter to "now" to
        apply the command made those readings look older than the state and
        skewed the speed (spikes of up to 6.8 m/s after the start-up hold), so
        the command waits inside the filter until its time comes.
        The commands wait in time order: with the board silent for a while
        (no readings) the filter dead-reckons through each at its own time.
        """
        if t is None or t <= self.t:
            self.a_cmd, self._cmds = float(accel), []
            return
        self._cmds.append((float(t), float(accel)))
        if len(self._cmds) > MAX_PENDING_COMMANDS:  # silent for long: no reading that old is coming
            self.predict(self._cmds[1][0])

    def predict(self, t: float) -> None:
        """Advance the state to time ``t`` (no-op for a time in the past), switching to each
        pending command at its time."""
        while self._cmds and self._cmds[0][0] < t:
            t_cmd, accel = self._cmds.pop(0)
            self._predict(t_cmd)
            self.a_cmd = accel
        self._predict(t)

    def _predict(self, t: float) -> None:
        dt = t - self.t
        if dt <= 0:
            return
        c = self.cfg
        n = len(self.x)
        F = np.eye(n)
        F[0, 1] = dt
        if n == 4:
            F[2, 1] = -dt
            F[2, 3] = dt
        u = np.zeros(n)
        u[0] = 0.5 * dt * dt * self.a_cmd
        u[1] = dt * self.a_cmd
        if n == 4:
            u[2] = -0.5 * dt * dt * self.a_cmd
        self.x = F @ self.x + u
        # discrete white-acceleration noise for own motion and the robot ahead's
        g_own = np.zeros(n)
        g_own[0], g_own[1] = 0.5 * dt * dt, dt
        if n == 4:
            g_own[2] = -0.5 * dt * dt
        Q = np.outer(g_own, g_own) * c.accel_noise**2
        if n == 4:
            g_ahead = np.array([0.0, 0.0, 0.5 * dt * dt, dt])
            Q += np.outer(g_ahead, g_ahead) * c.ahead_accel_noise**2
        self.P = F @ self.P @ F.T + Q
        self.t = t

    def _update(self, H: np.ndarray, z: float, var: float, gate: bool) -> bool:
        y = z - float(H @ self.x)
        S = float(H @ self.P @ H) + var
        if gate and y * y / S > self.cfg.gate_chi2:
            return False
        K = self.P @ H / S
        self.x = self.x + K * y
        I_KH = np.eye(len(self.x)) - np.outer(K, H)
        self.P = I_KH @ self.P @ I_KH.T + np.outer(K, K) * var  # Joseph form: stays PSD
        return True

    # --- measurements ---------------------------------------------------------
    def update_wheels(self, t: float, wheel_angles_rad: list[float] | np.ndarray) -> None:
        """Correct with the wheel encoders (angles of the four wheels, rad)."""
        angles = np.asarray(wheel_angles_rad, dtype=float)
        if angles.size == 0 or not np.all(np.isfinite(angles)):
            return
        dist = float(np.mean(angles)) * self.cfg.wheel_radius_m
        self.predict(t)
        if self._odo_zero is None:
            # The wheels' zero is where the filter puts us at the reading's time. Taken
            # before predicting, it made a first reading that comes after the filter's
            # start (joint_states are enabled after the first state, or the world had
            # been rolling) say we had not moved since: a speed dip and then a spike.
            self._odo_zero = dist - self.x[0]
        H = np.zeros(len(self.x))
        H[0] = 1.0
        self._update(H, dist - self._odo_zero, self._odo_var, gate=False)

    def update_range(self, t: float, sensor: str, r: float) -> bool:
        """Correct with one front range reading; returns whether it was used."""
        if self.cfg.leader or sensor not in self.cfg.mounts:
            return False
        mount = self.cfg.mounts[sensor]
        health = self.health[sensor]
        reason = self._reject_reason(r, mount)
        self.predict(t)
        if reason is None:
            H = np.array([0.0, 0.0, 1.0, 0.0])
            gate = math.isfinite(self.last_gap_t) and (t - self.last_gap_t) < self.cfg.lost_after_s
            z = range_to_gap(r, mount, self.cfg.front_x_m)
            self._last_seen = (t, z)
            if self._update(H, z, mount.noise_m**2, gate):
                health.accepted += 1
                health.consecutive_rejected = 0
                health.last_reason = ""
                self._outliers = 0
                self.last_gap_t = t
                return True
            self._outliers += 1
            if self._outliers >= self.cfg.outliers_to_reset:
                # Valid readings that keep disagreeing are the truth moving faster
                # than the model (the robot ahead braking hard), not noise: locking
                # them out let the estimate lag a closing gap by 0.2 m. Re-anchor.
                self._reanchor(z, mount.noise_m)
                health.accepted += 1
                health.consecutive_rejected = 0
                health.last_reason = "re-anchored"
                self.last_gap_t = t
                return True
            reason = "outlier"
        elif reason == "no target" and self._beyond_range_consistent(mount, t):
            self._clear_road(mount)
            health.accepted += 1
            health.consecutive_rejected = 0
            health.last_reason = ""
            self.last_gap_t = t
            return True
        health.rejected += 1
        health.consecutive_rejected += 1
        health.last_reason = reason
        return False

    def _reanchor(self, gap: float, noise_m: float) -> None:
        """Restart the gap (and the robot ahead's speed) from a reading: forget the old belief."""
        self.x[2] = gap
        self.x[3] = self.x[1]
        self.P[2, :] = 0.0
        self.P[:, 2] = 0.0
        self.P[3, :] = 0.0
        self.P[:, 3] = 0.0
        self.P[2, 2] = noise_m ** 2
        self.P[3, 3] = 0.3 ** 2
        self._outliers = 0

    def _beyond_range_consistent(self, mount: RangeMount, t: float) -> bool:
        """Whether "nothing in range" agrees with where we expect the robot ahead.

        A follower that fell back (braked, restarted) sees its robot ahead
        leave the 0.9 m range: "no target" is then a real observation (the
        road is clear for at least the range), not a failure. When the
        estimate puts the robot ahead well inside the range, "no target"
        contradicts it (a stuck sensor, a missed target) and is rejected.
        The test uses the predicted *mean*: the uncertainty grows without
        readings, so a test on it would end up believing a stuck sensor; the
        mean only leaves the range when the readings before showed the robot
        ahead pulling away.

        Nor is "no target" a contradiction right after a valid reading near
        the reach (taken in or gated out as an outlier: either way something
        was there): a gap that can have opened past the reach since then (at
        ``opening_mps``, within ``far_window_s``) means the robot ahead has
        just left the range. The filter's mean lags such a departure when its
        belief of the robot ahead's speed is low (a standing follower, a
        re-anchored gap): a follower at 0.82 m kept that gap for 1.5 s while
        the true one grew to 2.5 m, lost its sensing and braked instead of
        closing up. Only the first moments count, so a sensor stuck at "no
        target" behind a close robot is still refused.
        """
        if not math.isfinite(self.last_gap_t):
            # Never had a gap: no belief for "no target" to contradict. A stack
            # (re)started while the robot ahead is beyond the range otherwise
            # kept its 0.5 m prior, rejected every reading and braked for good
            # (found by the fault tests: r3 restarted 1.9 s after a kill, r2
            # already 1 m ahead).
            return True
        c = self.cfg
        reach = range_to_gap(mount.max_m, mount, c.front_x_m) - c.range_margin_m
        seen_t, seen_gap = self._last_seen
        since = t - seen_t
        just_left = since <= c.far_window_s and seen_gap + c.opening_mps * since >= reach
        return just_left or float(self.x[2]) >= reach

    def _clear_road(self, mount: RangeMount) -> None:
        """The robot ahead is beyond the sensor's reach: the gap is held at the reach.

        The reach is all that is known (the gap is at least that); carrying
        the last estimate of the robot ahead's speed on instead would invent
        room that may not be there (it may have stopped just out of range).
        Held at the reach, the gap the plan and the fallback see is far more
        than ``d_safe`` plus the headway, so both close it at the follow
        speed, and the first reading back inside the range is next to it.
        """
        reach = range_to_gap(mount.max_m, mount, self.cfg.front_x_m)
        H = np.array([0.0, 0.0, 1.0, 0.0])
        self._update(H, reach, self.cfg.beyond_range_std_m ** 2, gate=False)

    @staticmethod
    def _reject_reason(r: float, mount: RangeMount) -> str | None:
        if not math.isfinite(r):
            return "not a number"
        if r < 0:
            return "failed read"
        if r > 8.0:
            return "no target"
        if r < mount.min_m or r > mount.max_m:
            return "out of range"
        return None

    # --- outputs ----------------------------------------------------------------
    def failing_sensors(self) -> list[str]:
        """Sensors whose last ``failing_after`` readings were all rejected."""
        return [n for n, h in self.health.items() if h.consecutive_rejected >= self.cfg.failing_after]

    def estimate(self, t: float | None = None) -> Estimate:
        """The state predicted to ``t`` (now if omitted), without changing the filter."""
        if t is not None and t > self.t:
            saved = (self.x.copy(), self.P.copy(), self.t, self.a_cmd, list(self._cmds))
            self.predict(t)
            est = self._estimate()
            self.x, self.P, self.t, self.a_cmd, self._cmds = saved
            return est
        return self._estimate()

    def _estimate(self) -> Estimate:
        leader = self.cfg.leader
        sensing_ok = leader or (self.t - self.last_gap_t) < self.cfg.lost_after_s
        return Estimate(
            t=self.t,
            p=float(self.x[0]),
            v=float(self.x[1]),
            gap=None if leader else float(self.x[2]),
            v_ahead=None if leader else float(self.x[3]),
            std_v=float(math.sqrt(self.P[1, 1])),
            std_gap=None if leader else float(math.sqrt(self.P[2, 2])),
            sensing_ok=bool(sensing_ok),
        )
