"""Assemble one robot's onboard stack from its robot file and key store.

Everything the robot knows comes from two places: the robot description
(``hw_config``: geometry, sensors, serial port) and its key store (private
key, its private model slice and controller parameters, TLS identity).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from onboard.core2_link import Core2Link
from onboard.fallback import AutotracController
from onboard.fusion import Fusion, FusionConfig
from onboard.service import OnboardService, ServiceConfig
from onboard.supervisor import Supervisor, SupervisorConfig

__all__ = ["Runtime", "build_runtime", "HARD_MIN_FRACTION"]

#: The supervisor brakes below this fraction of d_safe (0.30 m at robot scale).
HARD_MIN_FRACTION = 0.6
#: A follower's set-point is its own speed + ``follow_margin_mps`` only this many d_safe behind or closer.
FOLLOW_WITHIN_D_SAFE = 2.0

log = logging.getLogger("pmpc.onboard")


@dataclass
class Runtime:
    service: OnboardService
    link: Core2Link
    client: object | None
    connect_timeout_s: float = 30.0

    def start(self) -> None:
        self.link.start()
        if not self.link.wait_connected(self.connect_timeout_s, joint_states=True):
            log.warning("CORE2 board not connected after %.0f s; driving on regardless (supervisor brakes "
                        "without sensing)", self.connect_timeout_s)

    def close(self) -> None:
        try:
            if self.client is not None:
                self.client.close()
        finally:
            self.link.stop(final_speed_zero=True)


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


def build_runtime(args, robot, store, scenario) -> Runtime:
    """The wired-up stack; ``args`` carries the CLI options of ``pmpc onboard``."""
    from pmpc.provision import robot_model

    model = robot_model(store.model)
    leader = model.leader
    ctl = model.controller
    # In lockstep the board is silent whenever the world waits for a slower
    # robot or a long step: that is not a dead board, so do not re-handshake.
    silence = 1.0 if args.clock == "realtime" else 20.0
    link = Core2Link(args.port or robot.serial_device, args.baud or robot.serial_baud,
                     enable_joint_states=True, silence_timeout_s=silence)
    fusion = Fusion(FusionConfig.from_robot(robot, leader=leader), t0=0.0)
    hard_min = HARD_MIN_FRACTION * ctl["d_safe_m"]
    if args.controller == "pmpc":
        # As the fallback under the supervisor it must stop *above* the supervisor's
        # hard minimum: with d_stop = 0.25 m a follower whose robot ahead stopped dead
        # (its stack killed, the watchdog braking it at 1.5 m/s^2) ran into the 0.30 m
        # floor at speed (0.285 m in the fault tests); stopping exactly at it still
        # undershot by a few mm (0.297 m). The margin is 0.1 d_safe.
        fallback = AutotracController(ctl["v_lead"], ctl["v_follow"], d_platoon=ctl["d_safe_m"],
                                      d_stop=hard_min + 0.1 * ctl["d_safe_m"])
    else:
        fallback = AutotracController.for_platoon(ctl["v_lead"], ctl["v_follow"], ctl["d_safe_m"])
    supervisor = Supervisor(SupervisorConfig(hard_min_gap_m=hard_min), leader=leader)
    client = None
    if args.controller == "pmpc":
        from onboard.pmpc_client import PmpcClient

        client = PmpcClient(store, args.coordinator, server_name=args.server_name,
                            robot_cpu_factor=args.robot_cpu_factor)
    speed_cap = None
    if leader and scenario is not None:
        setpoint = scenario.leader.setpoint
        speed_cap = leader_speed_cap(setpoint, float(model.slice.v_set), float(ctl["v_platoon"]))
    else:
        v_set = float(model.slice.v_set)
        setpoint = lambda t: v_set  # noqa: E731
    margin = ctl.get("follow_margin_mps")   # absent in key stores provisioned before the option
    cfg = ServiceConfig(dt=model.dt, max_speed=robot.max_speed_mps, ramp=robot.ramp_mps2, clock=args.clock,
                        step_budget_s=args.step_budget_ms / 1000.0, speed_cap=args.controller == "pmpc",
                        follow_margin=None if margin is None else float(margin),
                        follow_within_m=FOLLOW_WITHIN_D_SAFE * ctl["d_safe_m"])
    service = OnboardService(cfg, link, fusion, supervisor, fallback, client, model.slice, setpoint, leader,
                             speed_cap=speed_cap)
    return Runtime(service=service, link=link, client=client)
