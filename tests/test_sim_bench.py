"""Benchmark: 10 robots in lockstep behind real ptys; prints the real-time ratio (target >= 20x)."""

from __future__ import annotations

import pytest

from plant_sim.bench import run_sim_bench

pytestmark = pytest.mark.slow  # hardware-in-the-loop / long runs: `pytest -m 'not slow'` skips them


def test_ten_robot_lockstep_benchmark(capsys):
    for same in (True, False):
        res = run_sim_bench(vehicles=10, seconds=5.0, same_process=same)
        with capsys.disabled():
            print(f"\n[sim bench] {res['vehicles']} robots, hosts in {res['hosts']}: "
                  f"{res['sim_s']:.1f} s simulated in {res['wall_s']:.2f} s = {res['ratio']:.1f}x real time")
        assert res["sim_s"] == 5.0
        assert res["stalls"] == 0  # every period was stepped by all ten hosts
