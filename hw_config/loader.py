"""Load and validate robot, fleet and scenario YAML files (the one place that does).

Every ``load_*`` function reads one file (see :mod:`hw_config._yaml` for what
is refused while reading), checks every key and value, and either returns a
frozen dataclass from :mod:`hw_config.models` or raises :class:`ConfigError`
listing *all* problems of the file, each as ``"<file>: <key.path>: <reason>"``.
Unknown keys are errors (a typo must not silently fall back to a default).

File layout (keys equal the dataclass field names):

- robot: ``kind: robot`` plus every :class:`RobotConfig` field; ``rates_hz``
  and ``range_sensors`` are mappings; ``firmware`` is optional (default
  ``"0.13"``, a string: one of :data:`FIRMWARES`); an optional ``range_sensor_defaults``
  mapping supplies sensor fields shared by all four sensors (YAML anchors,
  the usual way to share, are refused).
- fleet: ``kind: fleet, name, scale, robot`` (path to a robot file, relative
  to the fleet file's folder), ``robots`` (leader first), ``controller``,
  ``start_gaps_m``, ``start_speeds_mps``; optional ``robot_params``: robot
  name -> overrides of the controller defaults for that robot alone (keys:
  :data:`hw_config.models.ROBOT_PARAM_KEYS`; a key for the other role, e.g.
  ``v_cap`` on a follower, is an error).
- scenario: ``kind: scenario, name, duration_s, leader`` (``kind`` plus the
  fields that kind uses), optional ``seed``, ``start_gaps_m``, ``start_speeds_mps``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Union

from hw_config._check import Checker, join
from hw_config._yaml import read_yaml
from hw_config.cpu import CPU_PROFILES, cpu_from_mapping
from hw_config.issues import ConfigError, ConfigIssue
from hw_config.placement import Placement, placement_from_dict
from hw_config.models import (
    LEADER_KINDS,
    ROBOT_PARAM_KEYS,
    ControllerConfig,
    FleetConfig,
    LeaderProfile,
    RangeSensorConfig,
    RobotConfig,
    RobotParams,
    ScenarioConfig,
    TramSegment,
)

__all__ = [
    "ConfigError", "ConfigIssue", "RangeSensorConfig", "RobotConfig", "RobotParams", "ROBOT_PARAM_KEYS",
    "ControllerConfig", "FleetConfig",
    "TramSegment", "LeaderProfile", "ScenarioConfig", "AnyConfig", "KINDS", "SERIAL_BAUDS", "RATE_TOPICS",
    "SENSOR_NAMES", "FIRMWARES", "load_robot", "load_fleet", "load_scenario", "load_any", "from_dict", "bundled",
    "start_state",
]

AnyConfig = Union[RobotConfig, FleetConfig, ScenarioConfig]
KINDS = ("robot", "fleet", "scenario")
SERIAL_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 525000, 576000, 921600, 1000000)
RATE_TOPICS = ("velocity", "pose", "joint_states", "range", "battery")
SENSOR_NAMES = ("fl", "fr", "rl", "rr")
#: CORE2 firmware builds plant_sim emulates (pmpc.wire.rosbot_firmware.PROFILES; a test keeps them equal).
FIRMWARES = ("0.13", "2019-06", "0.9", "0.16", "micro-ros-0.x")
_ROOT = Path(__file__).resolve().parent
_DAY_S = 86400.0
_MAX_SPEED = 100.0   # m/s: above any road vehicle, so larger values are typos
_MAX_LENGTH = 10000.0

# Robot scalar fields: key -> bounds. Physical caps catch typos like 1e308.
_ROBOT_NUMBERS: dict[str, dict[str, float]] = {
    "mass_kg": {"gt": 0, "le": 1000},
    "body_length_m": {"gt": 0, "le": 10},
    "body_width_m": {"gt": 0, "le": 10},
    "wheel_diameter_m": {"gt": 0, "le": 2},
    "track_width_m": {"gt": 0, "le": 10},
    "encoder_ticks_per_rev": {"gt": 0, "le": 1e7},
    "max_speed_mps": {"gt": 0, "le": _MAX_SPEED},
    "ramp_mps2": {"gt": 0, "le": 100},
    "pid_rate_hz": {"gt": 0, "le": 1e5},
    "traction_accel_mps2": {"gt": 0, "le": 100},
    "watchdog_s": {"gt": 0, "le": 3600},
}
_ROBOT_KEYS = ["kind", "name", *_ROBOT_NUMBERS, "serial_device", "serial_baud", "joint_states_default_on",
               "rates_hz", "range_sensors"]
_SENSOR_NUMBERS: dict[str, dict[str, float]] = {
    "x_m": {"ge": -10, "le": 10},
    "y_m": {"ge": -10, "le": 10},
    "yaw_deg": {"ge": -360, "le": 360},
    "min_m": {"ge": 0, "le": 100},
    "max_m": {"gt": 0, "le": 100},
    "fov_deg": {"gt": 0, "le": 180},
    "noise_m": {"ge": 0, "le": 10},
    "fail_rate": {"ge": 0, "le": 1},
    "no_target_m": {"gt": 0, "le": 1000},
}
_CONTROLLER_NUMBERS: dict[str, dict[str, float]] = {
    "dt_s": {"gt": 0, "le": 10},
    "q_lead": {"ge": 0, "le": 1e6},
    "q_follow": {"ge": 0, "le": 1e6},
    "r": {"gt": 0, "le": 1e6},
    "v_lead": {"gt": 0, "le": _MAX_SPEED},
    "v_follow": {"gt": 0, "le": _MAX_SPEED},
    "v_platoon": {"gt": 0, "le": _MAX_SPEED},
    "d_safe_m": {"gt": 0, "le": 1000},
    "delta": {"gt": 0, "le": 100},
}
#: Optional controller keys (robot-scale options; absent: the thesis's controller).
_CONTROLLER_OPTIONAL: dict[str, dict[str, float]] = {
    "headway_s": {"ge": 0, "le": 10},
    "follow_margin_mps": {"gt": 0, "le": _MAX_SPEED},
    "fallback_v_mps": {"gt": 0, "le": _MAX_SPEED},
}
#: Bounds of the ``robot_params.<name>`` values (the roles are in ROBOT_PARAM_KEYS).
_ROBOT_PARAM_NUMBERS: dict[str, dict[str, float]] = {
    "q": {"gt": 0, "le": 1e6},
    "r": {"gt": 0, "le": 1e6},
    "v_set": {"gt": 0, "le": _MAX_SPEED},
    "d_safe_m": {"gt": 0, "le": 1000},
    "v_cap": {"gt": 0, "le": _MAX_SPEED},
    "headway_s": {"ge": 0, "le": 10},
    "follow_margin_mps": {"gt": 0, "le": _MAX_SPEED},
    "fallback_v_mps": {"gt": 0, "le": _MAX_SPEED},
}
_LEADER_KEYS = {
    "constant": ["speed_mps"],
    "brake": ["speed_mps", "brake_at_s", "brake_decel_mps2"],
    "sinusoid": ["speed_mps", "amplitude_mps", "period_s"],
    "tram": ["segments"],
}
_LEADER_NUMBERS: dict[str, dict[str, float]] = {
    "speed_mps": {"ge": 0, "le": _MAX_SPEED},
    "brake_at_s": {"ge": 0, "le": _DAY_S},
    "brake_decel_mps2": {"gt": 0, "le": 100},
    "amplitude_mps": {"ge": 0, "le": _MAX_SPEED},
    "period_s": {"gt": 0, "le": _DAY_S},
}


# ---------------------------------------------------------------- robot

def _sensor(c: Checker, own: Any, path: str, defaults: dict[str, float | None]) -> RangeSensorConfig | None:
    keys = list(_SENSOR_NUMBERS)
    m = c.mapping(own, path, [k for k in keys if k not in defaults], [k for k in keys if k in defaults])
    if m is None:
        return None
    vals = {k: c.number(m, path, k, **b) if k in m else defaults.get(k) for k, b in _SENSOR_NUMBERS.items()}
    if None in vals.values():
        return None

    def origin(key: str) -> str:
        return join(path, key) if key in m else join("range_sensor_defaults", key)

    if vals["min_m"] >= vals["max_m"]:  # type: ignore[operator]
        c.issue(origin("min_m"), f"must be < max_m ({vals['max_m']:g}), got {vals['min_m']:g}")
        return None
    if vals["no_target_m"] <= vals["max_m"]:  # type: ignore[operator]
        c.issue(origin("no_target_m"), "must be > max_m: it is the 'nothing in range' reading")
        return None
    return RangeSensorConfig(**vals)  # type: ignore[arg-type]


def _rates(c: Checker, value: Any) -> dict[str, float] | None:
    m = c.mapping(value, "rates_hz", RATE_TOPICS)
    if m is None:
        return None
    out = {t: c.number(m, "rates_hz", t, gt=0, le=1000) for t in RATE_TOPICS}
    return None if None in out.values() else out  # type: ignore[return-value]


def _sensors(c: Checker, d: dict[str, Any]) -> dict[str, RangeSensorConfig] | None:
    defaults: dict[str, float | None] = {}
    if "range_sensor_defaults" in d:
        given = c.mapping(d["range_sensor_defaults"], "range_sensor_defaults", (), _SENSOR_NUMBERS) or {}
        defaults = {k: c.number(given, "range_sensor_defaults", k, **b)
                    for k, b in _SENSOR_NUMBERS.items() if k in given}
    m = c.mapping(d.get("range_sensors"), "range_sensors", SENSOR_NAMES) if "range_sensors" in d else None
    if m is None:
        return None
    out = {s: _sensor(c, m[s], join("range_sensors", s), defaults) for s in SENSOR_NAMES if s in m}
    return None if None in out.values() or len(out) != len(SENSOR_NAMES) else out  # type: ignore[return-value]


def _firmware(c: Checker, d: dict[str, Any]) -> str:
    """The optional ``firmware`` key; a bare YAML number (``0.13``) is refused with the fix."""
    if "firmware" not in d:
        return FIRMWARES[0]
    v = d["firmware"]
    if isinstance(v, (int, float)) and not isinstance(v, bool) and str(v) in FIRMWARES:
        c.issue("firmware", f'write it as a string: firmware: "{v}" (YAML reads {v} as a number)')
    elif v not in FIRMWARES or not isinstance(v, str):
        c.issue("firmware", f"must be one of {', '.join(FIRMWARES)}; got {v!r}")
    elif v == "2019-06" and d.get("joint_states_default_on") is False:
        c.issue("joint_states_default_on", "firmware 2019-06 always publishes joint_states "
                                           "(it has no config service): set it to true")
    return v if isinstance(v, str) else FIRMWARES[0]


def _robot(c: Checker, d: dict[str, Any]) -> RobotConfig | None:
    c.mapping(d, "", _ROBOT_KEYS, ["range_sensor_defaults", "firmware", "cpu"])
    vals: dict[str, Any] = {"name": c.name(d, "", "name")}
    vals.update({k: c.number(d, "", k, **b) for k, b in _ROBOT_NUMBERS.items()})
    vals["serial_device"] = c.string(d, "", "serial_device")
    vals["serial_baud"] = c.choice(d, "", "serial_baud", SERIAL_BAUDS)
    vals["joint_states_default_on"] = c.boolean(d, "", "joint_states_default_on")
    vals["rates_hz"] = _rates(c, d["rates_hz"]) if "rates_hz" in d else None
    vals["range_sensors"] = _sensors(c, d)
    vals["firmware"] = _firmware(c, d)
    cpu = cpu_from_mapping(c, d["cpu"]) if "cpu" in d else CPU_PROFILES["host"]
    if c.issues or cpu is None or any(v is None for v in vals.values()):
        return None
    return RobotConfig(**vals, cpu=cpu)


# ---------------------------------------------------------------- fleet

def _controller(c: Checker, value: Any) -> ControllerConfig | None:
    m = c.mapping(value, "controller", ["horizon", *_CONTROLLER_NUMBERS], _CONTROLLER_OPTIONAL)
    if m is None:
        return None
    vals: dict[str, Any] = {"horizon": c.integer(m, "controller", "horizon", ge=1, le=1000)}
    vals.update({k: c.number(m, "controller", k, **b) for k, b in _CONTROLLER_NUMBERS.items()})
    if None in vals.values():
        return None
    options = {k: c.number(m, "controller", k, **b) for k, b in _CONTROLLER_OPTIONAL.items() if k in m}
    if None in options.values():
        return None
    vals.update(options)
    if vals["v_platoon"] >= vals["v_follow"]:
        c.issue("controller.v_platoon", f"must be < v_follow ({vals['v_follow']:g}) so followers can close "
                                        f"up to the platoon, got {vals['v_platoon']:g}")
        return None
    return ControllerConfig(**vals)


def _robot_names(c: Checker, value: Any) -> list[str] | None:
    if not isinstance(value, list):
        c.issue("robots", "expected a list of robot names, leader first")
        return None
    if not 2 <= len(value) <= 100:
        c.issue("robots", f"a platoon needs 2 to 100 robots, got {len(value)}")
        return None
    names: list[str] = []
    first: dict[str, int] = {}
    for i, v in enumerate(value):
        name = c.name_value(v, f"robots[{i}]")
        if name is not None and name in first:
            c.issue(f"robots[{i}]", f"duplicate robot name {name!r} (also robots[{first[name]}])")
            name = None
        if name is not None:
            first[name] = i
            names.append(name)
    return names if len(names) == len(value) else None


def _fleet_robot(c: Checker, value: Any, base_dir: Path) -> RobotConfig | None:
    if not isinstance(value, str) or not value.strip() or "\x00" in value:
        c.issue("robot", "expected the path of a robot file (relative to this fleet file's folder)")
        return None
    path = Path(value) if Path(value).is_absolute() else base_dir / value
    try:
        is_file = path.is_file()
    except OSError:
        is_file = False
    if not is_file:
        c.issue("robot", f"robot file not found: {path}")
        return None
    try:
        return load_robot(path)
    except ConfigError as exc:
        c.issues.extend(exc.issues)
        c.issue("robot", f"robot file {path} does not validate (see above)")
        return None


def _robot_params(c: Checker, value: Any, robots: list[str]) -> dict[str, dict[str, Any]] | None:
    """``robot_params``: per-robot overrides; unknown robots, unknown keys and keys of the
    other role (a follower's ``v_cap``, the leader's ``headway_s``) are errors."""
    if not isinstance(value, dict):
        c.mapping(value, "robot_params", ())
        return None
    out: dict[str, dict[str, Any]] = {}
    for name, given in value.items():
        if name not in robots:
            c.issue(join("robot_params", str(name)), f"unknown robot (this fleet's robots: {', '.join(robots)})")
            continue
        path = join("robot_params", name)
        role = "leader" if name == robots[0] else "follower"
        allowed = [k for k, who in ROBOT_PARAM_KEYS.items() if who in ("all", role)]
        o = c.mapping(given, path, (), ROBOT_PARAM_KEYS) if given is not None else {}
        if o is None:
            continue
        for key in o:
            if key in ROBOT_PARAM_KEYS and key not in allowed:
                who = "the leader" if ROBOT_PARAM_KEYS[key] == "leader" else "a follower"
                c.issue(join(path, key), f"only {who} has {key} ({name} is {'the leader' if role == 'leader' else 'a follower'})")
        vals = {k: c.number(o, path, k, **_ROBOT_PARAM_NUMBERS[k]) for k in o if k in allowed}
        out[name] = {k: v for k, v in vals.items() if v is not None}
    return out


def _origin(fleet: FleetConfig, index: int, key: str, default: str) -> str:
    """Where a robot's value comes from: its ``robot_params`` key, else the controller's."""
    name = fleet.robots[index]
    return f"robot_params.{name}.{key}" if key in fleet.robot_params.get(name, {}) else f"controller.{default}"


def _fleet_cross(c: Checker, fleet: FleetConfig) -> None:
    ctl, robot, v = fleet.controller, fleet.robot, fleet.vehicles
    gaps, speeds = fleet.start_gaps_m, fleet.start_speeds_mps
    if len(gaps) != v - 1:
        c.issue("start_gaps_m", f"expected {v - 1} gaps for {v} robots (gap i: robot i-1 to robot i), got {len(gaps)}")
    if len(speeds) != v:
        c.issue("start_speeds_mps", f"expected {v} speeds, one per robot, got {len(speeds)}")
    params = [fleet.params_of(i) for i in range(v)]
    for i, g in enumerate(gaps[: v - 1]):
        d = params[i + 1].d_safe_m
        if g <= d:
            c.issue(f"start_gaps_m[{i}]", f"start gap {i} ({g:g} m) must be > {_origin(fleet, i + 1, 'd_safe_m', 'd_safe_m')} "
                                          f"({d:g} m)")
    cap = params[0].v_cap
    for p in params[1:]:
        if p.v_set <= cap:  # type: ignore[operator]
            c.issue(_origin(fleet, p.index, "v_set", "v_follow"),
                    f"{fleet.robots[p.index]}'s set-point ({p.v_set:g}) must be > the leader's speed cap "
                    f"({cap:g}) so it can close up to the platoon")
        if p.fallback_v_mps > p.v_set:  # type: ignore[operator]
            c.issue(_origin(fleet, p.index, "fallback_v_mps", "v_lead"),
                    f"{fleet.robots[p.index]}'s fallback speed ({p.fallback_v_mps:g}) must be <= its set-point "
                    f"({p.v_set:g})")
    if fleet.scale == "robot":
        _speed_caps(c, fleet, params, robot.max_speed_mps)


def _speed_caps(c: Checker, fleet: FleetConfig, params: list, cap: float) -> None:
    """At robot scale no speed may exceed the robot's ``max_speed_mps``."""
    ctl = fleet.controller
    for key in ("v_lead", "v_follow", "v_platoon"):
        if getattr(ctl, key) > cap:
            c.issue(f"controller.{key}", f"{getattr(ctl, key):g} m/s exceeds the robot's max_speed_mps ({cap:g})")
    for p in params:
        for key in ("v_set", "v_cap", "fallback_v_mps"):
            value = getattr(p, key)
            if key in fleet.robot_params.get(fleet.robots[p.index], {}) and value > cap:
                c.issue(f"robot_params.{fleet.robots[p.index]}.{key}",
                        f"{value:g} m/s exceeds the robot's max_speed_mps ({cap:g})")
    for i, s in enumerate(fleet.start_speeds_mps):
        if s > cap:
            c.issue(f"start_speeds_mps[{i}]", f"{s:g} m/s exceeds the robot's max_speed_mps ({cap:g})")


def _fleet(c: Checker, d: dict[str, Any], base_dir: Path) -> FleetConfig | None:
    keys = ["kind", "name", "scale", "robot", "robots", "controller", "start_gaps_m", "start_speeds_mps"]
    c.mapping(d, "", keys, ["robot_params"])
    name = c.name(d, "", "name")
    scale = c.choice(d, "", "scale", ("full", "robot"))
    robot = _fleet_robot(c, d["robot"], base_dir) if "robot" in d else None
    robots = _robot_names(c, d["robots"]) if "robots" in d else None
    ctl = _controller(c, d["controller"]) if "controller" in d else None
    gaps = c.num_list(d, "", "start_gaps_m", min_len=1, max_len=99, gt=0, le=_MAX_LENGTH)
    speeds = c.num_list(d, "", "start_speeds_mps", min_len=2, max_len=100, ge=0, le=_MAX_SPEED)
    overrides = _robot_params(c, d["robot_params"], robots) if "robot_params" in d and robots is not None else {}
    if c.issues or None in (name, scale, robot, robots, ctl, gaps, speeds, overrides):
        return None
    fleet = FleetConfig(name, scale, robot, robots, ctl, gaps, speeds, overrides)  # type: ignore[arg-type]
    _fleet_cross(c, fleet)
    return None if c.issues else fleet


# ---------------------------------------------------------------- scenario

def _segments(c: Checker, value: Any, path: str) -> list[TramSegment] | None:
    if not isinstance(value, list) or not 1 <= len(value) <= 1000:
        c.issue(path, "expected a list of 1 to 1000 segments, each {until_s, speed_mps}")
        return None
    out: list[TramSegment] = []
    for i, item in enumerate(value):
        p = join(path, i)
        m = c.mapping(item, p, ["until_s", "speed_mps"])
        if m is None:
            continue
        until = c.number(m, p, "until_s", gt=0, le=_DAY_S)
        speed = c.number(m, p, "speed_mps", ge=0, le=_MAX_SPEED)
        if until is not None and out and until <= out[-1].until_s:
            c.issue(join(p, "until_s"), f"segments must end in increasing order; {until:g} <= {out[-1].until_s:g}")
            until = None
        if until is not None and speed is not None:
            out.append(TramSegment(until, speed))
    return out if len(out) == len(value) else None


def _leader(c: Checker, value: Any, duration: float | None) -> LeaderProfile | None:
    if not isinstance(value, dict):
        c.mapping(value, "leader", ["kind"])
        return None
    kind = c.choice(value, "leader", "kind", LEADER_KINDS) if "kind" in value else None
    if kind is None:
        if "kind" not in value:
            c.issue("leader.kind", f"required key is missing (one of {', '.join(LEADER_KINDS)})")
        return None
    used = _LEADER_KEYS[kind]
    others = {k for ks in _LEADER_KEYS.values() for k in ks} - set(used)
    for key in value:
        if key in others:
            c.issue(join("leader", key), f"not used by leader kind {kind!r} (it uses {', '.join(used)})")
    c.mapping({k: v for k, v in value.items() if k not in others}, "leader", ["kind", *used])
    vals: dict[str, Any] = {k: c.number(value, "leader", k, **_LEADER_NUMBERS[k]) for k in used if k != "segments"}
    if kind == "tram":
        vals["segments"] = _segments(c, value["segments"], "leader.segments") if "segments" in value else None
    if None in vals.values():
        return None
    _leader_cross(c, kind, vals, duration)
    return LeaderProfile(kind, **vals)


def _leader_cross(c: Checker, kind: str, vals: dict[str, Any], duration: float | None) -> None:
    if kind == "sinusoid" and vals["amplitude_mps"] > vals["speed_mps"]:
        c.issue("leader.amplitude_mps", f"must be <= speed_mps ({vals['speed_mps']:g}) so the set-point never "
                                        f"goes negative, got {vals['amplitude_mps']:g}")
    if duration is None:
        return
    if kind == "brake" and vals["brake_at_s"] >= duration:
        c.issue("leader.brake_at_s", f"must be < duration_s ({duration:g}), got {vals['brake_at_s']:g}")
    if kind == "tram" and vals["segments"][-1].until_s < duration:
        n = len(vals["segments"]) - 1
        c.issue(f"leader.segments[{n}].until_s", f"the last segment must reach duration_s ({duration:g}), "
                                                 f"got {vals['segments'][-1].until_s:g}")


def _scenario(c: Checker, d: dict[str, Any]) -> ScenarioConfig | None:
    c.mapping(d, "", ["kind", "name", "duration_s", "leader"], ["seed", "start_gaps_m", "start_speeds_mps"])
    name = c.name(d, "", "name")
    duration = c.number(d, "", "duration_s", gt=0, le=_DAY_S)
    leader = _leader(c, d["leader"], duration) if "leader" in d else None
    seed = c.integer(d, "", "seed", ge=0, le=2**63 - 1) if "seed" in d else 0
    gaps = c.num_list(d, "", "start_gaps_m", min_len=1, max_len=99, gt=0, le=_MAX_LENGTH)
    speeds = c.num_list(d, "", "start_speeds_mps", min_len=2, max_len=100, ge=0, le=_MAX_SPEED)
    if gaps is not None and speeds is not None and len(speeds) != len(gaps) + 1:
        c.issue("start_speeds_mps", f"expected {len(gaps) + 1} speeds for {len(gaps)} gaps, got {len(speeds)}")
    if c.issues or None in (name, duration, leader, seed):
        return None
    return ScenarioConfig(name, duration, leader, gaps, speeds, seed)  # type: ignore[arg-type]


# ---------------------------------------------------------------- entry points

def from_dict(data: Any, *, file: str = "<dict>", base_dir: str | Path | None = None,
              expect: str | None = None, lines: dict[str, int] | None = None) -> AnyConfig:
    """Validate already-parsed data (dispatching on ``kind``); raise :class:`ConfigError` with all issues.

    ``base_dir`` resolves a fleet's relative ``robot:`` path (default: the current folder).
    ``expect`` makes a different ``kind`` an error.
    """
    c = Checker(file, lines)
    if data is None:
        c.issue("(top)", "file is empty; expected a mapping starting with 'kind: robot|fleet|scenario'")
    elif not isinstance(data, dict):
        c.issue("(top)", f"expected a mapping with a 'kind:' key, got a {type(data).__name__}")
    elif "kind" not in data:
        c.issue("kind", f"required key is missing (one of {', '.join(expect and [expect] or KINDS)})")
    else:
        kind = c.choice(data, "", "kind", KINDS)
        if kind is not None and expect is not None and kind != expect:
            c.issue("kind", f"expected a {expect} file, got kind {kind!r}")
        elif kind is not None:
            base = Path(base_dir) if base_dir is not None else Path.cwd()
            result = {"robot": lambda: _robot(c, data), "fleet": lambda: _fleet(c, data, base),
                      "scenario": lambda: _scenario(c, data)}[kind]()
            if result is not None and not c.issues:
                return result
    raise ConfigError(c.issues or [ConfigIssue(file, "(top)", "does not validate")])


def _load(path: str | Path, expect: str | None) -> AnyConfig:
    data, lines = read_yaml(path)
    return from_dict(data, file=str(path), base_dir=Path(path).parent, expect=expect, lines=lines)


def load_robot(path: str | Path) -> RobotConfig:
    """Load and validate a robot file (``kind: robot``)."""
    return _load(path, "robot")  # type: ignore[return-value]


def load_fleet(path: str | Path) -> FleetConfig:
    """Load and validate a fleet file (``kind: fleet``) and the robot file it references."""
    return _load(path, "fleet")  # type: ignore[return-value]


def load_scenario(path: str | Path) -> ScenarioConfig:
    """Load and validate a scenario file (``kind: scenario``)."""
    return _load(path, "scenario")  # type: ignore[return-value]


def load_any(path: str | Path) -> AnyConfig | Placement:
    """Load any config file, choosing the kind from its top-level ``kind:`` key
    (a coordinator placement file too)."""
    data, lines = read_yaml(path)
    if isinstance(data, dict) and data.get("kind") == "placement":
        return placement_from_dict(data, file=str(path), lines=lines)
    return from_dict(data, file=str(path), base_dir=Path(path).parent, expect=None, lines=lines)


def bundled(relpath: str) -> Path:
    """Path of a file shipped in ``hw_config/``, e.g. ``bundled("fleets/platoon4-robot.yaml")``.

    Raises :class:`ConfigError` for a name that does not exist or leaves the package folder.
    """
    path = (_ROOT / relpath).resolve()
    if _ROOT not in path.parents or not path.is_file():
        available = sorted(str(p.relative_to(_ROOT)) for p in _ROOT.glob("*/*.yaml"))
        raise ConfigError([ConfigIssue(relpath, "(file)", f"no such bundled config; available: {', '.join(available)}")])
    return path


def resolve(value: str | Path, folder: str) -> Path:
    """A config named on a command line: a file path, or a bundled name in ``folder``.

    ``resolve("platoon4-robot", "fleets")`` is ``bundled("fleets/platoon4-robot.yaml")``.
    Anything that exists or ends in ``.yaml``/``.yml`` is taken as a file, so
    a mistyped file name is reported as a missing file, not as a missing name.
    """
    path = Path(value)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return path
    try:
        return bundled(f"{folder}/{value}.yaml")
    except ConfigError:
        names = ", ".join(sorted(p.stem for p in (_ROOT / folder).glob("*.yaml")))
        raise ConfigError([ConfigIssue(str(value), "(file)", f"no such file, nor a bundled name in {folder}/ "
                                                             f"(bundled: {names})")]) from None


def start_state(fleet: FleetConfig, scenario: ScenarioConfig) -> tuple[list[float], list[float]]:
    """The start gaps and speeds of ``scenario`` run with ``fleet`` (the scenario's override, else the fleet's)."""
    gaps = scenario.start_gaps_m if scenario.start_gaps_m is not None else fleet.start_gaps_m
    speeds = scenario.start_speeds_mps if scenario.start_speeds_mps is not None else fleet.start_speeds_mps
    where = f"scenario {scenario.name} with fleet {fleet.name}"
    issues = []
    if len(gaps) != fleet.vehicles - 1:
        issues.append(ConfigIssue(where, "start_gaps_m", f"expected {fleet.vehicles - 1} gaps, got {len(gaps)}"))
    if len(speeds) != fleet.vehicles:
        issues.append(ConfigIssue(where, "start_speeds_mps", f"expected {fleet.vehicles} speeds, got {len(speeds)}"))
    d_safe = [fleet.params_of(i + 1).d_safe_m for i in range(min(len(gaps), fleet.vehicles - 1))]
    issues += [ConfigIssue(where, f"start_gaps_m[{i}]", f"start gap {i} ({g:g} m) must be > d_safe_m "
                                                         f"({d:g} m)")
               for i, (g, d) in enumerate(zip(gaps, d_safe)) if g <= d]
    if issues:
        raise ConfigError(issues)
    return list(gaps), list(speeds)
