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

    def from_accel(self, accel: float, v_est: float, v_max: float | None = None) -> float:
        """Set-point after applying ``accel`` for one period from the reference.

        ``v_max`` is a hard speed limit of this robot's own (the leader's cap
        at the next sample): a plan from a dual cut short by the iteration
        budget may exceed it, and neither the reference's lead over the
        estimate nor that plan may carry the command above it. It never asks
        for more than the ramp can shed in one period (the firmware would not
        follow faster, and the reference would fall behind the wheels).
        """
        a = float(np.clip(accel, -self.ramp, self.ramp))
        ref = float(np.clip(self.v_ref, v_est - self.band, v_est + self.band))
        v = ref + a * self.dt
        if v_max is not None:
            v = min(v, max(v_max, ref - self.ramp * self.dt))
        return self._commit(v)

    def toward(self, v_target: float, v_est: float) -> float:
        """Set-point moving toward ``v_target`` no faster than the ramp."""
        ref = float(np.clip(self.v_ref, v_est - self.band, v_est + self.band))
        step = float(np.clip(v_target - ref, -self.ramp * self.dt, self.ramp * self.dt))
        return self._commit(ref + step)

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
