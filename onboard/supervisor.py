"""Safety supervisor: decides, every control tick, who drives the motors.

It is independent of the coordinator: it looks only at this robot's fused
gap and its uncertainty, its sensors' health and how the encrypted rounds
are going, and picks one of

- ``pmpc``: the plan from the encrypted MPC drives;
- ``fallback``: the AUTOTRAC decentralised controller drives (coordinator
  degraded, unreachable or late too often, or the robot ahead does not
  drive the joint plan, so the plan's prediction of it is wrong);
- ``brake``: command zero speed (gap below the hard minimum, or sensing
  lost: a follower that cannot see the robot ahead must not drive on).

Returns to ``pmpc`` need hysteresis (several good steps in a row; a gap
comfortably above the hard minimum) so that a flapping link does not make
the robot flap too. ``quick_return_steps`` may ask fewer good
steps after one short interruption (the robot left the plan less than a
second ago, the first time in ten seconds); its default is the same five, the
conservative choice while the serial-fault run's margin to the hard minimum
is as thin as it is (it has ended 0.1 mm below it, with either setting). Every change is logged with its reason and counted.

Besides the mode it gives a speed cap (:meth:`Supervisor.safe_speed`, RSS
style): the fastest speed from which this robot still stops above the hard
minimum if the robot ahead braked as hard as it can from now on. How soon
we would react depends on who the robot ahead is listening to. One that
drives the plan announces a change of mode within a step (protocol
version 3), so one period is the reaction time. One that drives its
fallback, brakes, or has dropped out of the protocol (killed, restarting)
may brake without telling anyone: we see it only through our range sensors
(10 Hz readings, the filter's gate), measured at ~0.25-0.3 s before our
brake command, so the cap assumes ``blind_reaction_s``. A robot ahead whose
mode no step result has told yet (:data:`AHEAD_STARTING`: the platoon is
starting and it has not contributed) is not one that dropped out: it drives
as it was provisioned and starts announcing its mode with its first
contribution, so it counts as announcing; assuming the worst for it capped
and braked the followers in the first second of every real-time run.
"""

from __future__ import annotations

import enum
import logging
from collections import Counter
from dataclasses import dataclass, field

__all__ = ["Mode", "LinkStatus", "SupervisorConfig", "Supervisor", "Transition", "AHEAD_UNKNOWN", "AHEAD_STARTING"]

log = logging.getLogger("pmpc.onboard.supervisor")


class Mode(str, enum.Enum):
    PMPC = "pmpc"
    FALLBACK = "fallback"
    BRAKE = "brake"


#: The robot ahead's mode when no step result said it (coordinator unreachable, late).
AHEAD_UNKNOWN = "unknown"

#: The robot ahead's mode before any step result has told it: it is starting up with
#: the rest of the platoon, driving what it senses, not a robot that dropped out.
AHEAD_STARTING = "starting"

#: Modes of the robot ahead that announce a brake within a step (one period to react).
ANNOUNCING = (Mode.PMPC.value, AHEAD_STARTING)


class LinkStatus(str, enum.Enum):
    """How this step's encrypted solve went, as the PMPC client saw it."""

    OK = "ok"                 # final mu arrived in time (converged or cut by the budget)
    LATE = "late"             # no result by the deadline: the shifted plan covers this step
    DEGRADED = "degraded"     # the coordinator says the step ran without every robot
    UNREACHABLE = "unreachable"  # no connection to the coordinator


@dataclass(frozen=True)
class SupervisorConfig:
    """Thresholds (robot scale by default; lengths in metres)."""

    hard_min_gap_m: float = 0.30
    release_margin_m: float = 0.05
    max_gap_std_m: float = 0.08
    max_consecutive_late: int = 2
    ok_steps_to_return: int = 5
    quick_return_steps: int = 5       # after one short interruption (see the module docstring)
    quick_within_s: float = 1.0       # "short": left the plan at most this long ago
    flap_window_s: float = 10.0       # a second departure from the plan within this: flapping
    brake_decel_mps2: float = 1.5     # what the firmware's ramp lets us brake at
    reaction_s: float = 0.1           # one control period before a brake takes effect
    blind_reaction_s: float = 0.4     # the robot ahead off the plan: we learn of its brake by sensing
    cap_margin_m: float = 0.02        # the speed cap stops this far above the hard minimum
    standing_mps: float = 0.05        # at most this fast counts as standing (brake release)


@dataclass(frozen=True)
class Transition:
    t: float
    old: Mode
    new: Mode
    reason: str


@dataclass
class Supervisor:
    """The mode state machine; call :meth:`update` once per control tick."""

    cfg: SupervisorConfig
    leader: bool = False
    mode: Mode = Mode.FALLBACK
    consecutive_late: int = 0
    consecutive_ok: int = 0
    transitions: list[Transition] = field(default_factory=list)
    counts: Counter = field(default_factory=Counter)
    time_in_mode: Counter = field(default_factory=Counter)
    _last_t: float | None = None

    def update(self, t: float, gap: float | None, gap_std: float | None, sensing_ok: bool,
               link: LinkStatus, closing_mps: float = 0.0, speed_mps: float | None = None,
               ahead: str = "pmpc") -> Mode:
        """Decide the mode for this tick from the estimate, the link status and the
        robot ahead's mode as the coordinator relayed it (``ahead``).

        The gap floor looks ahead (:meth:`worst_case_gap`): the brake must
        start before the gap itself reaches the hard minimum.
        """
        standing = speed_mps is not None and abs(speed_mps) <= self.cfg.standing_mps
        if gap is not None:
            gap = self.worst_case_gap(gap, closing_mps, speed_mps)
        if self._last_t is not None:
            self.time_in_mode[self.mode.value] += max(0.0, t - self._last_t)
        self._last_t = t
        self._count_link(link)
        new, reason = self._decide(gap, gap_std, sensing_ok, link, ahead, standing)
        if new != self.mode:
            self.transitions.append(Transition(t, self.mode, new, reason))
            self.counts[f"{self.mode.value}->{new.value}"] += 1
            log.info("mode %s -> %s at t=%.2f: %s", self.mode.value, new.value, t, reason)
            self.mode = new
        return self.mode

    def worst_case_gap(self, gap: float, closing_mps: float, speed_mps: float | None) -> float:
        """The gap left if the robot ahead braked as hard as it can from now on.

        We react one period later and brake at the ramp limit: we travel
        ``v t_r + v^2 / (2 a)``, the robot ahead ``v_a^2 / (2 a)``. Without our
        own speed only the closing speed is known and the robot ahead is
        assumed to keep its speed (``closing t_r + closing^2 / (2 a)``).
        Found by the fault tests (a robot ahead stopped by its watchdog took a
        follower in pmpc mode to 0.23 m) and the soak (one whose front
        sensors failed braked to a stop from 0.7 m/s, and its follower, which
        only looked at the closing speed, started braking 0.2 s late and
        reached 0.27 m).
        """
        c = self.cfg
        if speed_mps is None:
            closing = max(0.0, closing_mps)
            return gap - closing * c.reaction_s - closing ** 2 / (2 * c.brake_decel_mps2)
        v = max(0.0, speed_mps)
        v_ahead = min(v, max(0.0, speed_mps - closing_mps))
        return gap - v * c.reaction_s - (v * v - v_ahead * v_ahead) / (2 * c.brake_decel_mps2)

    def intent(self, gap: float | None, gap_std: float | None, sensing_ok: bool, closing_mps: float,
               speed_mps: float | None) -> Mode:
        """The mode this tick will most likely end in, before the step's outcome is known:
        :attr:`Mode.BRAKE` when the sensing alone demands it, else the current mode.
        Stated in the contribution; changes nothing here."""
        if not self.leader:
            wc = None if gap is None else self.worst_case_gap(gap, closing_mps, speed_mps)
            if self._brake_reason(wc, gap_std, sensing_ok, self.cfg.hard_min_gap_m) is not None:
                return Mode.BRAKE
        return self.mode

    def safe_speed(self, gap: float | None, v_ahead: float | None, ahead: str) -> float | None:
        """The fastest speed from which we still stop ``cap_margin_m`` above the hard
        minimum if the robot ahead braked as hard as it can from now on (None:
        no cap, for the leader or without a gap).

        Solves ``v t_r + v^2 / (2 a) = gap - floor + v_ahead^2 / (2 a)`` for
        ``v``, with ``t_r`` one period for a robot ahead that drives the plan
        (or is starting) and ``blind_reaction_s`` for any other (see the module docstring).
        Found by the fault tests: a robot ahead killed at 0.7 m/s rolled on for
        the firmware watchdog's 1 s and then braked; the follower, whose
        supervisor assumed a reaction of one period, started braking 0.25 s
        later and came within 0.29 m.
        """
        if self.leader or gap is None:
            return None
        c = self.cfg
        a = c.brake_decel_mps2
        t_r = c.reaction_s if ahead in ANNOUNCING else c.blind_reaction_s
        # A robot ahead that says it brakes may already stand: its sensed speed lags (a
        # follower's filter still saw 0.6 m/s of one that had stopped, and closed to 0.29 m).
        va = 0.0 if ahead == Mode.BRAKE.value else max(0.0, v_ahead or 0.0)
        room = gap - c.hard_min_gap_m - c.cap_margin_m + va * va / (2 * a)
        if room <= 0.0:
            return 0.0
        return a * (-t_r + (t_r * t_r + 2.0 * room / a) ** 0.5)

    def _count_link(self, link: LinkStatus) -> None:
        if link is LinkStatus.OK:
            self.consecutive_ok += 1
            self.consecutive_late = 0
        else:
            self.consecutive_ok = 0
            self.consecutive_late += 1

    def _steps_to_return(self) -> int:
        """Good steps in a row needed to return to the plan: few after one short interruption."""
        c, now = self.cfg, self._last_t
        if c.quick_return_steps >= c.ok_steps_to_return:   # the default: no quick return to look for
            return c.ok_steps_to_return
        left = [tr.t for tr in self.transitions if tr.old is Mode.PMPC]
        if (now is not None and len(left) >= 1 and now - left[-1] <= c.quick_within_s
                and sum(now - t <= c.flap_window_s for t in left) == 1):
            return min(c.quick_return_steps, c.ok_steps_to_return)
        return c.ok_steps_to_return

    def _brake_reason(self, gap: float | None, gap_std: float | None, sensing_ok: bool,
                      floor: float) -> str | None:
        """Why a follower must brake (``gap``: the worst-case gap), or None: the one rule
        behind both the mode and the intent stated in the contribution."""
        if not sensing_ok or gap is None:
            return "sensing lost: no usable gap reading"
        if gap_std is not None and gap_std > self.cfg.max_gap_std_m:
            return f"gap too uncertain (std {gap_std:.3f} m)"
        if gap < floor:
            return f"gap {gap:.3f} m below hard minimum {self.cfg.hard_min_gap_m:.3f} m"
        return None

    def _decide(self, gap, gap_std, sensing_ok, link, ahead: str, standing: bool) -> tuple[Mode, str]:
        c = self.cfg
        if not self.leader:
            # Leaving a brake needs a margin while moving (no flapping at the
            # floor); a robot standing above the hard minimum is safe where it
            # is, and keeping it braked left it stuck behind a standing robot
            # ahead (0.31-0.34 m) for the rest of the run.
            margin = c.release_margin_m if self.mode is Mode.BRAKE and not standing else 0.0
            reason = self._brake_reason(gap, gap_std, sensing_ok, c.hard_min_gap_m + margin)
            if reason is not None:
                return Mode.BRAKE, reason
        if link is LinkStatus.UNREACHABLE:
            return Mode.FALLBACK, "coordinator unreachable"
        if link is LinkStatus.DEGRADED:
            return Mode.FALLBACK, "coordinator reports a degraded step"
        if not self.leader and ahead != Mode.PMPC.value:
            return Mode.FALLBACK, f"robot ahead does not drive the plan ({ahead})"
        if self.consecutive_late >= c.max_consecutive_late:
            return Mode.FALLBACK, f"{self.consecutive_late} late steps in a row"
        if self.mode is Mode.PMPC:
            return Mode.PMPC, ""
        if self.consecutive_ok >= self._steps_to_return():
            return Mode.PMPC, f"{self.consecutive_ok} good steps in a row"
        if self.mode is Mode.BRAKE:
            return Mode.FALLBACK, "brake condition cleared"
        return self.mode, ""
