"""``pmpc onboard`` and ``pmpc doctor``: mistakes are one line and exit 2; a silent board is reported.

The silent board is a pty nobody answers on (it exists, like /dev/ttyS1 with
no firmware running). Stop times are measured against a generous bound (the
machine is shared) and printed (``pytest -s``) for the record.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from hw_config import bundled
from pmpc_app.cli import main

ROBOT = str(bundled("robots/rosbot2.yaml"))


@pytest.fixture()
def silent_pty(pty_pair):
    """A pty whose other end never answers (a board that is powered off or not flashed)."""
    return pty_pair[1]


def _one_line_error(capsys, command: str, *needles: str) -> None:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"pmpc {command}: error:"), err
    for n in needles:
        assert n in err[0], err


@pytest.mark.parametrize("command", ["onboard", "doctor"])
def test_coordinator_without_port_is_one_line_exit_2(command, capsys, tmp_path):
    extra = ["--keystore", str(tmp_path)] if command == "onboard" else ["--offline"]
    assert main([command, "--robot", ROBOT, *extra, "--coordinator", "nohostport"]) == 2
    _one_line_error(capsys, command, "--coordinator", "'nohostport'")


@pytest.mark.parametrize("command", ["onboard", "doctor"])
def test_a_port_that_does_not_exist_is_one_line_exit_2(command, capsys, tmp_path):
    extra = ["--keystore", str(tmp_path), "--controller", "baseline"] if command == "onboard" else []
    assert main([command, "--robot", ROBOT, *extra, "--port", "/dev/ttyNOPE9"]) == 2
    _one_line_error(capsys, command, "/dev/ttyNOPE9", "does not exist")


def _onboard(fleet2, port: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "pmpc", "onboard", "--robot", ROBOT,
                             "--keystore", str(fleet2 / "robots" / "r2"), "--controller", "baseline",
                             "--port", port, "--status-interval", "0", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _read_lines(proc: subprocess.Popen, n: int, timeout_s: float) -> list[str]:
    lines: list[str] = []
    end = time.monotonic() + timeout_s
    while len(lines) < n and time.monotonic() < end:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
    return lines


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_silent_board_is_reported_every_second_and_a_signal_stops_the_wait(fleet2, silent_pty, sig):
    proc = _onboard(fleet2, silent_pty)
    try:
        first = _read_lines(proc, 1, 30.0)   # the process's start (imports) is not part of the cadence
        t0 = time.monotonic()
        # a first line that is the robot-CPU emulation's, not the board's, is left out by the filter
        lines = [ln for ln in first + _read_lines(proc, 3, 20.0) if "waiting for the CORE2 board" in ln]
        spread = time.monotonic() - t0
        assert len(lines) >= 3, lines
        assert f"on {silent_pty} at 500000 baud: no answer to" in lines[0]
        assert "still trying (not driving until it answers)" in lines[0]
        assert lines[0].startswith("r2: ")
        print(f"\nthree waiting lines in {spread:.1f} s")
        t_sig = time.monotonic()
        proc.send_signal(sig)
        # The wait ends on the signal, not at the 30 s board timeout (a hang fails here).
        proc.communicate(timeout=20)
        stop_s = time.monotonic() - t_sig
        print(f"stopped {stop_s:.2f} s after {signal.Signals(sig).name} while waiting for the board")
        assert proc.returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


class _QuietLink:
    """A link whose board never answers: what Runtime.start sees on a silent port."""

    port, baud = "/dev/ttyS1", 500000

    def __init__(self, **status):
        from onboard.core2_link import LinkStatus

        base = dict(connected=False, port_open=True, joint_states_enabled=False, reconnects=0, reopens=0,
                    open_failures=0, io_errors=0, last_error="", frames=0, bad_frames=0, bad_checksums=0,
                    garbage_bytes=0, decode_failures=0, unknown_topics=0, topic_requests=3, config_calls=0,
                    last_message_age_s=None, commands_sent=0, dropped_commands=0, events_dropped=0, md5_warnings=())
        base.update(status)
        self._status = LinkStatus(**base)

    def start(self):
        pass

    def wait_connected(self, timeout_s, joint_states=False):
        time.sleep(timeout_s)
        return False

    def status(self):
        return self._status


class _Service:
    stopping = False

    def stop(self):
        self.stopping = True


def test_runtime_says_what_it_waits_for_then_drives_on_after_the_timeout():
    from onboard.runtime import Runtime

    said: list[str] = []
    rt = Runtime(service=_Service(), link=_QuietLink(), client=None, connect_timeout_s=0.45)
    rt.start(said.append, every_s=0.1)
    assert 2 <= len(said) <= 5, said
    assert said[0] == ("waiting for the CORE2 board on /dev/ttyS1 at 500000 baud: no answer to 3 topic request(s); "
                       "still trying (not driving until it answers)")
    talks = Runtime(service=_Service(), link=_QuietLink(frames=7), client=None)
    assert "it answers (7 frames) but the topic negotiation is not complete" in talks.waiting_line("mode brake")
    closed = Runtime(service=_Service(), link=_QuietLink(port_open=False, last_error="cannot open /dev/ttyS1: busy"),
                     client=None)
    assert "port not open (cannot open /dev/ttyS1: busy)" in closed.waiting_line("mode brake")


def test_a_stop_request_ends_the_wait_for_the_board():
    import threading

    from onboard.runtime import Runtime

    rt = Runtime(service=_Service(), link=_QuietLink(), client=None, connect_timeout_s=60.0)
    threading.Timer(0.2, rt.request_stop).start()
    t0 = time.monotonic()
    rt.start(lambda line: None)
    assert time.monotonic() - t0 < 5.0 and rt.service.stopping


def test_the_status_line_does_not_print_a_gap_nobody_measured():
    from onboard.service import TickRecord
    from pmpc_app.commands.onboard import status_line

    rec = TickRecord(k=5, t=0.5, mode="brake", link="ok", gap=0.5, gap_std=1.0, v=0.0, accel=None, v_cmd=0.0,
                     rounds=0, latency_ms=0.0, cut=False)
    down = status_line("r2", rec, board_up=False, misses=0)
    assert "gap=- v=-" in down and "board=not connected" in down and "mode=brake" in down
    assert "gap=0.500" in status_line("r2", rec, board_up=True, misses=0)
