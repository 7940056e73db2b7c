"""Fusion benchmark: the onboard Kalman filter against plant_sim truth.

Two ROSbots on the simulated lane, in-process (no pty: the world, sensors and
firmware objects are driven directly, so the follower sees exactly the
messages its board would publish, at the board's rates and stamps):

- the leader follows a varying speed profile (two sinusoids around 0.35 m/s);
- the follower is commanded a varying speed too: the leader's command plus a
  gap term towards a slowly moving reference gap (kept inside the front
  sensors' 0.03-0.90 m range) plus a dither, computed from *truth*, so the
  benchmark measures the filter and not a controller built on it.

The follower's ``joint_states`` (20 Hz, four wheel angles from integer encoder
ticks) and ``range/fl``/``range/fr`` (10 Hz, noise, failed reads at
``fail_rate``) go into :class:`onboard.fusion.Fusion`, whose input is the
commanded acceleration (change of commanded speed per 0.1 s period).

Compared with truth after a ``warmup_s``. Speed truth is the body's mean
speed over the control period centred on the stamp, ``(x(t+50 ms) -
x(t-50 ms)) / 0.1 s`` from the true positions: the instantaneous body speed
carries about 4 mm/s RMS of 25-100 Hz chatter from the firmware's PID (it
measures speed from tick counts every 10 ms), which no 20 Hz estimate can
follow and no controller at 10 Hz acts on. The figures against the
instantaneous speed are reported too (``*_instant``). Gap truth is the
bumper-to-bumper gap at the stamp.

- speed: fused ``v`` at every joint_states vs the naive finite difference of
  consecutive joint_states (mean wheel angle x radius / 50 ms);
- gap: fused ``gap`` at every range instant vs one raw front sensor (``fl``)
  turned into a gap with the same geometry (:func:`onboard.fusion.range_to_gap`),
  counted only on its valid readings (a failed read has no raw gap at all).

Targets: speed RMS <= 50 % of the finite difference's, gap RMS
<= 70 % of the raw sensor's, and with 20 % failed reads the fused errors stay
within 2x the nominal run's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from typing import Any, Sequence

import numpy as np

__all__ = ["run_fusion_bench", "run_fusion_suite", "format_table", "main", "TARGETS"]

#: Targets: ratio limits measured in one run.
TARGETS = {"speed_ratio": 0.5, "gap_ratio": 0.7, "degraded_factor": 2.0}
PERIOD_MS = 100
#: Speed truth = the body's mean speed over one control period centred on the stamp.
SPEED_TRUTH_HALF_MS = 50
NAMES = ("leader", "follower")


def _leader_speed(t: float) -> float:
    return 0.35 + 0.12 * math.sin(2 * math.pi * t / 8.0) + 0.06 * math.sin(2 * math.pi * t / 3.1)


def _reference_gap(t: float) -> float:
    return 0.45 + 0.15 * math.sin(2 * math.pi * t / 11.0)


def _follower_speed(t: float, v_lead_cmd: float, gap_true: float) -> float:
    v = v_lead_cmd + 1.0 * (gap_true - _reference_gap(t)) + 0.04 * math.sin(2 * math.pi * t / 2.3)
    return min(0.9, max(0.0, v))


def _robot(fail_rate: float) -> Any:
    from hw_config import bundled, load_robot

    robot = load_robot(bundled("robots/rosbot2.yaml"))
    sensors = {k: dataclasses.replace(s, fail_rate=fail_rate) for k, s in robot.range_sensors.items()}
    return dataclasses.replace(robot, range_sensors=sensors)


class _Recorder:
    """Estimates and truth, compared once the run is over (speed truth needs the future)."""

    def __init__(self, warmup_s: float) -> None:
        self.warmup_s = warmup_s
        self.x_by_ms: dict[int, float] = {}
        self.speed: list[tuple[int, float, float, float]] = []  # (t_ms, fused, finite diff, instantaneous truth)
        self.gap_fused: list[float] = []
        self.gap_raw: list[float] = []
        self.gap_std: list[float] = []

    def position(self, t_ms: int, x: float) -> None:
        self.x_by_ms[t_ms] = x

    def speed_sample(self, t: float, fused: float, fd: float | None, truth: float) -> None:
        if t >= self.warmup_s and fd is not None:
            self.speed.append((round(t * 1000), fused, fd, truth))

    def gap(self, t: float, fused: float, std: float, raw: float | None, truth: float) -> None:
        if t >= self.warmup_s:
            self.gap_fused.append(fused - truth)
            self.gap_std.append(std)
            if raw is not None:
                self.gap_raw.append(raw - truth)

    def speed_errors(self, half_ms: int = SPEED_TRUTH_HALF_MS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(fused, finite-diff) errors against the centred-average truth, and against the instantaneous one."""
        rows, inst = [], []
        for t_ms, fused, fd, v_inst in self.speed:
            x0, x1 = self.x_by_ms.get(t_ms - half_ms), self.x_by_ms.get(t_ms + half_ms)
            inst.append((fused - v_inst, fd - v_inst))
            if x0 is not None and x1 is not None:
                v = (x1 - x0) / (2 * half_ms / 1000.0)
                rows.append((fused - v, fd - v))
        both = np.array(rows).reshape(-1, 2)
        return both[:, 0], both[:, 1], np.array(inst).reshape(-1, 2)


def _rms(errors: Sequence[float]) -> float:
    return float(np.sqrt(np.mean(np.square(errors)))) if len(errors) else math.nan


class _Follower:
    """Feeds the follower's board messages into the filter and the naive baselines."""

    def __init__(self, fusion: Any, cfg: Any, rec: _Recorder) -> None:
        from onboard.fusion import range_to_gap

        self.fusion, self.cfg, self.rec = fusion, cfg, rec
        self._range_to_gap = range_to_gap
        self._last_wheel: tuple[float, float] | None = None

    def messages(self, t: float, due: list[tuple[str, Any]], speed: float, gap: float) -> None:
        raw_gap: float | None = None
        ranged = False
        for key, msg in due:
            stamp = msg.header.stamp.to_sec() if hasattr(msg, "header") else t
            if key == "joint_states":
                self._wheels(stamp, msg.position, speed)
            elif key in ("range/fl", "range/fr"):
                name = key.split("/")[1]
                self.fusion.update_range(stamp, name, msg.range)
                ranged = True
                if name == "fl":
                    raw_gap = self._raw_gap(msg.range)
        if ranged:
            est = self.fusion.estimate()
            self.rec.gap(t, est.gap, est.std_gap, raw_gap, gap)

    def _wheels(self, stamp: float, angles: Sequence[float], truth: float) -> None:
        self.fusion.update_wheels(stamp, list(angles))
        dist = float(np.mean(angles)) * self.cfg.wheel_radius_m
        fd = None
        if self._last_wheel is not None:
            t0, d0 = self._last_wheel
            fd = (dist - d0) / (stamp - t0)
        self._last_wheel = (stamp, dist)
        self.rec.speed_sample(stamp, self.fusion.estimate().v, fd, truth)

    def _raw_gap(self, r: float) -> float | None:
        mount = self.cfg.mounts["fl"]
        if not (mount.min_m <= r <= mount.max_m):
            return None  # failed read (-1), nothing in range (8.19): no raw gap exists
        return self._range_to_gap(r, mount, self.cfg.front_x_m)


def run_fusion_bench(seconds: float = 60.0, fail_rate: float = 0.0, seed: int = 0,
                     warmup_s: float = 1.0) -> dict[str, Any]:
    """Run the two-robot scene for ``seconds`` of simulated time; errors vs truth."""
    from onboard.fusion import Fusion, FusionConfig
    from plant_sim.firmware import Firmware
    from plant_sim.world import World

    if not seconds > warmup_s:
        raise ValueError(f"seconds must exceed the warm-up ({warmup_s} s), got {seconds!r}")
    if not 0.0 <= fail_rate < 1.0:
        raise ValueError(f"fail_rate must be in [0, 1), got {fail_rate!r}")
    robot = _robot(fail_rate)
    v0, gap0 = _leader_speed(0.0), _reference_gap(0.0)
    world = World(robot, NAMES, [gap0], [v0, v0], seed=seed)
    firmwares = [Firmware(r, world, joint_states_on=True) for r in world.robots]
    cfg = FusionConfig.from_robot(robot)
    fusion = Fusion(cfg, t0=0.0, v0=v0)
    rec = _Recorder(warmup_s)
    follower = _Follower(fusion, cfg, rec)
    v_cmd_prev = v0
    for fw in firmwares:
        fw.cmd_vel(0, v0, 0.0)
    while world.time_ms < round(seconds * 1000):
        world.pid_tick()
        t_ms = world.time_ms
        due = [fw.tick(t_ms) for fw in firmwares]
        truth_v, truth_gap = world.robots[1].speed, world.gaps()[0]
        rec.position(t_ms, world.robots[1].x)
        follower.messages(t_ms / 1000.0, due[1], truth_v, truth_gap)
        if t_ms % PERIOD_MS == 0:
            t = t_ms / 1000.0
            v_lead = _leader_speed(t)
            v_follow = _follower_speed(t, v_lead, truth_gap)
            firmwares[0].cmd_vel(t_ms, v_lead, 0.0)
            firmwares[1].cmd_vel(t_ms, v_follow, 0.0)
            fusion.set_command((v_follow - v_cmd_prev) / (PERIOD_MS / 1000.0))
            v_cmd_prev = v_follow
    return _summary(rec, fusion, world, seconds, fail_rate, seed)


def _summary(rec: _Recorder, fusion: Any, world: Any, seconds: float, fail_rate: float,
             seed: int) -> dict[str, Any]:
    err_fused, err_fd, err_inst = rec.speed_errors()
    speed_fused, speed_fd = _rms(err_fused), _rms(err_fd)
    gap_fused, gap_raw = _rms(rec.gap_fused), _rms(rec.gap_raw)
    health = {name: dataclasses.asdict(h) for name, h in fusion.health.items()}
    return {
        "seconds": seconds, "fail_rate": fail_rate, "seed": seed,
        "speed_rms_fused": speed_fused, "speed_rms_fd": speed_fd, "speed_ratio": speed_fused / speed_fd,
        "speed_max_abs_fused": float(np.max(np.abs(err_fused))),
        "speed_rms_fused_instant": _rms(err_inst[:, 0]), "speed_rms_fd_instant": _rms(err_inst[:, 1]),
        "gap_rms_fused": gap_fused, "gap_rms_raw": gap_raw, "gap_ratio": gap_fused / gap_raw,
        "gap_max_abs_fused": float(np.max(np.abs(rec.gap_fused))),
        "gap_std_mean": float(np.mean(rec.gap_std)),
        "speed_samples": len(err_fused), "gap_samples": len(rec.gap_fused),
        "raw_valid_samples": len(rec.gap_raw),
        "sensor_health": health,
        "collisions": len(world.collisions),
    }


def run_fusion_suite(seconds: float = 60.0, seed: int = 0, fail_rate: float = 0.2) -> dict[str, Any]:
    """The nominal run, the degraded run, and the three target checks."""
    nominal = run_fusion_bench(seconds, 0.0, seed)
    degraded = run_fusion_bench(seconds, fail_rate, seed)
    factor = max(degraded["speed_rms_fused"] / nominal["speed_rms_fused"],
                 degraded["gap_rms_fused"] / nominal["gap_rms_fused"])
    checks = {
        "speed_ratio": nominal["speed_ratio"] <= TARGETS["speed_ratio"],
        "gap_ratio": nominal["gap_ratio"] <= TARGETS["gap_ratio"],
        "degraded_factor": factor <= TARGETS["degraded_factor"] and math.isfinite(factor),
    }
    return {"nominal": nominal, "degraded": degraded, "degraded_factor": factor, "checks": checks,
            "ok": all(checks.values())}


def format_table(suite: dict[str, Any]) -> str:
    """The figures as a plain-text table (mm/s and mm)."""
    rows = [("run", "speed RMS fused", "finite diff", "ratio", "gap RMS fused", "raw fl", "ratio")]
    for label, r in (("nominal", suite["nominal"]), (f"fail {suite['degraded']['fail_rate']:.0%}", suite["degraded"])):
        rows.append((label, f"{1e3 * r['speed_rms_fused']:.2f} mm/s", f"{1e3 * r['speed_rms_fd']:.2f} mm/s",
                     f"{r['speed_ratio']:.2f}", f"{1e3 * r['gap_rms_fused']:.2f} mm",
                     f"{1e3 * r['gap_rms_raw']:.2f} mm", f"{r['gap_ratio']:.2f}"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.rjust(w) if i else cell.ljust(w) for i, (cell, w) in enumerate(zip(row, widths)))
             for row in rows]
    n = suite["nominal"]
    lines.append(f"(nominal vs the instantaneous body speed: fused {1e3 * n['speed_rms_fused_instant']:.2f} mm/s, "
                 f"finite diff {1e3 * n['speed_rms_fd_instant']:.2f} mm/s)")
    c, t = suite["checks"], TARGETS
    lines.append("")
    lines.append(f"targets: speed ratio <= {t['speed_ratio']:.2f} [{'ok' if c['speed_ratio'] else 'FAIL'}]  "
                 f"gap ratio <= {t['gap_ratio']:.2f} [{'ok' if c['gap_ratio'] else 'FAIL'}]  "
                 f"degraded/nominal {suite['degraded_factor']:.2f} <= {t['degraded_factor']:.1f} "
                 f"[{'ok' if c['degraded_factor'] else 'FAIL'}]")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m pmpc_app.bench.fusion``: print the table; exit 1 if a target is missed."""
    parser = argparse.ArgumentParser(prog="python -m pmpc_app.bench.fusion", description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per run (default 60)")
    parser.add_argument("--fail-rate", type=float, default=0.2, help="failed-read rate of the degraded run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="PATH|-", help="also write the figures as JSON ('-' = stdout)")
    args = parser.parse_args(argv)
    if not args.seconds > 1.0 or not 0.0 <= args.fail_rate < 1.0:
        parser.error("--seconds must exceed 1 and --fail-rate be in [0, 1)")
    suite = run_fusion_suite(args.seconds, args.seed, args.fail_rate)
    print(format_table(suite))
    if args.json:
        text = json.dumps(suite, indent=2, sort_keys=True)
        if args.json == "-":
            print(text)
        else:
            with open(args.json, "w", encoding="utf-8") as fh:
                fh.write(text + "\n")
    return 0 if suite["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
