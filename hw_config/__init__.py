"""YAML descriptions of robots, fleets and scenarios, and the one loader that validates them.

Use ``load_fleet(bundled("fleets/platoon4-robot.yaml"))`` and friends; every
problem in a file is reported at once as a :class:`ConfigError`.
"""

from hw_config.loader import (
    KINDS,
    ROBOT_PARAM_KEYS,
    AnyConfig,
    ConfigError,
    ConfigIssue,
    ControllerConfig,
    FleetConfig,
    LeaderProfile,
    RangeSensorConfig,
    RobotConfig,
    RobotParams,
    ScenarioConfig,
    TramSegment,
    bundled,
    from_dict,
    load_any,
    load_fleet,
    load_robot,
    load_scenario,
    resolve,
    start_state,
)

__all__ = [
    "KINDS", "ROBOT_PARAM_KEYS", "RobotParams", "AnyConfig", "ConfigError", "ConfigIssue", "ControllerConfig", "FleetConfig", "LeaderProfile",
    "RangeSensorConfig", "RobotConfig", "ScenarioConfig", "TramSegment", "bundled", "from_dict", "load_any",
    "load_fleet", "load_robot", "load_scenario", "resolve", "start_state",
]
