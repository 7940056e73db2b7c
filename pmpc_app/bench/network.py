"""Network bench: the coordinator and V robot clients as separate processes over loopback TLS.

The bench process plays the world (double integrators, as the thesis's
reference scenario): every step it sends each robot process its gap and
speed (``python -m onboard.pmpc_client``, JSON lines), the robots take part
in the encrypted step with the coordinator (``python -m pmpc coordinator
serve --metrics``), and each answers its applied acceleration.

Reported (all processes on this machine):

- ``latency_ms``: per step, the slowest robot's own measure of
  contribution + all rounds + final ``mu`` (median, p99, max);
- ``steps_per_s`` and ``wall_s`` for the run (world included);
- ``overhead_per_round_ms``: per step, the coordinator's time waiting for
  answers minus the slowest robot's crypto and update time, per round
  (network, framing, TLS and scheduling: what the in-process engine does
  not pay); also the distributed round time against the in-process
  engine's iteration (coordinator map + slowest decryption) on the same QP;
- what bounds the tail: rounds of the slowest steps and their share.

:class:`ProcessFleet` is reused by ``tests/test_integration_tls.py``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import shutil
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = ["ProcessFleet", "run_world", "run_network_bench", "main"]


class ProcessFleet:
    """Coordinator + robot client processes; the caller is the world."""

    def __init__(self, bundles: Sequence[Path], robot_stores: Sequence[Path], *, step_budget_ms: int = 1000,
                 max_iter_per_step: int = 0, cpu_factor: float = 1.0, log_dir: Path | None = None,
                 deadline_s: float = 30.0) -> None:
        self.log_dir = Path(log_dir or tempfile.mkdtemp(prefix="pmpc-net-"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.metrics: list[dict[str, Any]] = []
        cmd = [sys.executable, "-m", "pmpc", "coordinator", "serve", "--listen", "127.0.0.1:0", "--metrics",
               "--step-budget-ms", str(step_budget_ms), "--max-iter-per-step", str(max_iter_per_step)]
        for b in bundles:
            cmd += ["--bundle", str(b)]
        self.coord_log = self.log_dir / "coordinator.log"
        self.coordinator = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=open(self.coord_log, "w"),
                                            text=True, bufsize=1)
        line = self.coordinator.stdout.readline()  # type: ignore[union-attr]
        if not line.startswith("listening "):
            self.close()
            raise RuntimeError(f"coordinator did not start: {line!r}; see {self.coord_log}")
        self.address = line.split()[1]
        self._reader = threading.Thread(target=self._read_metrics, daemon=True)
        self._reader.start()
        self.robots: list[subprocess.Popen] = []
        for i, store in enumerate(robot_stores):
            self.robots.append(subprocess.Popen(
                [sys.executable, "-m", "onboard.pmpc_client", "--store", str(store), "--coordinator", self.address,
                 "--cpu-factor", str(cpu_factor), "--deadline-s", str(deadline_s)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=open(self.log_dir / f"robot{i}.log", "w"),
                text=True, bufsize=1))
        for p in self.robots:
            ready = json.loads(p.stdout.readline() or "{}")  # type: ignore[union-attr]
            if not ready.get("ready"):
                self.close()
                raise RuntimeError(f"robot client did not connect: {ready}; logs in {self.log_dir}")

    def _read_metrics(self) -> None:
        for line in self.coordinator.stdout:  # type: ignore[union-attr]
            if line.startswith("metrics "):
                fields = dict(kv.split("=", 1) for kv in line.split()[1:])
                self.metrics.append(fields)

    def step(self, k: int, gaps: Sequence[float | None], speeds: Sequence[float]) -> list[dict[str, Any] | None]:
        """Send every live robot its state for step ``k``; collect their answers (None for a dead one)."""
        live = []
        for i, p in enumerate(self.robots):
            if p.poll() is None:
                try:
                    p.stdin.write(json.dumps({"k": k, "gap": gaps[i], "speed": float(speeds[i])}) + "\n")  # type: ignore[union-attr]
                    p.stdin.flush()  # type: ignore[union-attr]
                    live.append(i)
                except (BrokenPipeError, OSError):
                    pass
        out: list[dict[str, Any] | None] = [None] * len(self.robots)
        for i in live:
            line = self.robots[i].stdout.readline()  # type: ignore[union-attr]
            out[i] = json.loads(line) if line else None
        return out

    def kill_robot(self, i: int) -> None:
        self.robots[i].kill()
        self.robots[i].wait(10)

    def terminate_coordinator(self, timeout: float = 20.0) -> int:
        """SIGTERM the coordinator; its exit code."""
        self.coordinator.send_signal(signal.SIGTERM)
        rc = self.coordinator.wait(timeout)
        self._reader.join(5)
        return rc

    def close(self) -> None:
        for p in self.robots:
            if p.poll() is None:
                try:
                    p.stdin.write(json.dumps({"quit": True}) + "\n")  # type: ignore[union-attr]
                    p.stdin.close()  # type: ignore[union-attr]
                except (BrokenPipeError, OSError):
                    pass
        for p in self.robots:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        if self.coordinator.poll() is None:
            self.terminate_coordinator()

    def __enter__(self) -> "ProcessFleet":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_world(fleet: ProcessFleet, positions: np.ndarray, speeds: np.ndarray, dt: float, steps: int) -> dict:
    """Double integrators driven by the robots' accelerations (thesis closed loop)."""
    pos, vel = np.array(positions, float), np.array(speeds, float)
    V = len(pos)
    accels, rounds, latency, robot_ms, statuses, wall = [], [], [], [], [], []
    for k in range(steps):
        t0 = time.perf_counter()
        gaps = [None] + [float(pos[i - 1] - pos[i]) for i in range(1, V)]
        outs = fleet.step(k, gaps, vel)
        wall.append(time.perf_counter() - t0)
        if any(o is None or o["accel"] is None for o in outs):
            raise RuntimeError(f"step {k}: a robot did not apply a PMPC input: {outs}")
        a = np.array([o["accel"] for o in outs])  # type: ignore[index]
        accels.append(a)
        rounds.append(outs[0]["rounds"])  # type: ignore[index]
        latency.append(max(o["latency_ms"] for o in outs))  # type: ignore[index]
        robot_ms.append(max(o["robot_ms"] for o in outs))  # type: ignore[index]
        statuses.append(sorted({o["status"] for o in outs}))  # type: ignore[index]
        pos, vel = pos + dt * vel, vel + dt * a
    return {"accels": np.array(accels), "rounds": np.array(rounds), "latency_ms": np.array(latency),
            "robot_ms": np.array(robot_ms), "statuses": statuses, "world_step_s": np.array(wall)}


def _engine_iteration_ms(qp, keypairs, solver, steps: int) -> float:
    """Median in-process engine iteration (coordinator map + slowest robot decrypt) on the same QP."""
    from pmpc.control.closed_loop import run_closed_loop
    from pmpc_app.engine import Engine

    eng = Engine(qp, keypairs, coord_workers=1, pool_size=4)
    try:
        run_closed_loop(qp, eng.step_fn(solver), steps=steps, length_scale=1 / 20)
        per = np.array(eng.stats.coord_s) + np.array(eng.stats.decrypt_s)
        return float(1e3 * np.median(per))
    finally:
        eng.close()


def run_network_bench(vehicles: int = 4, steps: int = 300, key_bits: int = 2048, solver: str = "fista",
                      step_budget_ms: int = 1000, cpu_factor: float = 1.0) -> dict:
    """Provision a fleet, run it over loopback TLS, report latency and overhead (see module doc)."""
    from hw_config import bundled
    from pmpc.control.dual import SOLVERS
    from pmpc.control.qp import build_qp, thesis_start
    from pmpc.provision import _load_fleet, _params, generate_keys, provision

    fleet_file = bundled(f"fleets/platoon{vehicles}-robot.yaml")
    if not fleet_file.exists():
        raise ValueError(f"no bundled robot-scale fleet with {vehicles} robots")
    work = Path(tempfile.mkdtemp(prefix="pmpc-netbench-"))
    try:
        t = time.perf_counter()
        keypairs = generate_keys(vehicles, key_bits)  # kept to run the engine on the same keys
        result = provision(fleet_file, work / "fleet", key_bits=key_bits, solver=solver, keypairs=keypairs)
        provision_s = time.perf_counter() - t
        qp = build_qp(_params(_load_fleet(fleet_file)))
        pos, vel = thesis_start(qp.params, 1 / 20)
        with ProcessFleet([result.coordinator_dir], list(result.robot_dirs.values()),
                          step_budget_ms=step_budget_ms, cpu_factor=cpu_factor, log_dir=work / "logs") as fleet:
            t = time.perf_counter()
            run = run_world(fleet, pos, vel, qp.params.dt, steps)
            wall = time.perf_counter() - t
            fleet.close()
            metrics = list(fleet.metrics)
        engine_ms = _engine_iteration_ms(qp, keypairs, SOLVERS[solver], min(steps, 60))
    finally:
        shutil.rmtree(work, ignore_errors=True)  # keys and logs of a bench run are not kept
    return _report(run, metrics, wall, engine_ms, provision_s, vehicles, steps, key_bits, solver, step_budget_ms)


def _report(run, metrics, wall, engine_ms, provision_s, vehicles, steps, key_bits, solver, budget) -> dict:
    lat = run["latency_ms"]
    rounds = np.array([int(m["rounds"]) for m in metrics][:steps])
    wait = np.array([float(m["wait_ms"]) for m in metrics][:steps])
    compute = np.array([float(m["compute_ms"]) for m in metrics][:steps])
    robot = run["robot_ms"][:len(rounds)]
    busy = rounds > 0
    overhead = (wait[busy] - robot[busy]) / rounds[busy]
    round_ms = (wait[busy] + compute[busy]) / rounds[busy]
    slow = np.argsort(lat)[-max(1, steps // 100):]
    return {
        "bench": "network", "vehicles": vehicles, "steps": steps, "key_bits": key_bits, "solver": solver,
        "step_budget_ms": budget, "provision_s": round(provision_s, 3),
        "latency_ms": {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)), "max": float(lat.max())},
        "steps_over_80ms": int((lat > 80).sum()),
        "wall_s": round(wall, 3), "steps_per_s": round(steps / wall, 2),
        "rounds": {"total": int(run["rounds"].sum()), "max": int(run["rounds"].max()),
                   "median": float(np.median(run["rounds"]))},
        "overhead_per_round_ms": {"median": float(np.median(overhead)), "p90": float(np.percentile(overhead, 90))},
        "round_ms_median": float(np.median(round_ms)), "engine_iteration_ms_median": engine_ms,
        "round_vs_engine_ms": float(np.median(round_ms) - engine_ms),
        "tail": {"slowest_steps": [int(i) for i in slow], "their_rounds": [int(run["rounds"][i]) for i in slow],
                 "their_latency_ms": [round(float(lat[i]), 2) for i in slow],
                 "latency_per_round_ms_median": float(np.median(lat[busy[:len(lat)]] / np.maximum(1, run["rounds"][busy[:len(lat)]])))},
        "statuses": sorted({s for ss in run["statuses"] for s in ss}),
        "load_avg_1m": os.getloadavg()[0],
    }


def format_report(r: dict) -> str:
    """The bench's figures against the issue's targets, as lines."""
    lat, ov = r["latency_ms"], r["overhead_per_round_ms"]
    return "\n".join([
        f"V={r['vehicles']}, {r['steps']} steps, {r['key_bits']}-bit, {r['solver']}, over loopback TLS "
        f"(load {r['load_avg_1m']:.1f}):",
        f"  step latency median {lat['median']:.1f} ms (target <= 40), p99 {lat['p99']:.1f} ms, max {lat['max']:.1f} ms",
        f"  {r['steps']} steps in {r['wall_s']:.1f} s (target <= 20 s), {r['steps_per_s']:.1f} steps/s",
        f"  network overhead per round median {ov['median']:.2f} ms (target <= 1.5), p90 {ov['p90']:.2f} ms",
        f"  rounds: {r['rounds']['total']} total, {r['rounds']['max']} max; slowest steps had "
        f"{r['tail']['their_rounds']} rounds -> {r['tail']['their_latency_ms']} ms",
    ])


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m pmpc_app.bench.network", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicles", type=int, default=4)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--key-bits", type=int, default=2048)
    ap.add_argument("--solver", default="fista", choices=["pgs", "fista", "fista-carry"])
    ap.add_argument("--step-budget-ms", type=int, default=1000)
    ap.add_argument("--cpu-factor", type=float, default=1.0)
    args = ap.parse_args(argv)
    report = run_network_bench(args.vehicles, args.steps, args.key_bits, args.solver, args.step_budget_ms,
                               args.cpu_factor)
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
