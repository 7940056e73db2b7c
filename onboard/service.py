"""The onboard control loop: sense, take part in the encrypted step, drive.

One iteration per control period (0.1 s):

1. wait for the period: in ``lockstep`` for the board's ``pose`` stamped at
   the period boundary (the simulator's period-closing message), in
   ``realtime`` for the next boundary of the wall clock's 0.1 s grid
   (``time.time()``: robots whose clocks are NTP-synchronised agree on the
   step number ``floor(time / dt)`` without talking to each other, which is
   what lets the coordinator open the same step for all of them);
2. feed every new sensor message to the fusion filter;
3. hand the robot's local state ``s_i`` to the PMPC client, which sends the
   fresh encrypted contribution and answers the rounds until the final
   ``mu`` arrives or the step's deadline passes;
4. a fresh ``mu`` gives a new plan ``u_i`` (the robot's own inputs: local,
   the Hessian is block diagonal); a late step applies the next input of
   the previous plan;
5. the supervisor picks the mode (pmpc / fallback / brake) from the
   estimate, the link and the robot ahead's mode (relayed in the step's
   result; this robot stated its own in its contribution) and caps the speed
   (RSS-style, tighter when the robot ahead is off the plan); the command
   shaper turns it into the speed set-point sent as ``cmd_vel`` — every
   period, so the firmware's watchdog never fires while we run.

The loop never blocks on serial I/O (the CORE2 link has its own thread) and
never waits for the coordinator past the step's deadline.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from onboard.command import CommandShaper, Plan
from onboard.fallback import AutotracController
from onboard.fusion import Fusion
from onboard.supervisor import AHEAD_STARTING, AHEAD_UNKNOWN, LinkStatus, Mode, Supervisor

__all__ = ["StepOutcome", "StepClient", "ServiceConfig", "OnboardService", "TickRecord", "round_cpu_ms", "PARKED"]

log = logging.getLogger("pmpc.onboard")


@dataclass(frozen=True)
class StepOutcome:
    """What the PMPC client got for one step."""

    status: LinkStatus
    mu: np.ndarray | None = None
    rounds: int = 0
    cut: bool = False
    latency_s: float = 0.0
    timings: dict = field(default_factory=dict)
    modes: tuple[str, ...] | None = None    # every robot's drive mode, as the coordinator relayed it


class StepClient(Protocol):
    """The robot's side of the encrypted protocol (see ``onboard.pmpc_client``)."""

    def step(self, k: int, share: np.ndarray, deadline_s: float, mode: str = "pmpc") -> StepOutcome:
        """Contribute ``share`` (this robot's plaintext share of ``c_mu``) for step ``k``,
        saying it drives ``mode`` this period, and take part in its rounds
        until the final ``mu`` or the deadline (a ``time.monotonic()`` value)."""
        ...


class Link(Protocol):
    def poll(self) -> list: ...
    def send_velocity(self, linear_x: float, angular_z: float = 0.0) -> None: ...
    def wait_for_stamp(self, topic: str, stamp_s: float, timeout_s: float) -> bool: ...


@dataclass(frozen=True)
class ServiceConfig:
    dt: float
    max_speed: float
    ramp: float
    clock: str = "lockstep"          # lockstep | realtime
    step_budget_s: float = 0.08      # how long a step may wait for the coordinator (realtime)
    lockstep_budget_s: float = 30.0  # lockstep: the world waits, so only a hung peer times out
    lockstep_wait_s: float = 30.0    # lockstep: how long to wait for the period-closing message
    speed_cap: bool = True           # the supervisor's RSS speed cap (off for the plain AUTOTRAC baseline)
    modes_valid_steps: int = 2       # a relayed mode of the robot ahead is trusted this many steps
    #: A robot ahead not yet heard of counts as starting for at most this many periods of this
    #: process: with no step result for that long (no coordinator) nobody announces a brake.
    starting_periods: int = 30
    #: A follower's set-point is its own speed plus ``follow_margin`` (never above its
    #: provisioned one) while the gap is within ``follow_within_m``; ``None``: the fixed
    #: provisioned set-point (the thesis). See :meth:`OnboardService.v_set`.
    follow_margin: float | None = None
    follow_within_m: float = float("inf")
    #: Real time with a coordinator: a robot whose world has not started stays parked (sends no
    #: command, so the world holds) until its supervisor drives the plan, at most this long
    #: (wall seconds; 0: never parked). See :meth:`OnboardService._park`.
    park_timeout_s: float = 20.0
    #: Real time: a period whose boundary passed at most this long ago (the previous period
    #: overran it) still runs, late, instead of being skipped. See :meth:`OnboardService.wait_period`.
    overrun_s: float = 0.04


@dataclass(frozen=True)
class TickRecord:
    """One period as the robot saw it (for traces, status line and reports)."""

    k: int
    t: float
    mode: str
    link: str
    gap: float | None
    gap_std: float | None
    v: float
    accel: float | None
    v_cmd: float
    rounds: int
    latency_ms: float
    cut: bool
    ahead: str = "none"      # the robot ahead's mode as last relayed (none: the leader)
    v_cap: float | None = None  # the supervisor's speed cap this period
    v_set: float | None = None  # the speed set-point of this robot's cost this period
    cap_preview: list[float] | None = None  # the leader's previewed speed cap over the horizon (its cap rows)
    #: This robot's CPU time (ms) for round 1 of the step, and for each later round, as the
    #: PMPC client measured it on its own thread (:func:`round_cpu_ms`); None: no such round.
    cpu_first_ms: float | None = None
    cpu_later_ms: list[float] | None = None
    #: Real time: when this period's tick began and when its command went out, in ms after the
    #: period's boundary (where a tick's time goes when it overruns the next boundary).
    start_ms: float | None = None
    sent_ms: float | None = None


#: The mode a period is traced with while the robot waits, not commanding, for the platoon to be ready.
PARKED = "parked"

#: The PMPC stack's fallback closes a gap error at this rate: (gap - d_platoon) / this, in m/s.
FALLBACK_CLOSE_S = 1.0


def _lower(a: float | None, b: float | None) -> float | None:
    """The tighter of two optional speed limits."""
    if a is None:
        return b
    return a if b is None else min(a, b)


def round_cpu_ms(timings: dict) -> tuple[float | None, list[float] | None]:
    """(round 1's CPU, the later rounds' CPU) in ms from a step's ``round_cpu_s`` timing.

    Kept apart because they cost differently: round 1 opens the sealed
    randomness and carries the trackers to the step's contributions, later
    rounds only track (the real-time bench compares the two).
    """
    rounds = timings.get("round_cpu_s") or []
    first = [1e3 * s for r, s in rounds if r == 1]
    later = [round(1e3 * s, 4) for r, s in rounds if r != 1]
    return (round(first[0], 4) if first else None), (later or None)


def preview_cap(cap: Callable[[float], float], t: float, dt: float, horizon: int) -> np.ndarray:
    """The leader's speed cap over the horizon: coming reductions, but no coming rises.

    A previewed stop lets the followers brake with the leader instead of
    after it. A previewed *rise* would let them start before a standing
    leader physically moves (its drive lags from standstill): that closed a
    gap to 0.476 m when the tram scenario's platoon pulled away. So a rise
    takes effect only once it is due.
    """
    now = cap(t)
    return np.array([min(now, cap(t + (k + 1) * dt)) for k in range(horizon)])


class OnboardService:
    """Runs the control loop of one robot (see the module docstring)."""

    def __init__(self, cfg: ServiceConfig, link: Link, fusion: Fusion, supervisor: Supervisor,
                 fallback: AutotracController, client: StepClient | None, robot_slice,
                 setpoint: Callable[[float], float], leader: bool,
                 on_tick: Callable[[TickRecord], None] | None = None,
                 speed_cap: Callable[[float], float] | None = None) -> None:
        self.cfg = cfg
        self.link = link
        self.fusion = fusion
        self.supervisor = supervisor
        self.fallback = fallback
        self.client = client
        self.slice = robot_slice
        self.setpoint = setpoint
        self.leader = leader
        self.on_tick = on_tick
        self.speed_cap = speed_cap
        self.shaper = CommandShaper(cfg.dt, cfg.max_speed, cfg.ramp)
        self.plan = Plan()
        self.k = 0            # the protocol's step number
        self.periods = 0      # periods run by this process
        self.t_board = 0.0    # latest board stamp seen: the fusion's (and set-point's) time base
        self.stopping = False
        self.last_v_cmd = 0.0
        self._stash: list = []   # board messages read while aligning to the board's clock
        self._cap_preview: list[float] | None = None  # the leader's cap rows' bounds this period
        self._modes_k = -1                           # the step of the last relayed modes
        self._ahead_relayed: str | None = None       # the robot ahead's mode in them
        self._ahead_last: int | None = None          # the last step that relayed a mode of it, not absent
        self._ahead_mode_last = AHEAD_UNKNOWN        # ... and that mode
        self._ahead_known = False                    # a step result has told the robot ahead's mode
        self._speed_seeded = False
        #: The board topic whose stamp closes a lockstep period (rosserial: pose; micro-ROS: joint_states).
        self._period_topic = getattr(self.link, "period_topic", "pose")
        self._stamps_seen = 0            # distinct board stamps so far (2: the board's clock runs)
        self._t_board_wall = time.monotonic()
        #: Parked: the world has not started and this robot is not yet on the plan (real time only).
        self.parked = cfg.clock == "realtime" and client is not None and cfg.park_timeout_s > 0
        self.parked_periods = 0
        self._park_since: float | None = None
        self._boundary: float | None = None   # real time: the monotonic time this period began
        self._late_start = False              # real time: this period began after its boundary

    # --- one period -------------------------------------------------------------
    def wait_period(self) -> bool:
        """Block until the next period may run; False when the board did not deliver it.

        In real time a period that overran its successor's boundary by at
        most ``overrun_s`` is followed by that successor at once, late, not by
        the one after: skipping it left this robot's contribution out of a
        step, which the coordinator closes degraded for every robot (seen as
        the missing periods of one robot whose tick ended a few ms past the
        boundary under its CPU quota). The step's deadline counts from the
        boundary, so a late period waits that much less and the loop is back
        on the grid within a period. Only one period in a row starts late: a
        loop that overruns every period (a starved CPU) would otherwise make
        every step late for the whole platoon, where a skipped period costs
        one step.
        """
        dt = self.cfg.dt
        if self.cfg.clock == "lockstep":
            first = self.periods == 0
            self.k = self.periods
            ok = self._wait_pose(self.periods * dt - 1e-6)
            if ok and first:
                self._align_to_board()
            return ok
        now = time.time()
        k = int(now // dt) + 1
        late = self.periods and not self._late_start and self.k + 1 < k \
            and now - (self.k + 1) * dt <= self.cfg.overrun_s
        if late:
            k = self.k + 1   # the last period overran its boundary a little: run this one now, late
        if k <= self.k:
            k = self.k + 1
        delay = k * dt - now
        if delay > 0:
            time.sleep(delay)
        self.k, self._late_start = k, bool(late)
        self._boundary = time.monotonic() + min(0.0, delay)   # when this period began, on this clock
        return True

    def _wait_pose(self, stamp_s: float) -> bool:
        """The period-closing pose, waited for in short slices so a stop request ends the wait."""
        end = time.monotonic() + self.cfg.lockstep_wait_s
        while not self.stopping:
            left = end - time.monotonic()
            if left <= 0:
                return False
            if self.link.wait_for_stamp(self._period_topic, stamp_s, min(0.1, left)):
                return True
        return False

    def _align_to_board(self) -> None:
        """A stack (re)started into a world that is already running takes its step
        number from the board's clock, as the other robots count it.

        Counting from 0 instead would make the restarted robot contribute to
        steps the coordinator closed long ago (refused: it never rejoins) and
        run its leader set-point and fusion on the wrong time base.
        """
        self._stash = self.link.poll()
        stamps = [ev.stamp_s for ev in self._stash if ev.topic == self._period_topic]
        dt = self.cfg.dt
        if stamps and max(stamps) >= 2 * dt:
            self.periods = int(max(stamps) / dt + 1e-6)
            self.k = self.periods
            log.info("joined a running world at t=%.2f s: step %d", self.periods * dt, self.k)

    def _board_now(self) -> float:
        """Board time now (real-time clock): the latest stamp plus the wall time since it came.

        Using the latest stamp alone froze time whenever the board went quiet
        (pty unplugged, firmware hung): the fusion never aged its estimate, so a
        blind follower kept "seeing" its last gap and drove on in pmpc mode.
        Until the board's clock has been seen to advance (two distinct stamps)
        there is nothing to extrapolate from: before its first message the
        wall time since this process started is no board time at all, and a
        board that sent its state once and holds (the world waits for every
        robot's first command) is at that stamp. Extrapolating then ran the
        filter 0.7 s ahead of the readings that followed, which came out as
        speed spikes of up to 6.8 m/s and start-up brakes.
        """
        if self._stamps_seen < 2:
            return self.t_board
        return self.t_board + max(0.0, time.monotonic() - self._t_board_wall)

    def _note_stamp(self, stamp_s: float) -> None:
        """Take in a board stamp: the latest one and when it came (for :meth:`_board_now`)."""
        if self._stamps_seen and stamp_s <= self.t_board:
            return
        self.t_board, self._t_board_wall = stamp_s, time.monotonic()
        self._stamps_seen = min(self._stamps_seen + 1, 2)

    def _sense(self) -> None:
        events, self._stash = self._stash + self.link.poll(), []
        for ev in events:
            if ev.stamp_s == ev.stamp_s:  # not NaN (velocity carries the last stamp)
                self._note_stamp(ev.stamp_s)
            if ev.topic == "velocity" and not self._speed_seeded:
                self._speed_seeded = True  # the board's odometry speed: the first period's speed
                self.fusion.seed_speed(float(ev.msg.linear.x))
            elif ev.topic == "joint_states":
                self.fusion.update_wheels(ev.stamp_s, list(ev.msg.position))
            elif ev.topic in ("range/fl", "range/fr"):
                self.fusion.update_range(ev.stamp_s, ev.topic.split("/")[1], float(ev.msg.range))

    def _local_state(self, est) -> np.ndarray:
        if self.leader:
            return np.array([est.v, 1.0])
        return np.array([est.gap, est.v, 1.0])

    def _intent(self, est) -> str:
        """The mode this robot expects to drive this period, for its contribution: its
        current mode, or ``brake`` already when its sensing alone demands one (the
        robot behind then learns of the brake in this step, not the next)."""
        closing = 0.0 if est.v_ahead is None else est.v - est.v_ahead
        return self.supervisor.intent(est.gap, est.std_gap, est.sensing_ok, closing, est.v).value

    def _ahead_mode(self, outcome: StepOutcome) -> str:
        """The robot ahead's mode: from this step's result, or a recent one (a late
        step keeps it for ``modes_valid_steps``), else unknown (treated as off the plan).

        Until a step result has told a mode (``absent`` or no result only), the
        robot ahead is starting up, not gone: :data:`AHEAD_STARTING`, for at most
        ``starting_periods`` (without any result for that long, no one announces
        a brake and the robot ahead is what the results say: unknown). Once known,
        ``absent`` in one step result is a contribution that missed the deadline
        as often as a robot that dropped out: the mode it last stated holds for
        ``modes_valid_steps`` like a late step's, and only then is it absent.
        """
        if self.leader:
            return "none"
        i = self.slice.index - 1
        if outcome.modes is not None and i < len(outcome.modes):
            self._modes_k, self._ahead_relayed = self.k, outcome.modes[i]
            if self._ahead_relayed != "absent":
                self._ahead_last = self.k
        if self._ahead_relayed is None or self.k - self._modes_k > self.cfg.modes_valid_steps:
            mode = AHEAD_UNKNOWN
        elif self._ahead_relayed == "absent" and self._ahead_last is not None \
                and self.k - self._ahead_last <= self.cfg.modes_valid_steps:
            mode = self._ahead_mode_last
        else:
            mode = self._ahead_relayed
        if mode in (AHEAD_UNKNOWN, "absent"):
            driving = self.periods - self.parked_periods   # a parked robot's wait is no one's silence
            starting = not self._ahead_known and driving < self.cfg.starting_periods
            return AHEAD_STARTING if starting else mode
        self._ahead_known, self._ahead_mode_last = True, mode
        return mode

    def v_set(self, est, t: float) -> float:
        """This period's speed set-point of the robot's own cost.

        The leader's comes from its mission. A follower's is the provisioned
        ``v_follow`` or, with ``follow_margin``, its own estimated speed plus
        the margin (never above ``v_follow``): the follower then presses on
        the coupling constraint by the margin only, whatever the platoon's
        speed, so the iteration-budgeted dual that holds it back hardly moves
        when the leader's speed does (with ``v_follow`` the followers
        overshoot the leader by the dual's lag at every rise of its speed).
        Its cost stays its own: the reference is its own encoder speed, which
        is also ~20x less noisy than the fused speed of the robot ahead (3.4
        cm/s, which made the leader's plan jitter). Farther than
        ``follow_within_m`` behind, or without a sighting, it is ``v_follow``,
        which closes the gap.
        """
        v_set = self.setpoint(t)
        margin = self.cfg.follow_margin
        if self.leader or margin is None or not est.sensing_ok or est.gap is None \
                or est.gap > self.cfg.follow_within_m:
            return v_set
        return min(v_set, max(0.0, est.v) + margin)

    def _solve(self, est, t: float, v_set: float) -> tuple[StepOutcome, float | None]:
        if self.client is None:
            return StepOutcome(LinkStatus.UNREACHABLE), None
        v_cap = None
        if self.speed_cap is not None:
            v_cap = preview_cap(self.speed_cap, t, self.cfg.dt, len(self.slice.F_vel))
        self._cap_preview = None if v_cap is None else [float(c) for c in v_cap]
        share = self.slice.contribution(self._local_state(est), v_set=v_set, v_cap=v_cap)
        if self.cfg.clock == "realtime":   # from the period's boundary, however late this tick got here
            deadline = (self._boundary if self._boundary is not None else time.monotonic()) + self.cfg.step_budget_s
        else:
            deadline = time.monotonic() + self.cfg.lockstep_budget_s
        try:
            outcome = self.client.step(self.k, share, deadline, self._intent(est))
        except Exception:  # noqa: BLE001 - the control loop outlives any client bug
            log.exception("PMPC client failed in step %d; treating the coordinator as unreachable", self.k)
            outcome = StepOutcome(LinkStatus.UNREACHABLE)
        if outcome.mu is not None:
            # ok, cut, or late at the coordinator (its deadline: the current mu,
            # thesis case 2) or degraded: a fresh plan from the mu we got.
            accel = self.plan.replace(self.slice.inputs(outcome.mu, est.v, v_set=v_set))
            return outcome, accel
        return outcome, self.plan.shifted()

    @staticmethod
    def _supervised_link(outcome: StepOutcome) -> LinkStatus:
        """What the supervisor should make of a step: a late mu is still a fresh plan, if at
        least one round of this step made it (else it is the previous step's mu).

        A degraded step (a robot's contribution or answer missed the deadline, or it
        dropped) counts as a late one: the coordinator sends the last ``mu`` it has,
        which plans this robot's inputs from its own fresh state as a late step's
        does. Handing every robot to its fallback at once made one late contribution
        cost the whole platoon half a second off the plan (the 5 good steps back); a
        robot that stays away makes every step degraded, and the late steps in a row
        hand over after ``max_consecutive_late`` as before.
        """
        if outcome.status is LinkStatus.LATE and outcome.mu is not None and outcome.rounds > 0:
            return LinkStatus.OK
        if outcome.status is LinkStatus.DEGRADED and outcome.mu is not None:
            return LinkStatus.LATE
        return outcome.status

    def _command(self, mode: Mode, accel: float | None, est, t: float, cap: float | None = None) -> float:
        if mode is Mode.BRAKE:
            return self.shaper.stop()
        if mode is Mode.PMPC and accel is not None:
            return self.shaper.from_accel(accel, est.v, cap=_lower(cap, self._own_cap(t)))
        target = self.setpoint(t) if self.leader else self._fallback_target(est)
        return self.shaper.toward(target, est.v, cap=cap)

    def _fallback_target(self, est) -> float:
        """The fallback's speed: the AUTOTRAC law, and under the PMPC stack never faster than
        the robot ahead plus the gap's excess over the platoon distance per ``FALLBACK_CLOSE_S``.

        AUTOTRAC looks at the gap alone: at 0.52 m it asks for 0.74 m/s whatever the
        robot ahead does. Found by the soak: one degraded step (the leader missed a
        period on a loaded machine) put every follower in fallback for half a second
        while the leader crawled at 0.38 m/s and then stopped; the followers sped up
        to 0.72 m/s and came within 0.31 m. The plain AUTOTRAC baseline
        (``--controller baseline``) keeps the thesis's law unchanged.
        """
        target = self.fallback.speed(est.gap)
        if not self.cfg.speed_cap or est.gap is None or est.v_ahead is None:
            return target
        follow = max(0.0, est.v_ahead) + (est.gap - self.fallback.d_platoon) / FALLBACK_CLOSE_S
        return max(0.0, min(target, follow))

    def _own_cap(self, t: float) -> float | None:
        """The leader's speed cap at the next sample; None for a follower.

        The cap rows of the QP hold only the leader's own inputs, so the
        leader can keep them itself, exactly. It must: a step cut by the
        iteration budget ends on a dual that under-prices the cap whenever
        it has to grow fast (a previewed stop entering the horizon: the cap's
        duals go from ~3 to ~40 in 0.6 s), and that plan drove the leader to
        0.72 m/s against a 0.70 m/s cap before braking.
        """
        if not self.leader or self.slice.v_cap is None:
            return None
        if self.speed_cap is None:
            return float(self.slice.v_cap)
        return float(preview_cap(self.speed_cap, t, self.cfg.dt, 1)[0])

    def tick(self) -> TickRecord:
        """Run one period: sense, solve, supervise, command."""
        start_ms = self._since_boundary_ms()
        self._sense()
        lockstep = self.cfg.clock == "lockstep"
        t = self.periods * self.cfg.dt if lockstep else self._board_now()
        if lockstep:
            self.fusion.predict(t)   # the period-closing pose came: every reading up to t is in
        est = self.fusion.estimate(t)
        if self.periods == 0:
            self.shaper.reset(est.v)
        v_set = self.v_set(est, t)
        outcome, accel = self._solve(est, t, v_set)
        ahead = self._ahead_mode(outcome)
        closing = 0.0 if est.v_ahead is None else est.v - est.v_ahead
        mode = self.supervisor.update(t, est.gap, est.std_gap, est.sensing_ok, self._supervised_link(outcome),
                                      closing_mps=closing, speed_mps=est.v, ahead=ahead)
        cap = self.supervisor.safe_speed(est.gap, est.v_ahead, ahead) if self.cfg.speed_cap else None
        if self._park(mode):
            self.shaper.reset(est.v)   # nothing commanded: the first command starts from the speed it has
            v_cmd, shown = est.v, PARKED
        else:
            v_cmd, shown = self._command(mode, accel, est, t, cap), mode.value
            self.fusion.set_command(float(np.clip((v_cmd - est.v) / self.cfg.dt, -self.cfg.ramp, self.cfg.ramp)),
                                    None if lockstep else t)
            self.link.send_velocity(v_cmd)
        self.last_v_cmd = v_cmd
        rec = TickRecord(self.k, t, shown, outcome.status.value, est.gap, est.std_gap, est.v, accel,
                         v_cmd, outcome.rounds, outcome.latency_s * 1e3, outcome.cut, ahead, cap, v_set,
                         self._cap_preview, *round_cpu_ms(outcome.timings), start_ms, self._since_boundary_ms())
        if self.on_tick is not None:
            self.on_tick(rec)
        self.periods += 1
        return rec

    def _since_boundary_ms(self) -> float | None:
        if self._boundary is None:
            return None
        return round(1e3 * (time.monotonic() - self._boundary), 2)

    def _park(self, mode: Mode) -> bool:
        """Whether this period is still parked: the readiness barrier of the real-time start.

        A robot sends its first command only once its supervisor drives the
        plan (five good steps, and the robot ahead on the plan: the whole
        platoon is then up); or once the protocol has run long enough for
        that and it is still not on the plan (its own sensing brakes it: it
        must not hold the platoon); or once the world has started without it
        (its board's clock runs: a robot restarted into a running world); or
        after ``park_timeout_s`` (no coordinator: it drives its fallback as
        before). The world starts when every robot has commanded, so no robot
        drives while a slower one still calibrates, loads its keys or
        connects. Starting each robot as soon as its own stack was up made
        the early ones drive their fallback, counted as such, for as long as
        the last one took (up to seconds under the board emulation), since a
        step runs the plan only with every robot's contribution.
        """
        if not self.parked:
            return False
        now = time.monotonic()
        if self._park_since is None:
            self._park_since = now
        # the protocol has run long enough for the platoon to come onto the plan from the front:
        # a robot that is still not on it (its own sensing brakes it, say) must not hold the world
        settled = self.supervisor.consecutive_ok >= self.supervisor.cfg.ok_steps_to_return + self.slice.index + 2
        why = ("on the plan" if mode is Mode.PMPC else f"the protocol runs, mode {mode.value}" if settled
               else "the world runs" if self._stamps_seen >= 2
               else "parked too long" if now - self._park_since >= self.cfg.park_timeout_s else None)
        if why is None:
            self.parked_periods += 1
            return True
        self.parked = False
        log.info("ready after %d parked periods (%s): first command at step %d", self.parked_periods, why, self.k)
        return False

    def run(self, periods: int | None = None) -> None:
        """Run until ``stop()`` (or ``periods`` periods of the world); the last command is zero speed."""
        try:
            while not self.stopping and (periods is None or not self._ran(periods)):
                if not self.wait_period():
                    if not self.stopping:
                        log.warning("no period-closing message from the board within %.1f s",
                                    self.cfg.lockstep_wait_s)
                    continue
                self.tick()
        finally:
            self.link.send_velocity(0.0)

    def _ran(self, periods: int) -> bool:
        """Whether ``periods`` periods of the world have passed (real time: on the board's clock).

        In real time a robot that connects early counts periods while the
        world still holds at stamp 0 for the robots not yet there (up to
        seconds when they start slowly, as on an emulated board); counting
        its own periods alone then ended it seconds before the others, in
        the middle of the platoon's closing stop, and handed them to their
        fallback. The board's clock is the world's: the run ends when it
        reaches ``periods`` x dt. A board whose clock never ran ends the run
        after ``periods`` periods as before.
        """
        if self.periods - self.parked_periods < periods:
            return False
        if self.cfg.clock == "lockstep" or self._stamps_seen < 2:
            return True
        return self._board_now() >= (periods - 0.5) * self.cfg.dt

    def stop(self) -> None:
        self.stopping = True
