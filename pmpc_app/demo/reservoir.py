"""Filling every robot's obfuscator reservoir before a real-time run (the platoon is parked then).

A real robot fills its reservoir while parked or charging (``pmpc keys
reservoir``, docs/robot-cpu.md); the demo and the bench do the same for the
run's control periods plus a margin before any robot starts, so the robots
measured drive as a filled robot would. Done at host speed; the board time
it stands for is this host's CPU time x the calibrated crypto factor.
"""

from __future__ import annotations

import math
from pathlib import Path

__all__ = ["MARGIN", "fill_fleet", "line", "periods_with_margin"]

#: Extra periods over the run's: the robots start one after another and a step may be retried.
MARGIN = 0.1


def periods_with_margin(periods: int) -> int:
    return periods + max(50, math.ceil(MARGIN * periods))


def fill_fleet(robots_dir: Path, robots: list[str], periods: int, crypto_factor: float,
               own_randomness: str = "uniform") -> dict:
    """Fill each robot's reservoir in its key store; what was precomputed, per robot and in total."""
    from onboard.reservoir_fill import fill_reservoir
    from pmpc.crypto.keystore import load_robot_store
    from pmpc.crypto.reservoir import DEFAULT_NAME

    per_key = periods_with_margin(periods)
    out = {"per_key": per_key, "crypto_factor": crypto_factor, "robots": {}}
    for name in robots:
        store = load_robot_store(robots_dir / name)
        res = fill_reservoir(store, robots_dir / name / DEFAULT_NAME, per_key, own_randomness=own_randomness)
        out["robots"][name] = {"keys": res.keys, "obfuscators": res.total, "host_cpu_s": round(res.cpu_s, 3),
                               "board_s": round(res.cpu_s * crypto_factor, 2)}
    out["host_cpu_s"] = round(sum(r["host_cpu_s"] for r in out["robots"].values()), 3)
    out["board_s"] = round(sum(r["board_s"] for r in out["robots"].values()), 2)
    return out


def line(filled: dict) -> str:
    """The demo's one line about it."""
    return (f"reservoir: {filled['per_key']} per key precomputed while parked, {filled['board_s']:.1f} s of "
            f"board time ({filled['host_cpu_s']:.1f} s here at crypto x{filled['crypto_factor']:.2f})")
