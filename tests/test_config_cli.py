"""``pmpc config check`` / ``show``: output lines and exit codes, never a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from hw_config import bundled, load_robot, load_scenario
from pmpc_app.cli import main

ALL = [str(p) for p in sorted(Path(bundled("robots/rosbot2.yaml")).parents[1].glob("*/*.yaml"))]


def test_check_all_bundled_ok(capsys: pytest.CaptureFixture[str]) -> None:
    assert len(ALL) == 14  # rosbot2-fw2019, -fw016 and -microros: the other firmware builds
    assert main(["config", "check", *ALL]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out == [line for line in out if line.startswith("ok: ")] and len(out) == 14
    assert f"ok: {bundled('fleets/platoon4-robot.yaml')} (fleet, platoon4-robot: 4 rosbot2 robots, robot scale, " \
           f"d_safe 0.5 m)" in out


def test_check_reports_every_issue_and_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    text = bundled("robots/rosbot2.yaml").read_text().replace("mass_kg: 2.8", "mass_kg: -1")
    bad.write_text(text.replace("watchdog_s: 1.0\n", ""))
    good = str(bundled("scenarios/join.yaml"))
    assert main(["config", "check", good, str(bad)]) == 2
    cap = capsys.readouterr()
    assert cap.out.splitlines()[0].startswith(f"ok: {good} (scenario, join")
    assert sorted(cap.err.splitlines()) == [f"pmpc config: error: {bad}: mass_kg: must be > 0, got -1 (line 7)",
                                            f"pmpc config: error: {bad}: watchdog_s: required key is missing"]


def test_check_junk_gives_one_line_each(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    empty, binary = tmp_path / "empty.yaml", tmp_path / "junk.bin"
    empty.write_bytes(b"")
    binary.write_bytes(bytes(range(256)))
    files = [str(tmp_path / "missing.yaml"), str(tmp_path), str(empty), str(binary)]
    assert main(["config", "check", *files]) == 2
    cap = capsys.readouterr()
    lines = cap.err.splitlines()
    assert len(lines) == 4 and cap.out == "" and "Traceback" not in cap.err
    for f, line in zip(files, lines):
        assert line.startswith(f"pmpc config: error: {f}: ")
    assert lines[0] == f"pmpc config: error: {files[0]}: no such file"


def test_show_prints_yaml_that_loads_back(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for rel, loader in (("robots/rosbot2.yaml", load_robot), ("scenarios/tram.yaml", load_scenario)):
        assert main(["config", "show", str(bundled(rel))]) == 0
        shown = tmp_path / "shown.yaml"
        shown.write_text(capsys.readouterr().out)
        assert loader(shown) == loader(bundled(rel))


def test_show_fleet_inlines_the_robot(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show", str(bundled("fleets/platoon2-full.yaml"))]) == 0
    data = yaml.safe_load(capsys.readouterr().out)
    assert data["kind"] == "fleet" and data["robot"]["mass_kg"] == 2.8
    assert data["controller"]["v_follow"] == 15.725 and data["start_gaps_m"] == [13.0]


def test_show_bad_file_is_one_error_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show", str(tmp_path / "nope.yaml")]) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err == f"pmpc config: error: {tmp_path / 'nope.yaml'}: no such file\n"


def test_subprocess_exit_codes(tmp_path: Path) -> None:
    ok = subprocess.run([sys.executable, "-m", "pmpc", "config", "check", ALL[0]], capture_output=True, text=True)
    assert ok.returncode == 0 and ok.stdout.startswith("ok: ")
    (tmp_path / "x.yaml").write_text("kind: fleet\nrobots: [r1]\n")
    bad = subprocess.run([sys.executable, "-m", "pmpc", "config", "check", str(tmp_path / "x.yaml")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert f"pmpc config: error: {tmp_path / 'x.yaml'}: robots: a platoon needs 2 to 100 robots, got 1 (line 2)" \
        in bad.stderr.splitlines()


@pytest.mark.parametrize("value, reason", [
    ('"0.7"', "firmware: must be one of 0.13, 2019-06, 0.9, 0.16, micro-ros-0.x; got '0.7' (line 4)"),
    ("0.13", 'firmware: write it as a string: firmware: "0.13" (YAML reads 0.13 as a number) (line 4)'),
])
def test_the_firmware_field_is_validated(tmp_path: Path, capsys: pytest.CaptureFixture[str], value, reason) -> None:
    bad = tmp_path / "robot.yaml"
    bad.write_text(bundled("robots/rosbot2.yaml").read_text().replace("kind: robot\n", f"kind: robot\nfirmware: {value}\n"))
    assert main(["config", "check", str(bad)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"pmpc config: error: {bad}: {reason}"]


def test_june_2019_firmware_needs_joint_states_on(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "robot.yaml"
    bad.write_text(bundled("robots/rosbot2-fw2019.yaml").read_text().replace(
        "joint_states_default_on: true", "joint_states_default_on: false"))
    assert main(["config", "check", str(bad)]) == 2
    out = capsys.readouterr().err
    assert f"pmpc config: error: {bad}: joint_states_default_on: firmware 2019-06 always publishes joint_states" in out and "(line " in out
    assert load_robot(bundled("robots/rosbot2.yaml")).firmware == "0.13"  # the default when absent


@pytest.mark.parametrize("argv, missing, what", [
    (["provision", "--fleet", "{m}.yaml", "--out", "{t}/out"], "{m}.yaml", "no such file"),
    (["sim", "--fleet", "{m}.yaml", "--scenario", "join"], "{m}.yaml", "no such file"),
    (["config", "check", "{m}.yaml"], "{m}.yaml", "no such file"),
    (["config", "show", "{m}.yaml"], "{m}.yaml", "no such file"),
    (["onboard", "--robot", "{m}.yaml", "--keystore", "{t}", "--coordinator", "127.0.0.1:1"], "{m}.yaml",
     "no such file"),
    (["keys", "show", "{m}"], "{m}", "no such directory"),
    (["coordinator", "serve", "--bundle", "{m}"], "{m}", "no such directory"),
])
def test_a_missing_file_reads_the_same_in_every_command(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                        argv, missing, what) -> None:
    """One form everywhere: ``pmpc CMD: error: PATH: no such file`` (or directory), exit 2."""
    fill = {"m": str(tmp_path / "missing"), "t": str(tmp_path)}
    assert main([a.format(**fill) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err == f"pmpc {argv[0]}: error: {missing.format(**fill)}: {what}\n"


def test_provision_names_the_fleet_ca_fingerprint_as_keys_show_does(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["provision", "--fleet", "platoon2-robot", "--out", str(tmp_path / "f"), "--key-bits", "1024"]) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("fingerprint"))
    assert main(["keys", "show", str(tmp_path / "f" / "coordinator")]) == 0
    shown = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("fingerprint"))
    assert line.endswith("(fleet CA)") and line == shown


PLACEMENT = Path(__file__).resolve().parents[1] / "deploy" / "placement.example.yaml"


def test_a_placement_file_is_checked_and_shown_like_the_others(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    from hw_config.placement import load_placement

    assert main(["config", "check", str(PLACEMENT)]) == 0
    assert capsys.readouterr().out == (f"ok: {PLACEMENT} (placement: router 0.0.0.0:7443, 2 shards, 2 fleets)\n")
    assert main(["config", "show", str(PLACEMENT)]) == 0
    shown = tmp_path / "shown.yaml"
    shown.write_text(capsys.readouterr().out)
    assert load_placement(shown) == load_placement(PLACEMENT)
    bad = tmp_path / "bad.yaml"
    bad.write_text(PLACEMENT.read_text().replace("standby: s2}", "standby: s9}"))
    assert main(["config", "check", str(bad)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"pmpc config: error: {bad}:") and "fleets.platoon4-robot.standby" in err[0]
