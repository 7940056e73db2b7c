"""hw_config.loader: bundled files validate, every kind of mistake gives one clear issue."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hw_config import (
    ConfigError,
    FleetConfig,
    RobotConfig,
    ScenarioConfig,
    bundled,
    load_any,
    load_fleet,
    load_robot,
    load_scenario,
    start_state,
)

ROBOT = bundled("robots/rosbot2.yaml")
FLEETS = [f"fleets/platoon{v}-{s}.yaml" for v in (2, 4, 10) for s in ("full", "robot")]
SCENARIOS = [f"scenarios/{n}.yaml" for n in ("join", "brake", "sinusoid", "tram")]


def robot_text() -> str:
    return ROBOT.read_text()


def fleet_text(name: str = "fleets/platoon4-robot.yaml") -> str:
    """A bundled fleet with its robot path made absolute, so it can be written anywhere."""
    return bundled(name).read_text().replace("../robots/rosbot2.yaml", str(ROBOT))


def issues_of(tmp_path: Path, text: str, name: str = "case.yaml") -> list[tuple[str, str, str]]:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_any(path)
    return [(i.file, i.key_path, i.reason) for i in info.value.issues]


def one_issue(tmp_path: Path, text: str) -> tuple[str, str]:
    """The single issue of ``text`` as (key_path, reason); fails if there are 0 or several."""
    issues = issues_of(tmp_path, text)
    assert len(issues) == 1, issues
    file, key, reason = issues[0]
    assert file == str(tmp_path / "case.yaml")
    return key, reason


# ------------------------------------------------------------ bundled files

def test_bundled_robot_matches_design_facts() -> None:
    r = load_robot(ROBOT)
    assert (r.mass_kg, r.body_length_m, r.body_width_m) == (2.8, 0.20, 0.15)
    assert (r.wheel_diameter_m, r.track_width_m, r.encoder_ticks_per_rev) == (0.085, 0.215, 1632.7)
    assert (r.max_speed_mps, r.ramp_mps2, r.pid_rate_hz, r.watchdog_s) == (1.0, 1.5, 100.0, 1.0)
    assert 0.5 * 9.81 <= r.traction_accel_mps2 <= 0.7 * 9.81
    assert (r.serial_device, r.serial_baud, r.joint_states_default_on) == ("/dev/ttyS1", 500000, False)
    assert r.rates_hz == {"velocity": 20, "pose": 20, "joint_states": 20, "range": 10, "battery": 2.5}
    assert set(r.range_sensors) == {"fl", "fr", "rl", "rr"}
    fl, fr, rl, rr = (r.range_sensors[k] for k in ("fl", "fr", "rl", "rr"))
    assert (fl.x_m, fl.y_m, fl.yaw_deg) == (0.0926, 0.05, 12.5)
    assert (fr.x_m, fr.y_m, fr.yaw_deg) == (0.0926, -0.05, -12.5)
    assert (rl.x_m, rl.y_m, rl.yaw_deg) == (-0.0926, 0.05, 167.5)
    assert (rr.x_m, rr.y_m, rr.yaw_deg) == (-0.0926, -0.05, 192.5)
    for s in r.range_sensors.values():
        assert (s.min_m, s.max_m, s.fov_deg, s.noise_m, s.fail_rate, s.no_target_m) == (0.03, 0.9, 25, 0.005, 0, 8.19)


@pytest.mark.parametrize("name", FLEETS)
def test_bundled_fleets_validate(name: str) -> None:
    f = load_fleet(bundled(name))
    v = int(name.split("platoon")[1].split("-")[0])
    assert isinstance(f, FleetConfig) and f.vehicles == v == len(f.robots)
    assert f.robots == [f"r{i}" for i in range(1, v + 1)]
    assert f.robot == load_robot(ROBOT)
    assert len(f.start_gaps_m) == v - 1 and len(f.start_speeds_mps) == v
    assert f.start_speeds_mps == [f.controller.v_lead] + [f.controller.v_follow] * (v - 1)


def test_full_scale_fleet_is_the_thesis() -> None:
    f = load_fleet(bundled("fleets/platoon4-full.yaml"))
    c = f.controller
    assert (c.horizon, c.dt_s, c.q_lead, c.q_follow, c.r) == (10, 0.1, 15, 11, 1)
    assert (c.v_lead, c.v_follow, c.v_platoon, c.d_safe_m, c.delta) == (13, 15.725, 14, 10, 0.01)
    assert f.start_gaps_m == [13, 15, 15]  # follower i at -(13 + 15 (i-2)) m


@pytest.mark.parametrize("v", [2, 4, 10])
def test_robot_scale_is_full_scale_over_20(v: int) -> None:
    full = load_fleet(bundled(f"fleets/platoon{v}-full.yaml"))
    robot = load_fleet(bundled(f"fleets/platoon{v}-robot.yaml"))
    fc, rc = full.controller, robot.controller
    for key in ("v_lead", "v_follow", "v_platoon", "d_safe_m", "delta"):
        assert getattr(rc, key) == getattr(fc, key) / 20, key
    for key in ("horizon", "dt_s", "q_lead", "q_follow", "r"):
        assert getattr(rc, key) == getattr(fc, key), key
    assert robot.start_gaps_m == [g / 20 for g in full.start_gaps_m]
    assert robot.start_speeds_mps == [s / 20 for s in full.start_speeds_mps]
    assert (full.scale, robot.scale) == ("full", "robot")


@pytest.mark.parametrize("v", [2, 4, 10])
def test_string_stability_options_only_at_robot_scale(v: int) -> None:
    full = load_fleet(bundled(f"fleets/platoon{v}-full.yaml")).controller
    robot = load_fleet(bundled(f"fleets/platoon{v}-robot.yaml")).controller
    assert (full.headway_s, full.follow_margin_mps) == (0.0, None)   # the thesis's controller
    assert (robot.headway_s, robot.follow_margin_mps) == (0.1, 0.1)


@pytest.mark.parametrize("name", SCENARIOS)
def test_bundled_scenarios_validate(name: str) -> None:
    s = load_scenario(bundled(name))
    assert isinstance(s, ScenarioConfig) and s.start_gaps_m is None and s.seed == 0
    assert s.leader.setpoint(0.0) == pytest.approx(0.65)


def test_setpoints_follow_their_definitions() -> None:
    brake = load_scenario(bundled("scenarios/brake.yaml")).leader
    assert [brake.setpoint(t) for t in (0, 9.99, 10)] == [0.65, 0.65, 0.65]
    assert brake.setpoint(10.2) == pytest.approx(0.65 - 1.5 * 0.2)
    assert brake.setpoint(10.5) == 0.0 and brake.setpoint(29) == 0.0
    sine = load_scenario(bundled("scenarios/sinusoid.yaml")).leader
    assert sine.setpoint(1.25) == pytest.approx(0.75)   # quarter period: mean + amplitude
    assert sine.setpoint(3.75) == pytest.approx(0.55)
    assert sine.setpoint(5.0) == pytest.approx(0.65)
    tram = load_scenario(bundled("scenarios/tram.yaml")).leader
    assert [tram.setpoint(t) for t in (0, 59.9, 60, 79.9, 80, 94.9, 95, 119.9, 120, 180, 500)] == \
        [0.65, 0.65, 0.35, 0.35, 0.0, 0.0, 0.35, 0.35, 0.65, 0.65, 0.65]
    assert tram.scaled(20).setpoint(0) == pytest.approx(13.0)
    assert brake.scaled(20).brake_decel_mps2 == 30.0 and brake.scaled(20).brake_at_s == 10.0


def test_load_any_dispatches_on_kind() -> None:
    assert isinstance(load_any(ROBOT), RobotConfig)
    assert isinstance(load_any(bundled(FLEETS[0])), FleetConfig)
    assert isinstance(load_any(bundled(SCENARIOS[0])), ScenarioConfig)


def test_wrong_kind_for_loader() -> None:
    with pytest.raises(ConfigError) as info:
        load_robot(bundled("fleets/platoon2-robot.yaml"))
    [issue] = info.value.issues
    assert issue.key_path == "kind" and "expected a robot file" in issue.reason


def test_bundled_refuses_missing_and_escaping_names() -> None:
    for rel in ("fleets/nope.yaml", "../pyproject.toml"):
        with pytest.raises(ConfigError):
            bundled(rel)


def test_start_state_uses_override_and_checks_it() -> None:
    fleet = load_fleet(bundled("fleets/platoon4-robot.yaml"))
    scen = load_scenario(bundled("scenarios/join.yaml"))
    assert start_state(fleet, scen) == (fleet.start_gaps_m, fleet.start_speeds_mps)
    from dataclasses import replace
    with pytest.raises(ConfigError) as info:
        start_state(fleet, replace(scen, start_gaps_m=[0.6, 0.4, 0.7]))
    assert [i.key_path for i in info.value.issues] == ["start_gaps_m[1]"]


# ------------------------------------------------------------ one mistake, one issue

def test_issue_str_format(tmp_path: Path) -> None:
    (tmp_path / "case.yaml").write_text(robot_text().replace("mass_kg: 2.8", "mass_kg: -2.8"))
    with pytest.raises(ConfigError) as info:
        load_robot(tmp_path / "case.yaml")
    assert str(info.value.issues[0]) == f"{tmp_path / 'case.yaml'}: mass_kg: must be > 0, got -2.8 (line 7)"
    assert info.value.lines == [str(info.value.issues[0])]


def test_malformed_yaml_names_line_and_column(tmp_path: Path) -> None:
    key, reason = one_issue(tmp_path, robot_text().replace("mass_kg: 2.8", "mass_kg: [2.8"))
    assert key == "(yaml)" and "malformed YAML at line" in reason and "column" in reason


@pytest.mark.parametrize("old,new,key,fragment", [
    ("mass_kg: 2.8", "mass_kg: -2.8", "mass_kg", "must be > 0"),
    ("mass_kg: 2.8", "mass_kg: heavy", "mass_kg", "expected a number, got the string 'heavy'"),
    ("mass_kg: 2.8", "mass_kg: true", "mass_kg", "expected a number, got a boolean"),
    ("mass_kg: 2.8", "mass_kg: 1e308", "mass_kg", "must be <= 1000"),
    ("mass_kg: 2.8", "mass_kg: 1.0e+400", "mass_kg", "finite"),
    ("mass_kg: 2.8", "mass_kg: .nan", "mass_kg", "finite"),
    ("mass_kg: 2.8", "mass_kg: -.inf", "mass_kg", "finite"),
    ("mass_kg: 2.8", "mass_kg: 100000000000000000000000000000000000000000000000000" + "0" * 400,
     "mass_kg", "too large"),
    ("watchdog_s: 1.0\n", "", "watchdog_s", "required key is missing"),
    ("mass_kg: 2.8", "mass_kg: 2.8\nmass_kgs: 3", "mass_kgs", "did you mean 'mass_kg'"),
    ("mass_kg: 2.8", "mass_kg: 2.8\nmass_kg: 3", "mass_kg", "duplicate key"),
    ("serial_baud: 500000", "serial_baud: 500001", "serial_baud", "must be one of"),
    ("serial_baud: 500000", "serial_baud: 525000.0", "serial_baud", "must be one of"),
    ("joint_states_default_on: false", "joint_states_default_on: 0", "joint_states_default_on", "true or false"),
    ("fail_rate: 0.0", "fail_rate: 1.5", "range_sensor_defaults.fail_rate", "must be <= 1"),
    ("min_m: 0.03", "min_m: 0.95", "range_sensor_defaults.min_m", "must be < max_m (0.9), got 0.95"),
    ("fl: {x_m: 0.0926,", "fl: {min_m: 0.95, x_m: 0.0926,", "range_sensors.fl.min_m", "must be < max_m"),
    ("battery: 2.5", "battery: 0", "rates_hz.battery", "must be > 0"),
    ("  battery: 2.5", "  battery: 2.5\n  batery: 3", "rates_hz.batery", "did you mean 'battery'"),
    ("fl: {x_m: 0.0926,", "fl: {x_m: far,", "range_sensors.fl.x_m", "expected a number"),
    ("kind: robot", "kind: robots", "kind", "must be one of robot, fleet, scenario"),
])
def test_robot_mistakes_give_one_issue(tmp_path: Path, old: str, new: str, key: str, fragment: str) -> None:
    text = robot_text()
    assert old in text
    got_key, reason = one_issue(tmp_path, text.replace(old, new, 1))
    assert got_key == key and fragment in reason, reason


@pytest.mark.parametrize("old,new,key,fragment", [
    ("robots: [r1, r2, r3, r4]", "robots: [r1]", "robots", "2 to 100 robots, got 1"),
    ("d_safe_m: 0.5", "d_safe_m: 0.7", "start_gaps_m[0]", "start gap 0 (0.65 m) must be > controller.d_safe_m"),
    ("robots: [r1, r2, r3, r4]", "robots: [r1, r2, r2, r4]", "robots[2]", "duplicate robot name 'r2'"),
    ("robots: [r1, r2, r3, r4]", "robots: [r1, r2, R3, r4]", "robots[2]", "lower-case"),
    ("start_gaps_m: [0.65, 0.75, 0.75]", "start_gaps_m: [0.65, 0.75]", "start_gaps_m", "expected 3 gaps"),
    ("v_platoon: 0.7", "v_platoon: 0.8", "controller.v_platoon", "must be < v_follow"),
    ("v_platoon: 0.7", "v_platoon: 0", "controller.v_platoon", "must be > 0"),
    ("horizon: 10", "horizon: 10.5", "controller.horizon", "whole number"),
    ("d_safe_m: 0.5", "d_safe_n: 0.5", "controller.d_safe_n", "did you mean 'd_safe_m' (which is missing)?"),
    ("scale: robot", "scale: tiny", "scale", "must be one of full, robot"),
    ("headway_s: 0.1 ", "headway_s: -0.1 ", "controller.headway_s", "must be >= 0"),
    ("follow_margin_mps: 0.1 ", "follow_margin_mps: 0 ", "controller.follow_margin_mps", "must be > 0"),
    ("headway_s: 0.1 ", "headway: 0.1 ", "controller.headway", "did you mean 'headway_s'?"),
    ("0.78625, 0.78625, 0.78625]", "0.78625, 1.5, 0.78625]", "start_speeds_mps[2]", "exceeds the robot's max_speed"),
])
def test_fleet_mistakes_give_one_issue(tmp_path: Path, old: str, new: str, key: str, fragment: str) -> None:
    text = fleet_text()
    assert old in text
    got_key, reason = one_issue(tmp_path, text.replace(old, new, 1))
    assert got_key == key and fragment in reason, reason


def test_fleet_robot_path_is_relative_to_the_fleet_file(tmp_path: Path) -> None:
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "bot.yaml").write_text(robot_text())
    (tmp_path / "fleets").mkdir()
    text = bundled("fleets/platoon2-robot.yaml").read_text().replace("../robots/rosbot2.yaml", "../robots/bot.yaml")
    (tmp_path / "fleets" / "f.yaml").write_text(text)
    assert load_fleet(tmp_path / "fleets" / "f.yaml").robot.mass_kg == 2.8
    key, reason = one_issue(tmp_path, text)  # case.yaml in tmp_path: ../robots/bot.yaml does not exist
    assert key == "robot" and "robot file not found" in reason


def test_fleet_reports_the_robot_files_own_issues(tmp_path: Path) -> None:
    bad_robot = tmp_path / "bot.yaml"
    bad_robot.write_text(robot_text().replace("mass_kg: 2.8", "mass_kg: 0"))
    issues = issues_of(tmp_path, fleet_text().replace(str(ROBOT), str(bad_robot)))
    assert (str(bad_robot), "mass_kg", "must be > 0, got 0 (line 7)") in issues
    assert [i[1] for i in issues if i[0] != str(bad_robot)] == ["robot"]


@pytest.mark.parametrize("old,new,key,fragment", [
    ("brake_at_s: 10.0", "brake_at_s: 40", "leader.brake_at_s", "must be < duration_s"),
    ("brake_decel_mps2: 1.5", "brake_decel_mps2: -1", "leader.brake_decel_mps2", "must be > 0"),
    ("brake_decel_mps2: 1.5", "brake_decel_mps2: 1.5\n  amplitude_mps: 0.1", "leader.amplitude_mps",
     "not used by leader kind 'brake'"),
    ("kind: brake", "kind: stop", "leader.kind", "must be one of constant, brake, sinusoid, tram"),
    ("duration_s: 30", "duration_s: 0", "duration_s", "must be > 0"),
    ("seed: 0", "seed: -1", "seed", "between 0 and"),
])
def test_scenario_mistakes_give_one_issue(tmp_path: Path, old: str, new: str, key: str, fragment: str) -> None:
    text = bundled("scenarios/brake.yaml").read_text()
    assert old in text
    got_key, reason = one_issue(tmp_path, text.replace(old, new, 1))
    assert got_key == key and fragment in reason, reason


def test_tram_segments_must_increase_and_cover_the_run(tmp_path: Path) -> None:
    text = bundled("scenarios/tram.yaml").read_text()
    key, reason = one_issue(tmp_path, text.replace("until_s: 80,", "until_s: 50,"))
    assert key == "leader.segments[1].until_s" and "increasing" in reason
    key, reason = one_issue(tmp_path, text.replace("until_s: 180,", "until_s: 170,"))
    assert key == "leader.segments[4].until_s" and "must reach duration_s" in reason


def test_sinusoid_amplitude_bounded_by_mean(tmp_path: Path) -> None:
    text = bundled("scenarios/sinusoid.yaml").read_text()
    key, reason = one_issue(tmp_path, text.replace("amplitude_mps: 0.1", "amplitude_mps: 0.9"))
    assert key == "leader.amplitude_mps" and "never goes negative" in reason


# ------------------------------------------------------------ hostile YAML

def test_alias_bomb_is_refused_without_expanding(tmp_path: Path) -> None:
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, 9):
        prev, cur = chr(ord("a") + i - 1), chr(ord("a") + i)
        lines.append(f"{cur}: &{cur} [{', '.join(['*' + prev] * 9)}]")
    key, reason = one_issue(tmp_path, "kind: robot\n" + "\n".join(lines) + "\n")
    assert key == "a" and "anchors and aliases are not allowed" in reason


def test_plain_alias_is_refused(tmp_path: Path) -> None:
    text = robot_text().replace("body_width_m: 0.15", "body_width_m: &w 0.15\ntrack_width_m: *w", 1)
    text = text.replace("track_width_m: 0.215\n", "", 1)
    key, reason = one_issue(tmp_path, text)
    assert key == "body_width_m" and "anchors" in reason


def test_merge_key_is_refused(tmp_path: Path) -> None:
    key, reason = one_issue(tmp_path, robot_text().replace("rates_hz:\n", "rates_hz:\n  <<: {pose: 20}\n"))
    assert key == "rates_hz" and "merge keys" in reason


def test_several_errors_are_all_reported(tmp_path: Path) -> None:
    text = robot_text().replace("mass_kg: 2.8", "mass_kg: -1").replace("watchdog_s: 1.0\n", "")
    text = text.replace("serial_baud: 500000", "serial_baud: fast").replace("  pose: 20", "  pose: 20\n  posse: 1")
    text = text.replace("rr: {x_m: -0.0926", "rr: {x_m: .nan")
    issues = issues_of(tmp_path, text)
    assert sorted(i[1] for i in issues) == sorted(
        ["mass_kg", "watchdog_s", "serial_baud", "rates_hz.posse", "range_sensors.rr.x_m"])


def test_fleet_with_several_errors(tmp_path: Path) -> None:
    text = fleet_text().replace("d_safe_m: 0.5", "d_safe_m: 0.7").replace("r: 1 ", "r: -1 ")
    text = text.replace("robots: [r1, r2, r3, r4]", "robots: [r1, r2, r3, r4]\nextra: 1")
    # d_safe is fine but r is bad: the controller is unusable, so gaps are not cross-checked.
    keys = sorted(i[1] for i in issues_of(tmp_path, text))
    assert keys == ["controller.r", "extra"]


@pytest.mark.parametrize("content,fragment", [
    (b"", "file is empty"),
    (b"# nothing\n", "file is empty"),
    (b"\x7fELF\x00\x00binary", "binary data"),
    (b"kind: robot\n\xff\xfe", "not UTF-8"),
    (b"- a\n- b\n", "expected a mapping"),
    (b"kind: robot\n---\nkind: fleet\n", "malformed YAML"),
    (b"a: \x07", "malformed YAML"),
    (b"[" * 5000, "nested deeper"),
    (b"kind: x\n" + b"#" * (1 << 20), "larger than 1024 KiB"),
    (b"kind: scenario\nname: !!python/object/apply:os.system [ls]\n", "malformed YAML"),
])
def test_junk_files_give_one_issue(tmp_path: Path, content: bytes, fragment: str) -> None:
    path = tmp_path / "case.yaml"
    path.write_bytes(content)
    with pytest.raises(ConfigError) as info:
        load_any(path)
    assert len(info.value.issues) == 1 and fragment in info.value.issues[0].reason, info.value.issues


def test_missing_file_and_directory(tmp_path: Path) -> None:
    for path, fragment in ((tmp_path / "nope.yaml", "no such file"), (tmp_path, "directory")):
        with pytest.raises(ConfigError) as info:
            load_any(path)
        [issue] = info.value.issues
        assert issue.file == str(path) and fragment in issue.reason


def test_yaml12_floats_are_numbers(tmp_path: Path) -> None:
    text = robot_text().replace("noise_m: 0.005", "noise_m: 5e-3")
    path = tmp_path / "r.yaml"
    path.write_text(text)
    assert all(math.isclose(s.noise_m, 0.005) for s in load_robot(path).range_sensors.values())


def _with_robot_params(section: str) -> str:
    return fleet_text() + "\nrobot_params:\n" + section


def test_robot_params_override_the_controller_defaults_for_that_robot_only(tmp_path: Path) -> None:
    path = tmp_path / "f.yaml"
    path.write_text(_with_robot_params("  r1: {q: 14, v_cap: 0.69}\n  r3: {q: 9, v_set: 0.75, d_safe_m: 0.55, "
                                       "r: 2, headway_s: 0.2, follow_margin_mps: 0.05, fallback_v_mps: 0.6}\n"))
    f = load_fleet(path)
    p = [f.params_of(i) for i in range(4)]
    assert (p[0].q, p[0].v_cap, p[0].v_set) == (14, 0.69, 0.65)
    assert (p[2].q, p[2].r, p[2].v_set, p[2].d_safe_m, p[2].headway_s, p[2].follow_margin_mps,
            p[2].fallback_v_mps) == (9, 2, 0.75, 0.55, 0.2, 0.05, 0.6)
    assert p[1] == p[3].__class__(**{**p[3].__dict__, "index": 1})  # r2 and r4 keep the defaults
    assert (p[1].q, p[1].v_set, p[1].d_safe_m, p[1].fallback_v_mps) == (11, 0.78625, 0.5, 0.65)


def test_followers_fallback_speed_is_the_controllers_not_the_leaders_set_point(tmp_path: Path) -> None:
    """controller.fallback_v_mps is the followers' own value; absent, it falls back to v_lead."""
    path = tmp_path / "f.yaml"
    path.write_text(fleet_text().replace("fallback_v_mps: 0.65", "fallback_v_mps: 0.6").replace(
        "v_lead: 0.65", "v_lead: 0.62"))
    f = load_fleet(path)
    assert [f.params_of(i).fallback_v_mps for i in range(4)] == [None, 0.6, 0.6, 0.6]
    text = "\n".join(line for line in fleet_text().splitlines() if not line.strip().startswith("fallback_v_mps"))
    path.write_text(text.replace("v_lead: 0.65", "v_lead: 0.62"))
    assert load_fleet(path).params_of(2).fallback_v_mps == 0.62


@pytest.mark.parametrize("section, key, fragment", [
    ("  r9: {q: 3}\n", "robot_params.r9", "unknown robot (this fleet's robots: r1, r2, r3, r4)"),
    ("  r2: {mass_kg: 3}\n", "robot_params.r2.mass_kg", "unknown key"),
    ("  r2: {v_cap: 0.6}\n", "robot_params.r2.v_cap", "only the leader has v_cap (r2 is a follower)"),
    ("  r1: {headway_s: 0.2}\n", "robot_params.r1.headway_s", "only a follower has headway_s (r1 is the leader)"),
    ("  r2: {q: -1}\n", "robot_params.r2.q", "must be > 0"),
    ("  r2: {v_set: 0.68}\n", "robot_params.r2.v_set", "must be > the leader's speed cap (0.7)"),
    ("  r2: {fallback_v_mps: 0.8}\n", "robot_params.r2.fallback_v_mps", "must be <= its set-point (0.78625)"),
    ("  r2: {d_safe_m: 0.7}\n", "start_gaps_m[0]", "must be > robot_params.r2.d_safe_m (0.7 m)"),
    ("  r2: {v_set: 1.5}\n", "robot_params.r2.v_set", "exceeds the robot's max_speed_mps"),
    ("  r2: [1, 2]\n", "robot_params.r2", "expected a mapping"),
])
def test_robot_params_mistakes_give_one_issue(tmp_path: Path, section: str, key: str, fragment: str) -> None:
    got_key, reason = one_issue(tmp_path, _with_robot_params(section))
    assert got_key == key and fragment in reason
