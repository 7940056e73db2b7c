"""``pmpc sim``: bad input is a one-line error; a run prints the ptys and stops on SIGTERM."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from pmpc.cli import main


@pytest.mark.parametrize("argv", [
    ["sim", "--fleet", "no-such-fleet", "--scenario", "join"],
    ["sim", "--fleet", "platoon4-full", "--scenario", "join"],
    ["sim", "--fleet", "platoon2-robot", "--scenario", "join", "--duration", "0"],
    ["sim", "--fleet", "platoon2-robot", "--scenario", "join", "--period", "0.07"],
    ["sim", "--fleet", "platoon2-robot", "--scenario", "join", "--trace", "/no/such/dir/t.jsonl"],
])
def test_bad_input_is_user_error(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("pmpc sim: error:") and "Traceback" not in err


def test_run_prints_ptys_and_exits_on_sigterm(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "pmpc", "sim", "--fleet", "platoon2-robot",
                             "--scenario", "join", "--links", str(tmp_path), "--trace", str(tmp_path / "t.jsonl")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = [proc.stdout.readline() for _ in range(3)]
    assert lines[0].split()[0] == "r1" and lines[0].split()[1].startswith("/dev/pts/")
    assert lines[1].split()[2] == str(tmp_path / "r2")
    assert (tmp_path / "r1").is_symlink()
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert "done:" in out
    assert not (tmp_path / "r1").exists()  # links removed
    assert '"kind":"end"' in (tmp_path / "t.jsonl").read_text().splitlines()[-1]
