"""When simulated time may advance: the lockstep rule and the real-time pacer.

Both clocks are sans-IO: the caller passes the wall time in and asks what is
due, so the rules are unit-testable without sleeping.

Lockstep rule (the onboard stack relies on it)
----------------------------------------------
- Simulated time ``t`` starts at 0 and advances one control period ``T``
  (``period_ms``, default 100 ms) at a time. During an advance the world runs
  its firmware loop: PID every 10 ms, physics in 1 ms steps, and every board
  message that falls due inside ``(t, t+T]`` is published with its
  simulated-time stamp, in time order.
- **Start.** ``t`` stays at 0 until every robot whose host is expected (all
  robots, except a leader the simulator scripts itself) has a connected host
  (``start_when="all"``; ``"any"`` starts at the first connection). At the
  start every connected board publishes its state stamped 0 (a board
  publishes as soon as it is synced; in lockstep that first message waits
  for the start, so no control stack runs its step 0 before the others are
  in), and the first period runs once every host has answered it with a
  ``cmd_vel``. No period runs uncommanded at the start.
- **Advance.** After the start, the period ``(t, t+T]`` runs as soon as every
  *currently connected* host has sent at least one ``cmd_vel`` since the
  previous advance. A host whose port is closed, or whose rosserial session
  is not connected (no handshake yet, TX_STOP, sync timeout) does not hold
  the clock; a host that commanded the period and then left (a stack that
  ran its last period and sent TX_STOP) still counts for that period, so the
  period it commanded runs. Several cmd_vel in one period: the last one wins; a cmd_vel is
  applied at the boundary it arrives at (before the next advance), exactly as
  the firmware applies it when it is received.
- **No host connected.** The clock holds (nobody is driving; the world does
  not run away while an onboard stack restarts). Exception: when no host is
  expected at all (every robot scripted), it runs freely.
- **Stall.** If the clock has been held for ``stall_timeout_s`` of wall time
  after the start (a connected host that went silent, or every host gone),
  one period runs anyway and a ``stall`` is counted (trace event). This keeps
  a crashed stack from freezing the world and lets the cmd_vel watchdog act
  (it stops the motors 1 s of *simulated* time after the last command).
  ``None`` disables it (pure lockstep: hold forever).
- **Which message closes a period.** At the boundary ``t+T`` the board
  publishes everything due at that instant last, in the fixed order
  ``velocity``, ``joint_states``, ``range/fr``, ``range/fl``, ``range/rr``,
  ``range/rl``, ``battery``, ``pose``. ``T`` must be a multiple of the
  pose period, so **the ``pose`` message stamped ``t+T`` is the last message
  of the period**: once a host has it, it has every message of the period,
  and the simulator is waiting for its ``cmd_vel``.
- Time sync: the board stamps every message with simulated time (seconds
  since the start, from 0) whatever the host answered to its time request.

Real time
---------
Time stays at 0 until every expected host is connected and has sent its
first ``cmd_vel`` (the control stacks are up; ``start_when="any"``: the
first one that is); from then on simulated time
follows the wall clock in firmware-loop ticks (10 ms): tick ``k`` runs once
the wall clock is ``k`` ticks past the start. Hosts never
hold the clock, so their compute latency is felt as on the robot. If the
simulator falls behind (slow CPU) it catches up tick by tick and reports the
largest lag.
"""

from __future__ import annotations

from typing import Iterable

__all__ = ["LockstepClock", "RealtimeClock"]


class LockstepClock:
    """Decides when the next control period may run (see the module docstring)."""

    def __init__(self, robots: Iterable[str], expected: Iterable[str] | None = None,
                 period_ms: int = 100, stall_timeout_s: float | None = 5.0,
                 start_when: str = "all"):
        if start_when not in ("all", "any"):
            raise ValueError("start_when must be 'all' or 'any'")
        if period_ms <= 0:
            raise ValueError("period_ms must be positive")
        self.period_ms = int(period_ms)
        self.robots = list(robots)
        self.expected = set(self.robots if expected is None else expected)
        self.stall_timeout_s = stall_timeout_s
        self.start_when = start_when
        self.started = False
        self.stalls = 0
        self._connected: set[str] = set()
        self._ever: set[str] = set()
        self._stepped: set[str] = set()
        self._held_since: float | None = None

    def set_connected(self, robot: str, connected: bool) -> None:
        """The robot's host came (handshake done, port open) or went."""
        if connected:
            self._connected.add(robot)
            self._ever.add(robot)
        else:
            self._connected.discard(robot)  # its cmd_vel of this period (if any) stands

    def note_command(self, robot: str) -> None:
        """The robot's host sent a cmd_vel: its step for this period."""
        if robot in self._connected:
            self._stepped.add(robot)

    @property
    def connected(self) -> frozenset[str]:
        return frozenset(self._connected)

    def _start_ready(self) -> bool:
        if self.start_when == "any":
            return bool(self._ever)
        return self.expected <= self._ever

    def hosts_driving(self) -> bool:
        """Every expected host is connected and has sent a cmd_vel (real time starts then).

        A real-time run that started before its control stacks were up would
        let the robots roll uncommanded until the watchdog stops them.
        """
        driving = self._connected & self._stepped
        if self.start_when == "any":
            return bool(driving & self.expected)
        return self._start_ready() and self.expected <= driving

    def waiting_for(self, need_command: bool) -> dict[str, str]:
        """Expected robots not ready to start, with what is missing (for a status line).

        ``need_command``: the real-time start also waits for a first cmd_vel.
        """
        out = {}
        for robot in self.robots:
            if robot not in self.expected:
                continue
            if robot not in self._connected:
                out[robot] = "no rosserial host connected"
            elif need_command and robot not in self._stepped:
                out[robot] = "host connected, no cmd_vel yet"
        return out

    def may_advance_start(self, wall_now: float) -> bool:
        """Before the start: True once the start rule is met (then ``started``); no period runs yet."""
        if self.started or not self._start_ready():
            return False
        self.started = True
        self._held_since = wall_now
        return True

    def may_advance(self, wall_now: float) -> bool:
        """True when the next period may run now; call ``advanced`` after running it."""
        if not self.started:
            if not self._start_ready():
                return False
            self.started = True
            self._held_since = wall_now
        if self._commanded():
            return True
        if not self.expected and not self._connected:
            return True
        if self._held_since is None:
            self._held_since = wall_now
        if self.stall_timeout_s is not None and wall_now - self._held_since >= self.stall_timeout_s:
            self.stalls += 1
            return True
        return False

    def _commanded(self) -> bool:
        """Every connected host sent its cmd_vel, and someone did (a host that left after it counts)."""
        return bool(self._connected or self._stepped) and self._connected <= self._stepped

    def is_stall(self) -> bool:
        """Whether the period about to run is a stall (not every connected host stepped)."""
        return not self._commanded()

    def advanced(self, wall_now: float) -> None:
        """A period ran: every host owes a new cmd_vel."""
        self._stepped.clear()
        self._held_since = wall_now

    def wait_hint(self, wall_now: float) -> float | None:
        """Seconds until a stall would fire (for the event loop's select timeout)."""
        if not self.started or self.stall_timeout_s is None or self._held_since is None:
            return None
        return max(0.0, self._held_since + self.stall_timeout_s - wall_now)


class RealtimeClock:
    """Paces firmware ticks of ``tick_ms`` to the wall clock from ``start(wall_now)``."""

    def __init__(self, tick_ms: int = 10):
        if tick_ms <= 0:
            raise ValueError("tick_ms must be positive")
        self.tick_ms = int(tick_ms)
        self._t0: float | None = None
        self.ticks_done = 0
        self.max_lag_s = 0.0

    def start(self, wall_now: float) -> None:
        self._t0 = wall_now

    @property
    def started(self) -> bool:
        return self._t0 is not None

    def due(self, wall_now: float) -> int:
        """How many ticks are due now (0 before ``start``)."""
        if self._t0 is None:
            return 0
        target = int((wall_now - self._t0) * 1000.0 // self.tick_ms)
        n = max(0, target - self.ticks_done)
        if n > 1:
            self.max_lag_s = max(self.max_lag_s, (n - 1) * self.tick_ms / 1000.0)
        return n

    def tick_done(self) -> None:
        self.ticks_done += 1

    def wait_hint(self, wall_now: float) -> float | None:
        """Seconds until the next tick is due."""
        if self._t0 is None:
            return None
        nxt = self._t0 + (self.ticks_done + 1) * self.tick_ms / 1000.0
        return max(0.0, nxt - wall_now)
