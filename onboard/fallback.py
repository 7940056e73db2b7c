"""The AUTOTRAC 2020 decentralised controller: baseline and onboard fallback.

Each follower scales its speed with the distance to the robot ahead
(thesis section 4-1-2, figure 4-2): standing still at ``d_stop``, rising
linearly to the leader's speed ``v_lead`` at the platoon distance
``d_platoon`` and on, capped at its own cruise speed ``v_follow`` (faster
than the leader, so a follower that fell behind catches up). It reacts only
to the robot directly ahead, which is why hard leader braking caused rear
collisions; it needs no network, which is why it is the natural fallback.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["AutotracController"]


@dataclass(frozen=True)
class AutotracController:
    """Speed as a function of the measured gap (figure 4-2 of the thesis)."""

    v_lead: float
    v_follow: float
    d_platoon: float
    d_stop: float

    def __post_init__(self) -> None:
        if not 0 <= self.d_stop < self.d_platoon:
            raise ValueError(f"need 0 <= d_stop < d_platoon, got {self.d_stop}, {self.d_platoon}")
        if not 0 < self.v_lead <= self.v_follow:
            raise ValueError(f"need 0 < v_lead <= v_follow, got {self.v_lead}, {self.v_follow}")

    @classmethod
    def for_platoon(cls, v_lead: float, v_follow: float, d_safe: float) -> "AutotracController":
        """The tuning used as fallback: platoon distance d_safe, stop at d_safe / 2."""
        return cls(v_lead=v_lead, v_follow=v_follow, d_platoon=d_safe, d_stop=0.5 * d_safe)

    def speed(self, gap: float | None) -> float:
        """Commanded speed for the measured gap; no robot ahead: cruise speed."""
        if gap is None:
            return self.v_follow
        slope = self.v_lead / (self.d_platoon - self.d_stop)
        return max(0.0, min(self.v_follow, slope * (gap - self.d_stop)))
