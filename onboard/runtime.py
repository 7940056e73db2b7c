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

__all__ = ["Runtime", "build_runtime"]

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
    supervisor = Supervisor(SupervisorConfig(hard_min_gap_m=0.6 * ctl["d_safe_m"]), leader=leader)
    fallback = AutotracController.for_platoon(ctl["v_lead"], ctl["v_follow"], ctl["d_safe_m"])
    client = None
    if args.controller == "pmpc":
        from onboard.pmpc_client import PmpcClient

        client = PmpcClient(store, args.coordinator, server_name=args.server_name,
                            robot_cpu_factor=args.robot_cpu_factor)
    if leader and scenario is not None:
        setpoint = scenario.leader.setpoint
    else:
        v_set = float(model.slice.v_set)
        setpoint = lambda t: v_set  # noqa: E731
    cfg = ServiceConfig(dt=model.dt, max_speed=robot.max_speed_mps, ramp=robot.ramp_mps2, clock=args.clock,
                        step_budget_s=args.step_budget_ms / 1000.0)
    service = OnboardService(cfg, link, fusion, supervisor, fallback, client, model.slice, setpoint, leader)
    return Runtime(service=service, link=link, client=client)
