"""Did the firmware's ramp cut a plan short, and did it matter?

The thesis's QP has no input bounds, while the CORE2 firmware ramps its
speed set-point at ~1.5 m/s^2 (and the command shaper clips there too), so
a planned acceleration beyond the ramp is not what is driven. Which way a
clip errs decides whether it matters:

- a clipped *brake* leaves the robot further ahead than planned: the gap
  to its follower only widens, the gap to its own predecessor shrinks. It
  matters for a follower near its predecessor;
- a clipped *speed-up* leaves the robot behind where planned: its own gap
  widens, its follower's shrinks. It matters when its follower is near.

This module counts, from the onboard traces alone, the periods in which a
robot drove the plan and the plan asked for more than the ramp, and of
those the ones that matter by these rules ("near": within ``d_safe +
near_m``).
"""

from __future__ import annotations

from typing import Mapping, Sequence

__all__ = ["clipped_inputs"]


def clipped_inputs(onboard: Mapping[str, Sequence[dict]], robots: Sequence[str], ramp_mps2: float,
                   d_safe_m: float, near_m: float = 0.1) -> dict:
    """Per robot: plan periods, those beyond the ramp, the most extreme planned input, and the
    clips that matter (module docstring: a follower's brake near its predecessor, a speed-up
    with its own follower near)."""
    per: dict[str, dict] = {}
    for i, name in enumerate(robots):
        rows = [r for r in onboard.get(name, ()) if r.get("mode") == "pmpc" and r.get("accel") is not None]
        over = [r for r in rows if abs(float(r["accel"])) > ramp_mps2 + 1e-9]
        behind = {round(float(r["t"]), 2): r.get("gap") for r in onboard.get(robots[i + 1], ())} \
            if i + 1 < len(robots) else {}

        def near(gap) -> bool:
            return gap is not None and float(gap) < d_safe_m + near_m

        mattered = [r for r in over
                    if (float(r["accel"]) < 0 and i > 0 and near(r.get("gap")))
                    or (float(r["accel"]) > 0 and near(behind.get(round(float(r["t"]), 2))))]
        worst = max(rows, key=lambda r: abs(float(r["accel"])), default=None)
        per[name] = {
            "plan_periods": len(rows),
            "beyond_ramp": len(over),
            "mattered": len(mattered),
            "extreme_accel_mps2": None if worst is None else round(float(worst["accel"]), 4),
            "extreme_at_s": None if worst is None else round(float(worst["t"]), 2),
        }
    return {"ramp_mps2": ramp_mps2, "near_m": near_m, "robots": per,
            "mattered_total": sum(p["mattered"] for p in per.values())}
