"""``pmpc sim``: bad input is a one-line error; a run prints the ptys and stops on SIGTERM."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from pmpc_app.cli import main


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


def _sim(tmp_path, *extra):
    return subprocess.Popen([sys.executable, "-m", "pmpc", "sim", "--fleet", "platoon2-robot", "--scenario", "join",
                             "--links", str(tmp_path), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_realtime_says_which_boards_it_waits_for(tmp_path):
    proc = _sim(tmp_path, "--realtime")
    lines = [proc.stdout.readline() for _ in range(5)]  # r1, r2, running, two waiting lines (1 s apart)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    waiting = [ln for ln in lines if ln.startswith("waiting for")]
    assert len(waiting) == 2, lines
    assert f"r1: nobody has {tmp_path / 'r1'} open" in waiting[0] and "r2:" in waiting[0]
    assert "0 s simulated" in out and "time never started: waiting for r1" in out, out


def _thin_host(path):
    return subprocess.Popen([sys.executable, "-m", "plant_sim.bench", "--serve", str(path)])


@pytest.mark.parametrize("start, runs", [("any", True), ("all", False)])
def test_start_any_lets_one_stack_drive_alone(tmp_path, start, runs):
    proc = _sim(tmp_path, "--realtime", "--duration", "1", "--start", start)
    for _ in range(3):
        proc.stdout.readline()
    host = _thin_host(tmp_path / "r2")  # only r2's host; r1 has none
    try:
        if runs:
            out, _err = proc.communicate(timeout=30)
            assert "done: 1 s simulated" in out, out
        else:
            lines = [proc.stdout.readline() for _ in range(2)]
            assert all(ln.startswith("waiting for r1: nobody has") for ln in lines), lines
            assert "r2" not in lines[-1]  # r2's host connected and commands: only r1 holds the start
            proc.send_signal(signal.SIGTERM)
            out, _err = proc.communicate(timeout=20)
            assert "0 s simulated" in out
    finally:
        for p in (proc, host):
            if p.poll() is None:
                p.kill()
                p.wait()
