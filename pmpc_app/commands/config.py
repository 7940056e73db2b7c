"""``pmpc config``: check configuration files and show them as the programs see them."""

from __future__ import annotations

import argparse
import sys
from typing import Any

NAME = "config"
HELP = "validate robot/fleet/scenario/placement YAML files, or show one normalised"
DESCRIPTION = """\
Validate robot, fleet, scenario and coordinator placement YAML files (the kind
comes from each file's top-level 'kind:' key), or print one as the programs
see it.

  pmpc config check hw_config/fleets/*.yaml     ok line per good file, every issue otherwise
  pmpc config show hw_config/fleets/platoon4-robot.yaml

'check' exits 0 when every file validates and 2 otherwise.
"""


CHECK_DESCRIPTION = """\
Validate robot, fleet, scenario and placement YAML files (the kind comes from
each file's top-level 'kind:' key; a fleet's robot file is checked with it). Prints an ok
line per good file and, for a bad one, every problem with file, key path,
reason and line. Unknown keys, wrong types, out-of-range values, YAML
anchors/aliases and duplicate keys are all errors. Exits 0 when every file
validates, 2 otherwise.

  pmpc config check hw_config/fleets/*.yaml my-fleet.yaml
"""

SHOW_DESCRIPTION = """\
Print one robot, fleet, scenario or placement file as the programs see it: validated,
normalised to SI units, defaults filled in, a fleet's robot file inline, as
YAML (a shown robot or scenario loads back as the same configuration). Exits
2, every problem listed, when the file does not validate.

  pmpc config show hw_config/fleets/platoon4-robot.yaml
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``check`` and ``show`` sub-commands."""
    sub = parser.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    raw = argparse.RawDescriptionHelpFormatter
    check = sub.add_parser("check", help="validate files; exit 0 if all are good, 2 otherwise",
                           description=CHECK_DESCRIPTION, formatter_class=raw)
    check.add_argument("files", nargs="+", metavar="FILE", help="robot, fleet, scenario or placement YAML files")
    show = sub.add_parser("show", help="print the validated, normalised config (SI units) as YAML",
                          description=SHOW_DESCRIPTION, formatter_class=raw)
    show.add_argument("file", metavar="FILE", help="a robot, fleet, scenario or placement YAML file")


def _summary(cfg: Any) -> str:
    from hw_config import FleetConfig, RobotConfig
    from hw_config.placement import Placement, format_address

    if isinstance(cfg, Placement):
        return (f"placement: router {format_address(cfg.listen)}, {len(cfg.shards)} shards, "
                f"{len(cfg.fleets)} fleets")
    if isinstance(cfg, RobotConfig):
        return f"robot, {cfg.name}: {cfg.mass_kg:g} kg, max {cfg.max_speed_mps:g} m/s, {len(cfg.range_sensors)} range sensors"
    if isinstance(cfg, FleetConfig):
        return (f"fleet, {cfg.name}: {cfg.vehicles} {cfg.robot.name} robots, {cfg.scale} scale, "
                f"d_safe {cfg.controller.d_safe_m:g} m")
    return f"scenario, {cfg.name}: {cfg.duration_s:g} s, leader {cfg.leader.kind}"


def _check(files: list[str]) -> int:
    """Every file's verdict: ``ok: FILE (...)`` on stdout, each issue as an error line on stderr.

    It goes on past a bad file (the user wants every problem at once), so it
    prints the issues itself, in the CLI's error form, instead of raising.
    """
    from hw_config import ConfigError, load_any

    bad = 0
    for f in files:
        try:
            cfg = load_any(f)
        except ConfigError as exc:
            bad += 1
            for issue in exc.issues:
                print(f"pmpc config: error: {issue}", file=sys.stderr, flush=True)
        else:
            print(f"ok: {f} ({_summary(cfg)})", flush=True)
    return 2 if bad else 0


def _drop_none(value: Any) -> Any:
    """Leave out unused (None) fields so a shown robot or scenario loads back as it is."""
    if isinstance(value, dict):
        return {k: _drop_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_drop_none(v) for v in value]
    return value


def _show(file: str) -> int:
    import dataclasses

    import yaml

    from hw_config import FleetConfig, RobotConfig, load_any

    from hw_config.placement import Placement

    cfg = load_any(file)  # ConfigError is a UserError: the CLI prints its issues, exit 2
    if isinstance(cfg, Placement):
        print(f"# {file}: validated placement")
        print(yaml.safe_dump(cfg.to_dict(), sort_keys=False, default_flow_style=None, width=100), end="")
        return 0
    kind = "robot" if isinstance(cfg, RobotConfig) else "fleet" if isinstance(cfg, FleetConfig) else "scenario"
    data = _drop_none({"kind": kind, **dataclasses.asdict(cfg)})
    for robot in (data, data.get("robot")):  # a CPU profile's name is its `profile:` key in YAML
        if isinstance(robot, dict) and isinstance(robot.get("cpu"), dict):
            robot["cpu"] = {"profile": robot["cpu"].pop("name"), **robot["cpu"]}
    print(f"# {file}: validated {kind}, SI units" + (" (its robot file shown inline)" if kind == "fleet" else ""))
    print(yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100), end="")
    return 0


def run(args: argparse.Namespace) -> int:
    """Dispatch to ``check`` or ``show``."""
    if args.config_command == "check":
        return _check(args.files)
    return _show(args.file)
