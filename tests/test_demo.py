"""`pmpc demo` end to end: real keys, TLS coordinator, onboard processes on ptys, physics.

Short runs with 1024-bit keys keep CI time down; the figures of docs/control.md come
from the full-length 2048-bit runs of scripts/scenario_table.py.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from hw_config import bundled
from pmpc_app.demo.report import load_run
from pmpc_app.demo.verify import replay_plaintext

pytestmark = pytest.mark.slow  # hardware-in-the-loop / long runs: `pytest -m 'not slow'` skips them


def _pmpc(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pmpc", *args], capture_output=True, text=True, timeout=timeout)


def _processes_mentioning(marker: str) -> list[str]:
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if marker in cmd:
            found.append(f"{pid}: {cmd}")
    return found


STALE = {"k": 299, "t": 29.9, "mode": "stale-run", "link": "ok", "latency_ms": 999.9}


@pytest.fixture(scope="module")
def join_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo-join")
    for name in ("r1", "r2", "r3", "r4"):  # a reused folder: an earlier run's traces are there
        (out / f"onboard-{name}.jsonl").write_text(json.dumps(STALE) + "\n")
    (out / "notes.txt").write_text("mine")
    proc = _pmpc("demo", "--key-bits", "1024", "--duration", "12", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out, proc


def test_join_pmpc_is_safe_and_on_time(join_run):
    out, proc = join_run
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"] == "pmpc" and m["vehicles"] == 4 and m["key_bits"] == 1024
    assert m["collisions"]["count"] == 0
    assert m["min_gap_m"] >= m["d_safe_m"] - 0.02
    assert m["deadline_misses"] == 0
    assert m["iterations_total"] > 0 and m["iterations_max"] <= 8
    assert all(v < 1.0 for v in m["fallback_s"].values())  # only the start-up hysteresis
    for key in ("time_gap_s", "distance_m", "step_latency_ms", "wall_s"):
        assert key in m
    assert "collisions" in proc.stdout and (out / "report.png").read_bytes()[:4] == b"\x89PNG"
    # the mission ends with the scenario: the platoon stops under control before the run does
    assert m["standing_at_end"], m["simulated_s"]


def test_nothing_left_behind(join_run):
    out, proc = join_run
    assert _processes_mentioning(str(out)) == []
    # the temporary fleet (keys!) it provisioned is removed
    work = re.search(r"keys into (\S+) \.\.\.", proc.stderr).group(1)
    assert not Path(work).exists()
    assert "t=" in proc.stderr  # progress was shown
    assert "stale-run" not in proc.stderr and "29.9s" not in proc.stderr  # never the earlier run's traces
    assert (out / "notes.txt").read_text() == "mine"  # only the run's own files were replaced
    logs = {p.name for p in out.glob("*.log")}
    assert {"sim.log", "coordinator.log", "onboard-r1.log"} <= logs


def test_a_reused_folders_old_traces_are_removed_not_read(tmp_path):
    from pmpc_app.demo.run import _progress_line, clear_previous_run

    (tmp_path / "onboard-r1.jsonl").write_text(json.dumps(STALE) + "\n")
    (tmp_path / "sim-trace.jsonl").write_text("{}\n")
    (tmp_path / "coordinator.log").write_text("metrics step=1\n")
    (tmp_path / "notes.txt").write_text("mine")
    assert "29.9" in _progress_line(tmp_path, ["r1"])
    removed = clear_previous_run(tmp_path)
    assert {p.name for p in removed} == {"onboard-r1.jsonl", "sim-trace.jsonl", "coordinator.log"}
    assert _progress_line(tmp_path, ["r1"]) is None
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


def _parts_sum(w: dict) -> float:
    from pmpc_app.demo.run import STEP_PARTS

    return sum(w[k] for k in STEP_PARTS)


def test_worst_step_parts_partition_it_and_count_from_the_run_start(tmp_path):
    """The issue's real-time step: 103.8 + 118.9 + 22.2 + 161.6 (network) ms against 265.4 ms."""
    from pmpc_app.demo.report import worst_step_text
    from pmpc_app.demo.run import worst_coordinator_step

    k0 = 17973138751
    log = tmp_path / "coordinator.log"
    log.write_text("\n".join([
        "some log line",
        f"metrics fleet=f step={k0 + 3} status=ok rounds=2 compute_ms=5.00 network_ms=20.00 wait_ms=15.00 "
        "contrib_ms=4.00 wall_ms=25.00 misses=0",
        f"metrics fleet=f step={k0 + 17} status=cut rounds=8 compute_ms=103.80 network_ms=161.60 wait_ms=118.90 "
        "contrib_ms=22.20 wall_ms=265.40 misses=0",
    ]) + "\n")
    w = worst_coordinator_step(log, start_step=k0, times={k0 + 17: 1.75})
    assert w["step"] == 17 and w["t_s"] == 1.75 and w["coordinator_step"] == k0 + 17
    assert w["other_ms"] == pytest.approx(20.5)
    assert _parts_sum(w) == pytest.approx(w["wall_ms"], abs=0.01)
    text = worst_step_text(w)
    assert "step 17 at t = 1.8 s" in text and str(k0) not in text and "network 161.6" not in text
    numbers = [float(x) for x in re.findall(r"(\d+\.\d) ", text.split(") = ", 1)[1].replace(" ms", " "))]
    assert len(numbers) == 4 and sum(numbers) == pytest.approx(265.4, abs=0.2)
    # no start given: the log's first step is step 0
    assert worst_coordinator_step(log)["step"] == 14


def test_join_worst_step_adds_up(join_run):
    out, proc = join_run
    m = json.loads((out / "metrics.json").read_text())
    w = m["worst_step"]
    assert 0 <= w["step"] < 120 and w["t_s"] == pytest.approx(w["step"] * 0.1)
    assert _parts_sum(w) == pytest.approx(w["wall_ms"], abs=0.05)
    assert f"step {w['step']} at t = " in proc.stdout


def test_encrypted_loop_equals_plaintext_fed_the_same_states(join_run):
    out, _ = join_run
    run = load_run(out)
    res = replay_plaintext(run, bundled("fleets/platoon4-robot.yaml"), run.metrics["solver"],
                           run.metrics["max_iter_per_step"])
    assert res["steps_compared"] == res["steps"] >= 100
    assert res["max_accel_diff"] <= 1e-9


def _texts(ax) -> list[str]:
    legend = ax.get_legend()
    return [t.get_text() for t in ax.texts] + ([t.get_text() for t in legend.get_texts()] if legend else [])


def test_report_title_and_latency_deadline(join_run):
    from pmpc_app.demo.report import build_figure

    out, _ = join_run
    run = load_run(out)
    fig = build_figure([run])
    title = fig.axes[0].get_title()
    assert "pmpc" in title and "lockstep" in title and "1024-bit keys" in title
    latency = [ax for ax in fig.axes if ax.get_ylabel().startswith("latency")]
    assert len(latency) == 1
    # lockstep: the 10 s deadline is far above every latency, so it is named, not drawn
    assert any("deadline coordinator 10000 ms" in t for t in _texts(latency[0])), _texts(latency[0])
    # a real-time run's deadlines are drawn where they are
    run.metrics["deadline_ms"] = {"coordinator": 65, "robot": 85}
    run.trace.header["clock"] = "realtime"
    fig = build_figure([run])
    assert "real time" in fig.axes[0].get_title()
    latency = [ax for ax in fig.axes if ax.get_ylabel().startswith("latency")][0]
    lines = {line.get_label(): line.get_ydata()[0] for line in latency.get_lines()}
    assert lines["coordinator deadline 65 ms"] == 65 and lines["robot deadline 85 ms"] == 85


def test_compare_report_baseline_column(brake_compare):
    """No empty rounds panel, AUTOTRAC not "fallback", one gap axis for both columns."""
    from pmpc_app.demo.report import build_figure

    out, _ = brake_compare
    pmpc, base = load_run(out / "pmpc"), load_run(out / "baseline")
    fig = build_figure([pmpc, base])
    gaps = [ax for ax in fig.axes if ax.get_ylabel() == "gap [m]"]
    modes = [ax for ax in fig.axes if ax.get_ylabel() == "mode"]
    assert [ax.get_ylabel() for ax in fig.axes].count("rounds / step") == 1  # only the pmpc column
    titles = [ax.get_title() for ax in fig.axes if ax.get_ylabel().startswith("speed")]
    assert "AUTOTRAC baseline" in titles[1] and "no encryption" in titles[1] and "lockstep" in titles[1]
    assert _texts(modes[1]) == ["AUTOTRAC", "brake"]
    assert "fallback (AUTOTRAC)" in _texts(modes[0])
    assert gaps[0].get_shared_y_axes().joined(gaps[0], gaps[1]) and gaps[0].get_ylim() == gaps[1].get_ylim()
    assert min(gaps[0].get_ylim()) <= base.metrics["min_gap_m"]  # the baseline's dip fits both columns
    assert modes[1].get_xlabel() == "time [s]"


def test_metrics_say_their_window_and_lockstep_latency_is_explained(join_run):
    from pmpc_app.demo.metrics import WINDOWS

    out, proc = join_run
    m = json.loads((out / "metrics.json").read_text())
    assert set(WINDOWS) <= set(m) and set(m["windows"]) == set(WINDOWS)
    assert "lockstep" in m["windows"]["deadline_misses"] and "lockstep" in m["windows"]["step_latency_ms"]
    assert m["deadline_ms"]["coordinator"] == 10_000
    note = [line for line in proc.stdout.splitlines() if line.strip().startswith("lockstep:")]
    assert len(note) == 1 and "deadline" in note[0]


def test_report_redraws_from_the_traces(join_run, tmp_path):
    out, _ = join_run
    png = tmp_path / "again.png"
    proc = _pmpc("report", str(out), "--out", str(png))
    assert proc.returncode == 0, proc.stderr
    assert png.read_bytes()[:4] == b"\x89PNG"


@pytest.fixture(scope="module")
def brake_compare(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo-brake")
    (out / "sim-trace.jsonl").write_text("a single run's trace, from before\n")  # a reused folder
    proc = _pmpc("demo", "--scenario", "brake", "--compare", "--key-bits", "1024", "--duration", "16",
                 "--out", str(out), "--quiet", timeout=400)
    assert proc.returncode == 0, proc.stderr
    return out, proc


def test_brake_baseline_worse_than_pmpc(brake_compare):
    tmp_path, _ = brake_compare
    both = json.loads((tmp_path / "metrics.json").read_text())
    pmpc, base = both["pmpc"], both["baseline"]
    assert pmpc["collisions"]["count"] == 0
    assert pmpc["min_gap_m"] >= pmpc["d_safe_m"] - 0.02
    assert base["min_gap_m"] < pmpc["min_gap_m"]


#: How far the leader's 0.1 s mean speed may exceed v_platoon: the wheel PID's
#: ripple (converged steps, K = 0: +0.0022 m/s). The iteration budget's cut
#: steps drove it to +0.021 m/s before braking when the leader did not hold
#: its own cap.
LEADER_CAP_TOLERANCE_MPS = 0.005


def test_compare_folder_redraws_as_two_columns(brake_compare, tmp_path):
    out, _ = brake_compare
    assert not (out / "sim-trace.jsonl").exists()  # the earlier single run's trace is gone
    png = tmp_path / "again.png"
    proc = _pmpc("report", str(out), "--out", str(png))
    assert proc.returncode == 0, proc.stderr
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_brake_leader_never_exceeds_v_platoon(brake_compare):
    """Scored from the simulator's trace (true speeds), every sample of the run."""
    from hw_config import load_fleet
    from pmpc_app.demo.report import _smooth
    from plant_sim.trace import load_trace

    out, _ = brake_compare
    v_platoon = load_fleet(bundled("fleets/platoon4-robot.yaml")).controller.v_platoon
    trace = load_trace(out / "pmpc" / "sim-trace.jsonl")
    lead = _smooth(trace.v[:, 0], 10)
    assert trace.t[-1] > 12.0 and lead[trace.t < 10.0].max() > v_platoon - 0.01  # it did ride the cap
    assert lead.max() <= v_platoon + LEADER_CAP_TOLERANCE_MPS, (lead.max(), trace.t[int(lead.argmax())])


@pytest.mark.parametrize("argv, needle", [
    (["--scenario", "highway"], "unknown scenario"),
    (["--vehicles", "1"], "at least 2"),
    (["--duration", "-5"], "--duration"),
    (["--duration", "0.01"], "--duration"),
    (["--duration", "nan"], "--duration"),
    (["--max-iter-per-step", "-1"], "--max-iter-per-step"),
    (["--max-iter-per-step", "70000"], "--max-iter-per-step"),
    (["--step-budget-ms", "0.5"], "--step-budget-ms"),
    (["--seed", "-1"], "--seed"),
    (["--port", "70000"], "--port"),
    (["--robot-cpu-factor", "0.5"], "--robot-cpu-factor"),
])
def test_bad_option_refused_before_anything_is_made(argv, needle, tmp_path):
    """One line naming the option, exit 2, no report folder and no provisioned keys left."""
    out, keys_tmp = tmp_path / "report" / "nested", tmp_path / "tmp"
    keys_tmp.mkdir()
    proc = subprocess.run([sys.executable, "-m", "pmpc", "demo", "--key-bits", "1024", "--out", str(out), *argv],
                          capture_output=True, text=True, timeout=60, env={**os.environ, "TMPDIR": str(keys_tmp)})
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and lines[0].startswith("pmpc demo: error:"), lines
    assert not (tmp_path / "report").exists()
    assert list(keys_tmp.iterdir()) == []


def test_unwritable_out_is_refused_in_one_line():
    proc = _pmpc("demo", "--out", "/proc/pmpc-cannot-write-here", timeout=60)
    assert proc.returncode == 2
    assert "cannot write" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not Path("/proc/pmpc-cannot-write-here").exists()


def test_port_in_use_is_refused_before_anything_starts(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        proc = _pmpc("demo", "--port", str(port), "--out", str(tmp_path), timeout=60)
    assert proc.returncode == 2 and "already in use" in proc.stderr
    assert _processes_mentioning(str(tmp_path)) == []


def test_sigterm_mid_run_leaves_no_process_and_no_keys(tmp_path):
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "pmpc", "demo", "--key-bits", "1024", "--out", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (tmp_path / "onboard-r4.jsonl").exists():
        time.sleep(0.2)
    assert (tmp_path / "onboard-r4.jsonl").exists(), "the demo never got going"
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    time.sleep(0.5)
    assert _processes_mentioning(str(tmp_path)) == []
    work = re.search(r"keys into (\S+) \.\.\.", err).group(1)
    assert not Path(work).exists()


def test_report_plots_a_bare_sim_trace(join_run, tmp_path):
    out, _ = join_run
    png = tmp_path / "sim.png"
    proc = _pmpc("report", str(out / "sim-trace.jsonl"), "--out", str(png))
    assert proc.returncode == 0, proc.stderr
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_join_traces_and_metrics_carry_robot_cpu_per_round(join_run):
    """Every robot's trace has its CPU per round, and the metrics and the
    summary give median and p99 per robot, first rounds and later apart."""
    out, proc = join_run
    m = json.loads((out / "metrics.json").read_text())
    cpu = m["robot_round_cpu_ms"]
    assert set(cpu) == {"r1", "r2", "r3", "r4"}
    for name, q in cpu.items():
        assert q["first"]["count"] > 0 and q["later"]["count"] > 0, name
        assert 0 < q["first"]["median"] <= q["first"]["p99"] < 1000
    rows = [json.loads(line) for line in (out / "onboard-r2.jsonl").read_text().splitlines()]
    assert any(r.get("cpu_first_ms") for r in rows) and any(r.get("cpu_later_ms") for r in rows)
    assert "robot CPU per round" in proc.stdout + proc.stderr
    # each robot's CPU report names its client's event loop (the default: uvloop where installed)
    from pmpc.event_loop import resolve

    assert {c["emulation"]["event_loop"] for c in m["robot_cpu"].values()} == {resolve("auto")}
    assert f"event loop {resolve('auto')}" in proc.stdout + proc.stderr
