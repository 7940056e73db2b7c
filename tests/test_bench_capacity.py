"""The capacity bench at a tiny scale (V = 2, 1024-bit keys, 1-2 fleets, a few steps): it records real
robots' traffic, the coordinator accepts the replay, and the report carries the bound and the ratio."""

from __future__ import annotations

import pytest

from pmpc_app.bench.capacity import format_report, run_capacity_bench

pytestmark = pytest.mark.slow  # real TLS processes and a real recording run


def test_capacity_bench_runs_at_tiny_scale() -> None:
    lines = []
    r = run_capacity_bench([2], 1024, record_steps=6, duration_s=1.5, max_fleets=2, workers=(1,), say=lines.append)
    (case,) = r["cases"]
    assert case["rounds_per_step_mean"] >= 1 and case["arithmetic_cpu_ms_per_fleet_step"] > 0
    assert case["bound_fleets_per_core"] == pytest.approx(100.0 / case["arithmetic_cpu_ms_per_fleet_step"], rel=0.01)
    trials = case["trials"]
    assert trials and all(t["fleet_steps"] == t["fleets"] * 15 for t in trials)
    # the replay passes the coordinator's checks: steps close with results for every robot
    assert min(t["late_pct"] for t in trials) < 50.0, trials
    assert all(t["coordinator_cpu_s"] > 0 and t["generator_cpu_s"] > 0 for t in trials)
    assert case["ratio_to_bound"] == pytest.approx(case["fleets_held_per_core"] / case["bound_fleets_per_core"],
                                                   abs=0.01)
    assert "fleets held" in format_report(r)


def test_a_killed_bench_leaves_no_coordinator_behind() -> None:
    """The bench's children get PR_SET_PDEATHSIG: SIGKILL the bench, its child ends too."""
    bench, child = _parent_with_a_child(
        "import os, subprocess, sys, time\n"
        "from pmpc_app.bench.capacity import child_setup\n"
        "p = os.getpid()\n"
        "c = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'],"
        " preexec_fn=lambda: child_setup(p))\n"
        "print(c.pid, flush=True)\n"
        "time.sleep(60)\n")
    _kill_and_expect_the_child_to_end(bench, child)


def _parent_with_a_child(code: str):
    """A Python process running ``code``, which prints its child's pid first: (it, that pid)."""
    import os
    import subprocess
    import sys

    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                              env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    return parent, int(parent.stdout.readline())


def _kill_and_expect_the_child_to_end(parent, child: int) -> None:
    """SIGKILL ``parent`` (no finally, no atexit: only the kernel can end ``child``) and
    wait up to 5 s for ``child`` to end."""
    import os
    import signal
    import time

    os.kill(child, 0)                      # the child runs while the parent does
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    for _ in range(100):
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            return
        if _is_zombie(child):              # ended; its reaper (init) may not have run yet
            return
        time.sleep(0.05)
    os.kill(child, signal.SIGKILL)
    raise AssertionError("the child outlived its parent")


def _is_zombie(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


def test_a_killed_demo_takes_its_pmpc_children_with_it(tmp_path) -> None:
    """ProcessSet's pmpc children end with the demo, SIGKILL included (pmpc_app.child_lifetime)."""
    import time

    demo, child = _parent_with_a_child(
        "import sys, time\n"
        "from pathlib import Path\n"
        "from pmpc_app.demo.processes import ProcessSet\n"
        f"procs = ProcessSet(Path({str(tmp_path)!r}))\n"
        "c = procs.start('child', [sys.executable, '-c', 'from pmpc_app.child_lifetime import apply_from_env;"
        " import os, time; apply_from_env(); print(os.environ.get(\"PMPC_END_WITH_PARENT\"), flush=True);"
        " time.sleep(60)'])\n"
        "print(c.popen.pid, flush=True)\n"
        "time.sleep(60)\n")
    for _ in range(100):   # the child has applied it (and removed the variable for its own children)
        if (tmp_path / "child.log").exists() and (tmp_path / "child.log").read_text().strip() == "None":
            break
        time.sleep(0.05)
    _kill_and_expect_the_child_to_end(demo, child)
