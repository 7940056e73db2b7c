"""Command output: planned accelerations become velocity set-points for cmd_vel.

The CORE2 firmware takes a *speed* (``cmd_vel.linear.x``), ramps its
set-point at about 1.5 m/s^2, caps it at 1.0 m/s and stops the motors 1 s
after the last command. The MPC plans *accelerations*. :class:`CommandShaper`
integrates the plan into a reference speed, keeps that reference within a
band around the estimated speed (so it cannot wind up when the wheels cannot
follow), and respects the ramp and the cap itself, so what it sends is what
the firmware will do. It is called every control tick (10 Hz), whether or
not the plan changed, which keeps the firmware's watchdog fed.

:class:`Plan` keeps the whole predicted input sequence of the last solved
step, so a step whose result is late applies the next input of that plan.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["CommandShaper", "Plan"]


@dataclass
class CommandShaper:
    """Turns an acceleration (or a target speed) into the next speed set-point."""

    dt: float
    max_speed: float
    ramp: float
    band: float = 0.08
    v_ref: float = 0.0

    def reset(self, v_est: float) -> None:
        self.v_ref = float(np.clip(v_est, 0.0, self.max_speed))

    def from_accel(self, accel: float, v_est: float, cap: float | None = None) -> float:
        """Set-point after applying ``accel`` for one period from the reference.

        ``cap`` is a hard speed limit: the supervisor's stopping-distance cap,
        or the leader's own speed cap at the next sample (a plan from a dual
        cut short by the iteration budget may exceed it, and neither the
        reference's lead over the estimate nor that plan may carry the command
        above it). A cap below the reference is approached at the ramp (the
        firmware would not follow faster, and the reference would fall behind
        the wheels).
        """
        a = float(np.clip(accel, -self.ramp, self.ramp))
        ref = float(np.clip(self.v_ref, v_est - self.band, v_est + self.band))
        return self._commit(self._capped(ref + a * self.dt, ref, cap))

    def toward(self, v_target: float, v_est: float, cap: float | None = None) -> float:
        """Set-point moving toward ``min(v_target, cap)`` no faster than the ramp."""
        ref = float(np.clip(self.v_ref, v_est - self.band, v_est + self.band))
        step = float(np.clip(v_target - ref, -self.ramp * self.dt, self.ramp * self.dt))
        return self._commit(self._capped(ref + step, ref, cap))

    def _capped(self, v: float, ref: float, cap: float | None) -> float:
        """``v`` held to ``cap``; a cap below the reference is reached at the ramp, which
        is all the firmware would do with a lower set-point anyway."""
        if cap is None or v <= cap:
            return v
        return max(cap, min(v, ref - self.ramp * self.dt))

    def stop(self) -> float:
        """Zero speed now (the firmware ramps it down)."""
        self.v_ref = 0.0
        return 0.0

    def _commit(self, v: float) -> float:
        self.v_ref = float(np.clip(v, 0.0, self.max_speed))
        return self.v_ref


@dataclass
class Plan:
    """The last solved input sequence and how far into it we are."""

    inputs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    used: int = 0

    def replace(self, inputs: np.ndarray) -> float:
        """A fresh plan: apply its first input."""
        self.inputs = np.asarray(inputs, dtype=float)
        self.used = 1
        return float(self.inputs[0]) if self.inputs.size else 0.0

    def shifted(self) -> float | None:
        """The next input of the old plan, or None when it is used up."""
        if self.used >= self.inputs.size:
            return None
        a = float(self.inputs[self.used])
        self.used += 1
        return a
