"""Assemble one robot's onboard stack from its robot file and key store.

Everything the robot knows comes from two places: the robot description
(``hw_config``: geometry, sensors, serial port) and its key store (private
key, its private model slice and controller parameters, TLS identity).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from onboard.core2_link import Core2Link
from onboard.xrce_link import XrceLink
from pmpc.wire.microros_firmware import MICRO_ROS
from onboard.fallback import AutotracController
from onboard.fusion import Fusion, FusionConfig
from onboard.service import OnboardService, ServiceConfig
from onboard.supervisor import Supervisor, SupervisorConfig
from pmpc.gc_freeze import freeze_start_up

__all__ = ["Runtime", "build_runtime", "HARD_MIN_FRACTION", "mission_end", "MISSION_END_DECEL_MPS2"]

#: The supervisor brakes below this fraction of d_safe (0.30 m at robot scale).
HARD_MIN_FRACTION = 0.6
#: A follower's set-point is its own speed + ``follow_margin_mps`` only this many d_safe behind or closer.
FOLLOW_WITHIN_D_SAFE = 2.0

log = logging.getLogger("pmpc.onboard")


@dataclass
class Runtime:
    service: OnboardService
    link: Core2Link | XrceLink
    client: object | None
    connect_timeout_s: float = 30.0
    #: Lockstep: join the coordinator before opening the board, for up to this long (0: do not).
    #: The simulated world starts once every board's host is connected, so a stack that joins
    #: first never opens step 0 without its fleet (the coordinator would close it degraded).
    coordinator_first_s: float = 0.0
    _stop: threading.Event = field(default_factory=threading.Event)

    def request_stop(self) -> None:
        """Stop soon (signal handlers call this): also ends a wait for the board at once."""
        self._stop.set()
        self.service.stop()

    def start(self, say: Callable[[str], None] | None = None, every_s: float = 1.0) -> None:
        """Start the link and wait for the board (EJSM acknowledged or joint_states flowing).

        Says once every ``every_s`` what it is waiting for (``say``, else the
        log); returns after ``connect_timeout_s`` anyway (the control loop then
        brakes without sensing while the link keeps trying) or when a stop is
        requested.
        """
        self._join_coordinator_first(say, every_s)
        self.link.start()
        freeze_start_up("onboard")  # the store, the model and the client's tables: no full-GC walks
        t0 = next_say = time.monotonic()
        next_say += every_s
        while not self._stop.is_set():
            if self.link.wait_connected(0.1, joint_states=True):
                return
            now = time.monotonic()
            if now - t0 >= self.connect_timeout_s:
                log.warning("CORE2 board not connected after %.0f s; driving on regardless (supervisor brakes "
                            "without sensing)", self.connect_timeout_s)
                return
            if now >= next_say:
                next_say = now + every_s
                (say or log.warning)(self.waiting_line("not driving until it answers"))

    def _join_coordinator_first(self, say: Callable[[str], None] | None, every_s: float) -> None:
        client = self.client
        if not self.coordinator_first_s or client is None or not hasattr(client, "wait_connected"):
            return
        t0 = time.monotonic()
        next_say = t0 + every_s
        while not self._stop.is_set() and not client.wait_connected(0.1):
            now = time.monotonic()
            if now - t0 >= self.coordinator_first_s:
                log.warning("coordinator not joined after %.0f s; opening the board anyway (fallback drives)",
                            self.coordinator_first_s)
                return
            if now >= next_say:
                next_say = now + every_s
                (say or log.warning)(f"waiting for the coordinator before opening the board (lockstep: the "
                                     f"world starts when every robot is in); still trying (not driving)")

    def waiting_line(self, mode: str) -> str:
        """One line: which board we wait for, what we saw so far, the mode we are in."""
        st = self.link.status()
        where = f"CORE2 board on {self.link.port} at {self.link.baud} baud"
        trying = getattr(self.link, "port_baud", self.link.baud)
        if trying != self.link.baud:   # the link hunts for the board's baud
            where += f" (no answer there; now trying {trying})"
        if not st.port_open:
            why = f"port not open ({st.last_error or 'opening'})"
        elif st.connected:
            why = "connected, waiting for joint_states (config EJSM 1)"
        elif st.frames:
            why = (f"it answers ({st.frames} frames) but the topic negotiation is not complete "
                   f"({st.topic_requests} topic requests)")
        else:
            why = f"no answer to {st.topic_requests} topic request(s)"
        return f"waiting for the {where}: {why}; still trying ({mode})"

    def close(self) -> None:
        try:
            if self.client is not None:
                self.client.close()
        finally:
            self.link.stop(final_speed_zero=True)


def _reservoir_path(args) -> Path | None:
    """``--reservoir``: a path, ``none``, or by default ``reservoir.sealed`` in the state directory
    (writable where the key store is not: the systemd unit's /etc/pmpc is read-only), else in the
    key store."""
    from pmpc.crypto.reservoir import DEFAULT_NAME

    given = getattr(args, "reservoir", None)
    if given is not None:
        return None if given == "none" else Path(given)
    folder = getattr(args, "state_dir", None) or getattr(args, "keystore", None)
    return None if folder is None else Path(folder) / DEFAULT_NAME


#: How gently a mission's end brings the leader (and through the plan, the platoon) to a stop.
MISSION_END_DECEL_MPS2 = 0.5


def mission_end(setpoint, t_end: float, decel: float = MISSION_END_DECEL_MPS2):
    """The set-point profile of a mission that ends at ``t_end``: from then on it ramps
    down to zero at ``decel``, well under the firmware's ramp.

    Why: a run that simply stops its processes leaves moving robots to the
    firmware's watchdog (a 1.5 m/s^2 stop 1 s later, each robot on its own);
    ending the mission through the leader's set-point drops its speed cap too,
    and the previewed cap lets the whole platoon brake with it, under control.
    """
    def profile(t: float) -> float:
        v = setpoint(t)
        if t <= t_end:
            return v
        return min(v, max(0.0, setpoint(t_end) - decel * (t - t_end)))

    return profile


def leader_speed_cap(setpoint, v_cruise: float, v_platoon: float):
    """The leader's hard speed cap for a set-point profile.

    At its cruise set-point the leader is capped at ``v_platoon`` (the
    thesis: the platoon may pull it up to there); when its mission orders it
    slower (braking for an obstacle, a slow section) the cap drops in
    proportion, so the platoon's joint cost cannot overrule the order (a
    set-point alone would be traded against the followers' wish to go
    faster, and the platoon would not stop).
    """
    def cap(t: float) -> float:
        return min(v_platoon, v_platoon * max(0.0, setpoint(t)) / v_cruise)

    return cap


def _fallback_speeds(model) -> tuple[float, float]:
    """``(v at d_platoon, cruise)`` of this robot's AUTOTRAC fallback, from its own parameters.

    A follower's are its provisioned ``fallback_v_mps`` (default: the fleet's
    ``v_lead``) and its own set-point. The leader never drives its fallback
    (it follows its mission's set-point), so both are its own set-point.
    """
    v_set = float(model.slice.v_set)
    if model.leader or model.own.get("fallback_v_mps") is None:
        return v_set, v_set
    return float(model.own["fallback_v_mps"]), v_set


def _link(args, robot, silence_s: float):
    """The board link the robot file's firmware calls for (rosserial, or the micro-ROS agent)."""
    port, baud = args.port or robot.serial_device, args.baud or robot.serial_baud
    if getattr(robot, "firmware", "") == MICRO_ROS:
        return XrceLink(port, baud, wheel_radius_m=float(robot.wheel_diameter_m) / 2.0,
                        track_m=float(robot.track_width_m))
    return Core2Link(port, baud, enable_joint_states=True, silence_timeout_s=silence_s)


def build_runtime(args, robot, store, scenario, crypto_stretch: float | None = None,
                  latency_floor: float = 1.0, python_floor: float = 1.0) -> Runtime:
    """The wired-up stack; ``args`` carries the CLI options of ``pmpc onboard``; ``crypto_stretch``
    (default ``args.robot_cpu_factor``), ``latency_floor`` and ``python_floor`` are the CPU emulation's
    (:class:`onboard.cpu_emulation.Emulation`)."""
    from pmpc.provision import robot_model

    model = robot_model(store.model)
    leader = model.leader
    own = model.own   # this robot's own parameters only (pmpc.provision.OWN_KEYS)
    d_safe = float(own["d_safe_m"])
    # In lockstep the board is silent whenever the world waits for a slower
    # robot or a long step: that is not a dead board, so do not re-handshake.
    silence = 1.0 if args.clock == "realtime" else 20.0
    link = _link(args, robot, silence)
    fusion = Fusion(FusionConfig.from_robot(robot, leader=leader), t0=0.0)
    hard_min = HARD_MIN_FRACTION * d_safe
    if args.controller == "pmpc":
        # As the fallback under the supervisor it must stop *above* the supervisor's
        # hard minimum: with d_stop = 0.25 m a follower whose robot ahead stopped dead
        # (its stack killed, the watchdog braking it at 1.5 m/s^2) ran into the 0.30 m
        # floor at speed (0.285 m in the fault tests); stopping exactly at it still
        # undershot by a few mm (0.297 m). The margin is 0.1 d_safe.
        fallback = AutotracController(*_fallback_speeds(model), d_platoon=d_safe, d_stop=hard_min + 0.1 * d_safe)
    else:
        fallback = AutotracController.for_platoon(*_fallback_speeds(model), d_safe)
    supervisor = Supervisor(SupervisorConfig(hard_min_gap_m=hard_min), leader=leader)
    client = None
    if args.controller == "pmpc":
        from onboard.pmpc_client import PmpcClient

        client = PmpcClient(store, args.coordinator, server_name=args.server_name,
                            robot_cpu_factor=args.robot_cpu_factor if crypto_stretch is None else crypto_stretch,
                            neighbour_randomness=args.neighbour_randomness, state_dir=args.state_dir,
                            own_randomness=getattr(args, "own_randomness", "uniform"), latency_floor=latency_floor,
                            python_floor=python_floor, reservoir=_reservoir_path(args),
                            event_loop=getattr(args, "event_loop", "auto"))
    speed_cap = None
    v_set = float(model.slice.v_set)
    if leader and scenario is not None:
        setpoint = scenario.leader.setpoint
    else:
        setpoint = lambda t: v_set  # noqa: E731
    if leader and getattr(args, "mission_end_s", None) is not None:
        setpoint = mission_end(setpoint, float(args.mission_end_s))
    if leader and (scenario is not None or getattr(args, "mission_end_s", None) is not None):
        speed_cap = leader_speed_cap(setpoint, v_set, float(model.slice.v_cap))
    margin = own.get("follow_margin_mps")
    cfg = ServiceConfig(dt=model.dt, max_speed=robot.max_speed_mps, ramp=robot.ramp_mps2, clock=args.clock,
                        step_budget_s=args.step_budget_ms / 1000.0, speed_cap=args.controller == "pmpc",
                        follow_margin=None if margin is None else float(margin),
                        follow_within_m=FOLLOW_WITHIN_D_SAFE * d_safe)
    service = OnboardService(cfg, link, fusion, supervisor, fallback, client, model.slice, setpoint, leader,
                             speed_cap=speed_cap)
    return Runtime(service=service, link=link, client=client,
                   coordinator_first_s=10.0 if args.clock == "lockstep" else 0.0)
