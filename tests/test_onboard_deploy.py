"""Deployment pieces: the systemd unit's commands are real, `pmpc doctor` says what is wrong."""

from __future__ import annotations

import configparser
import os
import shlex
from pathlib import Path

import pytest

from pmpc_app.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def _unit():
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str
    cp.read(ROOT / "deploy" / "pmpc-onboard.service")
    return cp


def _pmpc_argv(line: str) -> list[str]:
    env = {}
    for raw in (ROOT / "deploy" / "onboard.env.example").read_text().splitlines():
        if raw and not raw.startswith("#") and "=" in raw:
            k, v = raw.split("=", 1)
            env[k] = v
    argv = shlex.split(line)
    argv = [env.get(a[2:-1], a) if a.startswith("${") else a for a in argv]
    assert argv[:3] == ["/usr/bin/python3", "-m", "pmpc"]
    return argv[3:]


@pytest.mark.parametrize("key", ["ExecStart", "ExecStartPre"])
def test_unit_commands_parse_with_the_real_cli(key):
    svc = _unit()["Service"]
    args = build_parser().parse_args(_pmpc_argv(svc[key]))  # SystemExit on an unknown flag
    assert args.command in ("onboard", "doctor")


def test_unit_restarts_and_stops_with_sigterm():
    svc = _unit()["Service"]
    assert svc["Restart"] == "always" and svc["KillSignal"] == "SIGTERM"
    assert "dialout" in svc["SupplementaryGroups"]


def test_doctor_reports_missing_port_and_bad_keystore(tmp_path, capsys):
    # The robot file's port is diagnosed (a FAIL line among the others); a mistyped --port
    # is a command-line mistake instead (one line, exit 2: tests/test_onboard_cli.py).
    from hw_config import bundled

    robot = tmp_path / "robot.yaml"
    robot.write_text(bundled("robots/rosbot2.yaml").read_text().replace(
        "serial_device: /dev/ttyS1", f"serial_device: {tmp_path / 'ttyS1'}"))
    rc = main(["doctor", "--robot", str(robot), "--keystore", str(tmp_path / "nostore")])
    out = capsys.readouterr().out
    assert rc == 1
    assert "FAIL  serial port" in out and "does not exist" in out
    assert "FAIL  key store" in out


def test_doctor_accepts_a_pty_as_the_port(capsys):
    """A pty (what plant_sim serves) passes the device checks like /dev/ttyS1."""
    master, slave = os.openpty()
    try:
        rc = main(["doctor", "--port", os.ttyname(slave), "--offline"])
        assert rc == 0
        assert "ok    serial port" in capsys.readouterr().out
    finally:
        os.close(master)
        os.close(slave)


def test_reservoir_unit_command_parses_with_the_real_cli():
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str
    cp.read(ROOT / "deploy" / "pmpc-reservoir.service")
    svc = cp["Service"]
    args = build_parser().parse_args(_pmpc_argv(svc["ExecStart"]))  # SystemExit on an unknown flag
    assert args.command == "keys" and args.keys_command == "reservoir" and args.periods == 36000
    assert svc["StateDirectory"] == _unit()["Service"]["StateDirectory"]   # where pmpc onboard looks
