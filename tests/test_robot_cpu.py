"""The robot CPU emulation: profiles, calibration arithmetic, per-thread quotas, the /proc budget."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from hw_config import from_dict, load_robot
from hw_config.cpu import CPU_PROFILES, REFERENCE_HALF_MS, parse_cpu_spec
from hw_config.issues import ConfigError
from onboard.cpu_emulation import derive
from onboard.cpu_quota import CGROUP_CPU_ROOT, ThreadQuotas, quota_for, quota_unavailable, reap_stale
from onboard.thread_cpu import ThreadTime, budget, thread_times

ROOT = Path(__file__).resolve().parent.parent
ROBOT = ROOT / "hw_config" / "robots" / "rosbot2.yaml"


def _burn(cpu_s: float) -> None:
    t = time.thread_time()
    while time.thread_time() - t < cpu_s:
        pass


# --- profiles -------------------------------------------------------------------------------
def test_bundled_robots_are_tinker_boards_and_overrides_parse():
    assert load_robot(ROBOT).cpu == CPU_PROFILES["tinker-board"]
    slow = parse_cpu_spec("tinker-board:half_ms=28")
    assert (slow.half_decrypt_ms, slow.python_slowdown) == (28.0, 3.0)
    assert parse_cpu_spec(slow.spec()) == slow
    assert not parse_cpu_spec("host").emulated


@pytest.mark.parametrize("spec, key, reason", [
    ("tinker", "profile", "unknown CPU profile"),
    ("tinker-board:half_ms=0", "profile.half_decrypt_ms", "must be > 0"),
    ("tinker-board:half_ms=fast", "half_ms", "expected a number"),
    ("tinker-board:speed=2", "speed", "expected KEY=VALUE"),
    ("host:python=3", "profile", "takes no overrides"),
])
def test_bad_cli_profiles_name_option_key_and_reason(spec, key, reason):
    with pytest.raises(ConfigError) as e:
        parse_cpu_spec(spec)
    issue = e.value.issues[0]
    assert (issue.file, issue.key_path) == ("--robot-cpu", key) and reason in issue.reason


@pytest.mark.parametrize("command", ["onboard", "demo"])
def test_a_bad_robot_cpu_option_is_one_line_exit_2(command, capsys, tmp_path):
    from pmpc_app.cli import main

    extra = ["--robot", str(ROBOT), "--keystore", str(tmp_path), "--controller", "baseline"] \
        if command == "onboard" else \
        ["--realtime", "--out", str(tmp_path / "d")]
    assert main([command, *extra, "--robot-cpu", "tinker-board:half_ms=-3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--robot-cpu: profile.half_decrypt_ms: must be > 0" in err[0], err
    assert not (tmp_path / "d").exists()


def test_bad_robot_file_cpu_entry_names_file_and_key():
    import yaml

    d = yaml.safe_load(ROBOT.read_text())
    d["cpu"] = {"profile": "tinker-board", "python_slowdown": 0.5, "cores": 4}
    with pytest.raises(ConfigError) as e:
        from_dict(d, file="r.yaml")
    got = {(i.file, i.key_path) for i in e.value.issues}
    assert ("r.yaml", "cpu.python_slowdown") in got and ("r.yaml", "cpu.cores") in got


# --- calibration arithmetic ---------------------------------------------------------------------
def test_factors_are_absolute_the_same_board_on_every_host():
    board = CPU_PROFILES["tinker-board"]
    fast, slow = derive(board, 1.4), derive(board, 2.8)
    assert fast[0] == pytest.approx(14.0 / 1.4) and slow[0] == pytest.approx(14.0 / 2.8)
    assert fast[1] == pytest.approx(3.0 * REFERENCE_HALF_MS / 1.4)
    assert fast[2] == max(fast[:2]) and fast[0] * 1.4 == pytest.approx(slow[0] * 2.8)   # board time equal
    assert derive(board, 50.0) == (1.0, 1.0, 1.0)                        # host slower than the board: none
    assert derive(CPU_PROFILES["host"], 1.4) == (1.0, 1.0, 1.0)
    assert quota_for(5.0) == (10_000, 2000) and quota_for(20.0) == (20_000, 1000)


# --- /proc reader -------------------------------------------------------------------------------
def test_thread_cpu_reader_sees_a_thread_burn_known_cpu():
    t = threading.Thread(target=_burn, args=(0.3,), name="burner")
    before = thread_times()
    t0 = time.monotonic()
    t.start()
    time.sleep(0.05)
    tid = t.native_id
    Path(f"/proc/self/task/{tid}/comm").write_text("burner")
    after = thread_times()
    while t.is_alive():
        sample = thread_times()
        if tid in sample:   # the last sample taken while the thread still ran
            after = sample
        time.sleep(0.02)
    assert 0.2 <= after[tid].cpu_s <= 0.4 and after[tid].name == "burner"
    b = budget(before, after, time.monotonic() - t0, crypto_factor=4.0, python_factor=2.0)
    assert b["busiest_thread"] == "burner" and b["threads"]["burner"] > 0.2
    assert b["thread_factors"]["burner"]["kind"] == "python" and b["thread_factors"]["burner"]["factor"] == 2.0


def _times(**cpu: float) -> dict[int, ThreadTime]:
    return {i: ThreadTime(i, name, s) for i, (name, s) in enumerate(cpu.items())}


def test_board_cores_use_each_threads_own_factor():
    """Refill threads at the crypto factor, Python threads at the Python factor, the client's own
    big-number seconds at the crypto factor and the rest of its seconds at the Python factor."""
    before = _times(**{"loop": 1.0, "refill-0": 0.0, "client": 0.5})
    after = _times(**{"loop": 1.2, "refill-0": 0.3, "client": 1.5, "serial": 0.1})   # serial born meanwhile
    b = budget(before, after, 10.0, crypto_factor=8.0, python_factor=4.0, bignum_s={"client": 0.25})
    assert b["threads"]["loop"] == pytest.approx(0.2 * 4.0 / 10)
    assert b["threads"]["serial"] == pytest.approx(0.1 * 4.0 / 10)
    assert b["threads"]["refill-0"] == pytest.approx(0.3 * 8.0 / 10)
    assert b["threads"]["client"] == pytest.approx((0.75 * 4.0 + 0.25 * 8.0) / 10)
    assert b["board_cores"] == pytest.approx(sum(b["threads"].values()), abs=1e-3)
    kinds = {k: v["kind"] for k, v in b["thread_factors"].items()}
    assert kinds == {"loop": "python", "serial": "python", "refill-0": "crypto", "client": "mixed"}
    assert b["thread_factors"]["client"]["factor"] == pytest.approx(5.0)
    assert (b["crypto_factor"], b["python_factor"], b["busiest_thread"]) == (8.0, 4.0, "client")
    # a bogus count larger than the thread's CPU is clipped to it
    b = budget(before, after, 10.0, 8.0, 4.0, {"client": 5.0})
    assert b["threads"]["client"] == pytest.approx(1.0 * 8.0 / 10)


def test_each_kind_of_thread_gets_its_own_factor():
    from onboard.cpu_emulation import Emulation
    from onboard.thread_cpu import thread_kind

    assert [thread_kind(n) for n in ("refill-0", "refill-1", "pmpc-crt_0", "client", "loop", "serial")] == \
        ["crypto"] * 3 + ["python"] * 3
    emu = Emulation("tinker-board", 1.6, 14.0, 8.75, 4.3, 8.75, "cgroup")
    assert emu.thread_factor("refill-1") == 8.75 and emu.thread_factor("client") == 4.3
    assert (emu.latency_floor, emu.python_floor, emu.sleep_factor) == (8.75, 4.3, 1.0)
    slept = Emulation("tinker-board", 1.6, 14.0, 8.75, 4.3, 8.75, "sleep")
    assert (slept.latency_floor, slept.python_floor, slept.sleep_factor) == (1.0, 1.0, 8.75)
    assert Emulation("host", 1.6, 1.6, 1.0, 1.0, 1.0, "none").thread_factor("refill-0") == 1.0


# --- cgroup quotas (root with the v1 cpu controller only) --------------------------------------------
needs_cgroup = pytest.mark.skipif(quota_unavailable() is not None,
                                  reason=f"per-thread quotas unavailable: {quota_unavailable()}")


@needs_cgroup
def test_a_busy_thread_under_a_quarter_quota_gets_well_under_half_a_core():
    quotas = ThreadQuotas(4.0, scan_s=0.05)
    try:
        t = threading.Thread(target=_burn, args=(10.0,), daemon=True)
        t.start()
        end = time.monotonic() + 5.0  # placed by the scan (a thread starts in its creator's group); the
        while t.native_id not in quotas.placed and time.monotonic() < end:  # scan waits for the GIL
            time.sleep(0.05)
        assert t.native_id in quotas.placed
        c0, w0 = thread_times()[t.native_id].cpu_s, time.monotonic()
        time.sleep(1.0)
        share = (thread_times()[t.native_id].cpu_s - c0) / (time.monotonic() - w0)
        assert share < 0.5
    finally:
        quotas.close()
    assert not quotas.top.exists()


def _idle(stop: threading.Event) -> None:
    stop.wait()


@needs_cgroup
def test_a_threads_quota_is_its_kinds():
    """Read back from the kernel: a refill thread at the crypto factor, a Python thread at the Python one."""
    from onboard.cpu_emulation import Emulation

    emu = Emulation("tinker-board", 1.6, 14.0, 8.0, 4.0, 8.0, "cgroup")
    stop = threading.Event()
    threads = [threading.Thread(target=_idle, args=(stop,), name=n, daemon=True)
               for n in ("pmpc-refill-0", "core2-link", "pmpc-client")]
    for t in threads:
        t.start()
    quotas = ThreadQuotas(emu.thread_factor)
    try:
        read = {}
        for t in threads:
            group = quotas.top / f"t{t.native_id}"
            read[t.name] = int((group / "cpu.cfs_quota_us").read_text()), int((group / "cpu.cfs_period_us").read_text())
            assert str(t.native_id) in (group / "tasks").read_text().split()
        assert read == {"pmpc-refill-0": (1250, 10_000), "core2-link": (2500, 10_000), "pmpc-client": (2500, 10_000)}
        names = quotas.by_name()
        assert names["refill-0"]["factor"] == 8.0 and names["serial"]["quota_us"] == 2500
    finally:
        stop.set()
        quotas.close()


_CHILD = textwrap.dedent("""
    import sys, time
    from onboard.cpu_quota import ThreadQuotas
    q = ThreadQuotas(4.0)
    print(q.top, flush=True)
    if sys.argv[1] == "exit":
        q.close()
    else:
        time.sleep(60)
""")


@needs_cgroup
def test_groups_removed_at_exit_and_reaped_after_sigkill():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", _CHILD, "exit"], env=env, capture_output=True, text=True, timeout=30)
    assert not Path(done.stdout.strip()).exists()
    p = subprocess.Popen([sys.executable, "-c", _CHILD, "kill"], env=env, stdout=subprocess.PIPE, text=True)
    top = Path(p.stdout.readline().strip())
    assert top.exists() and top.parent == CGROUP_CPU_ROOT
    p.kill()
    p.wait(timeout=10)
    assert top.exists()         # SIGKILL: nothing ran; the next start reaps it
    assert reap_stale() >= 1 and not top.exists()


def test_without_cgroups_the_crypto_is_stretched_by_sleeping_and_said_so():
    from onboard.cpu_emulation import start_emulation

    emu, quotas = start_emulation(CPU_PROFILES["tinker-board"], prefer_cgroup=False)
    assert quotas is None and emu.host_half_ms > 0
    if emu.factor > 1.0:   # a host faster than the board
        assert emu.method == "sleep" and emu.sleep_factor == emu.crypto_factor and "sleeping" in emu.line()
        assert emu.latency_floor == 1.0 and emu.calibration == "own"
        assert emu.factor == pytest.approx(max(14.0 / emu.host_half_ms, 3.0 * REFERENCE_HALF_MS / emu.host_half_ms))
    given, _ = start_emulation(CPU_PROFILES["tinker-board"], prefer_cgroup=False, host_ms=1.75)
    assert (given.host_half_ms, given.crypto_factor, given.calibration) == (1.75, 8.0, "given")
    host, _ = start_emulation(CPU_PROFILES["host"])
    assert (host.method, host.factor, host.sleep_factor) == ("none", 1.0, 1.0)
    expert, _ = start_emulation(CPU_PROFILES["host"], expert_factor=5.0)
    assert (expert.method, expert.sleep_factor) == ("sleep", 5.0)


def test_under_quotas_a_crypto_step_takes_at_least_the_boards_time(monkeypatch):
    """A quota lets a burst shorter than its period through at host speed; the client sleeps the rest."""
    import asyncio
    from types import SimpleNamespace

    import onboard.pmpc_client as client

    slept: list[float] = []

    async def fake_sleep(s: float) -> None:
        slept.append(s)

    monkeypatch.setattr(client.asyncio, "sleep", fake_sleep)

    def stretch(cpu_s: float, wall_s: float, factor: float = 1.0, floor: float = 1.0, py: float = 1.0,
                bignum_s: float | None = None) -> list[float]:
        slept.clear()
        ns = SimpleNamespace(cpu_factor=factor, latency_floor=floor, python_floor=py)
        asyncio.run(client.PmpcClient._stretch(ns, cpu_s, wall_s, bignum_s))
        return list(slept)

    assert stretch(0.002, 0.005, floor=9.0) == [pytest.approx(0.013)]   # 9 x 2 ms of CPU, 5 ms already passed
    assert stretch(0.002, 0.030, floor=9.0) == []                       # the quota already held it that long
    assert stretch(0.002, 0.005, factor=5.0) == [pytest.approx(0.008)]  # the sleep method: (F - 1) x CPU
    assert stretch(0.002, 0.005) == []                                  # no emulation
    # 1 ms of big numbers at x9 and 1 ms of Python at x4: 13 ms on the board, 5 ms already passed
    assert stretch(0.002, 0.005, floor=9.0, py=4.0, bignum_s=0.001) == [pytest.approx(0.008)]


def test_the_demo_calibrates_once_and_hands_the_host_time_to_every_robot():
    from pmpc_app.demo.run import DemoOptions, _robot_cpu_args

    args = _robot_cpu_args(DemoOptions(realtime=True, robot_cpu="tinker-board:half_ms=28"))
    assert args[:3] == ["--robot-cpu", "tinker-board:half_ms=28", "--robot-cpu-host-ms"] and float(args[3]) > 0
    assert _robot_cpu_args(DemoOptions(realtime=True, robot_cpu="host")) == ["--robot-cpu", "host"]
    assert "--robot-cpu-host-ms" not in _robot_cpu_args(DemoOptions(realtime=True, robot_cpu_factor=5.0))
    assert _robot_cpu_args(DemoOptions(realtime=False)) == ["--robot-cpu", "host"]


def test_a_bad_host_time_is_one_line_exit_2(capsys, tmp_path):
    from pmpc_app.cli import main

    assert main(["onboard", "--robot", str(ROBOT), "--keystore", str(tmp_path), "--controller", "baseline",
                 "--robot-cpu", "tinker-board", "--robot-cpu-host-ms", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--robot-cpu-host-ms" in err[0], err


def test_a_given_host_time_is_passed_as_is_and_the_calibration_spans_its_window(monkeypatch):
    from onboard import cpu_emulation
    from pmpc_app.demo.run import DemoOptions, _robot_cpu_args

    args = _robot_cpu_args(DemoOptions(realtime=True, robot_cpu="tinker-board", robot_cpu_host_ms=1.5))
    assert args == ["--robot-cpu", "tinker-board", "--robot-cpu-host-ms", "1.5000"]
    # A slow spell of the host in the first runs does not set the factor: the best over the
    # window does (a fake clock: the first 10 runs take 2.6 ms, the later ones 1.5 ms).
    clock = {"t": 0.0, "n": 0}

    def perf_counter():
        return clock["t"]

    def powmod(*_):
        clock["n"] += 1
        clock["t"] += 0.0026 if clock["n"] <= 10 else 0.0015

    monkeypatch.setattr(cpu_emulation.time, "perf_counter", perf_counter)
    monkeypatch.setattr(cpu_emulation.gmpy2, "powmod", powmod)
    assert cpu_emulation.host_half_decrypt_ms(reps=5, min_s=0.0) == pytest.approx(2.6)
    assert cpu_emulation.host_half_decrypt_ms(reps=5, min_s=1.0) == pytest.approx(1.5)
