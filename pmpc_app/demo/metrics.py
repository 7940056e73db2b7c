"""Demo metrics, scored as AUTOTRAC 2020 scores a run (thesis appendix A).

Inputs are what the run left on disk: the simulator's trace (the physical
truth: positions, speeds, bumper gaps, collisions) and each onboard
process's per-period trace (its mode, link status, rounds, step latency).
Time gaps are ``gap / speed`` of each follower, reported as the median, the
70th and the 90th percentile (AUTOTRAC's ``tg_med + tg_perc70 +
tg_perc90``), over the samples where the follower moves.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pmpc_app.demo.plan_limits import clipped_inputs
from pmpc_app.demo.string_stability import steady_window, trace_string_stability

__all__ = ["load_onboard_trace", "compute_metrics", "round_cpu", "WINDOWS", "MOVING_MPS"]

#: A follower slower than this is standing, and its time gap is not defined.
MOVING_MPS = 0.05

#: At most this fast counts as standing (the run's end).
STANDING_MPS = 0.02

#: What each figure of ``metrics.json`` is taken over (written into it as ``windows``).
WINDOWS = {
    "collisions": "whole run, every pair of robots (the simulator's contacts)",
    "min_gap_m": "whole run, every simulator sample of every neighbour pair, start-up included "
                 "(true bumper-to-bumper gaps, not the sensors')",
    "time_gap_s": f"whole run, the samples where that follower moves faster than {MOVING_MPS} m/s (gap / speed)",
    "distance_m": "first to last simulator sample",
    "deadline_misses": "whole run, robot-steps (one per robot per period) that ended late",
    "robot_steps": "whole run, periods every robot ran (the denominator of deadline_misses)",
    "plan_clipped": "whole run, pmpc periods whose planned acceleration exceeded the firmware's ramp "
                    "(mattered: a clip that closes a gap within d_safe + near_m)",
    "fallback_s": "whole run, seconds per robot in fallback, including the start-up hysteresis (5 good steps)",
    "brake_s": "whole run, seconds per robot in brake",
    "steps_cut": "whole run, the leader's steps ended by the iteration budget",
    "iterations_total": "whole run, rounds of the leader's steps",
    "iterations_max": "whole run, the most rounds in one step",
    "step_latency_ms": "steps that ran the protocol; per step the slowest robot's wall-clock time from its "
                       "contribution to the final mu",
    "wall_s": "the whole demo run on this machine, provisioning (key generation) included",
    "standing_at_end": f"every robot slower than {STANDING_MPS} m/s at the last simulator sample "
                       "(the mission ends at the scenario's duration and the platoon stops before the run does)",
    "worst_step": "the coordinator's slowest step (wall clock); its parts add up to wall_ms",
    "robot_round_cpu_ms": "whole run, per robot, the rounds it answered: its PMPC client's CPU time on its "
                          "own thread per round (parse, validate, decrypt, decode, project, answer), a step's "
                          "first round and its later rounds apart; not stretched by --robot-cpu-factor",
}


def load_onboard_trace(path: Path | str) -> list[dict]:
    """The per-period records one ``pmpc onboard --trace`` wrote (tolerates a torn last line)."""
    rows = []
    for line in Path(path).read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return rows


def _pct(values, q) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def _time_gaps(trace) -> list[dict]:
    out = []
    for i in range(1, trace.v.shape[1]):
        v, gap = trace.v[:, i], trace.gap[:, i - 1]
        moving = v > MOVING_MPS
        tg = gap[moving] / v[moving]
        out.append({"robot": trace.robots[i], "median": _pct(tg, 50), "p70": _pct(tg, 70), "p90": _pct(tg, 90)})
    return out


def _latency(onboard: dict[str, list[dict]]) -> dict:
    """Step latency as the slowest robot saw it, per step (steps that ran the protocol)."""
    per_step: dict[int, float] = {}
    for rows in onboard.values():
        for r in rows:
            if r.get("link") in ("ok", "late", "degraded"):
                per_step[r["k"]] = max(per_step.get(r["k"], 0.0), float(r.get("latency_ms", 0.0)))
    lat = np.array(list(per_step.values()))
    if lat.size == 0:
        return {"median": None, "p99": None, "max": None, "steps": 0}
    return {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)), "max": float(lat.max()),
            "steps": int(lat.size)}


def _quantiles(values: list[float]) -> dict | None:
    if not values:
        return None
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "count": int(a.size)}


def round_cpu(onboard: dict[str, list[dict]]) -> dict:
    """Per robot: median and p99 of its CPU time per round (ms), first rounds and later apart.

    From the traces' ``cpu_first_ms`` / ``cpu_later_ms`` (see
    :class:`onboard.service.TickRecord`); a robot whose trace has neither
    (the baseline, or a trace from before they existed) is left out.
    """
    out = {}
    for name, rows in onboard.items():
        first = [float(r["cpu_first_ms"]) for r in rows if r.get("cpu_first_ms") is not None]
        later = [float(v) for r in rows for v in (r.get("cpu_later_ms") or ())]
        if first or later:
            out[name] = {"first": _quantiles(first), "later": _quantiles(later)}
    return out


def compute_metrics(trace, onboard: dict[str, list[dict]], *, scenario: str, controller: str,
                    key_bits: int | None, wall_s: float, d_safe: float, dt: float,
                    ramp_mps2: float = 1.5, mission_end_s: float | None = None) -> dict:
    """The ``metrics.json`` document of a run."""
    robots = trace.robots
    leader_rows = onboard.get(robots[0], []) if robots else []
    iterations = [int(r.get("rounds", 0)) for r in leader_rows]
    misses = sum(1 for rows in onboard.values() for r in rows if r.get("link") == "late")
    min_gap = float(np.min(trace.gap)) if trace.gap.size else None
    where = None
    if trace.gap.size:
        k, i = np.unravel_index(int(np.argmin(trace.gap)), trace.gap.shape)
        where = {"t_s": float(trace.t[k]), "pair": [robots[i], robots[i + 1]]}
    return {
        "scenario": scenario,
        "controller": controller,
        "vehicles": len(robots),
        "collisions": {"count": len(trace.collisions), "list": trace.collisions},
        "min_gap_m": min_gap,
        "min_gap_at": where,
        "d_safe_m": d_safe,
        "gap_below_d_safe_minus_2cm": bool(min_gap is not None and min_gap < d_safe - 0.02),
        "time_gap_s": _time_gaps(trace),
        # scored over the mission's steady part, never the closing stop after its end
        "string_stability": trace_string_stability(
            trace, None if mission_end_s is None or not trace.t.size
            else steady_window(min(mission_end_s, float(trace.t[-1])))),
        "distance_m": {name: float(trace.x[-1, i] - trace.x[0, i]) for i, name in enumerate(robots)}
        if trace.x.size else {},
        "deadline_misses": int(misses),
        "robot_steps": int(sum(len(rows) for rows in onboard.values())),
        "plan_clipped": clipped_inputs(onboard, robots, ramp_mps2, d_safe),
        "fallback_s": {name: round(dt * sum(1 for r in rows if r.get("mode") == "fallback"), 3)
                       for name, rows in onboard.items()},
        "brake_s": {name: round(dt * sum(1 for r in rows if r.get("mode") == "brake"), 3)
                    for name, rows in onboard.items()},
        "steps_cut": int(sum(1 for r in leader_rows if r.get("cut"))),
        "iterations_total": int(sum(iterations)),
        "iterations_max": int(max(iterations)) if iterations else 0,
        "step_latency_ms": _latency(onboard),
        "robot_round_cpu_ms": round_cpu(onboard),
        "simulated_s": float(trace.t[-1]) if trace.t.size else 0.0,
        "standing_at_end": bool(trace.v.size and np.all(np.abs(trace.v[-1]) < STANDING_MPS)),
        "wall_s": round(wall_s, 2),
        "key_bits": key_bits,
        "windows": dict(WINDOWS),
    }


def _leader_slows_at(trace, t_from: float, drop_mps: float = 0.1) -> float:
    """The first time after ``t_from`` the leader is ``drop_mps`` below its fastest speed so far."""
    v0, t = trace.v[:, 0], trace.t
    fastest = np.maximum.accumulate(np.where(t >= t_from, v0, 0.0))
    slow = np.nonzero((t >= t_from) & (v0 < fastest - drop_mps))[0]
    return float(t[slow[0]]) if slow.size else float(t[-1])


def gap_excess_after(trace, t_from: float = 5.0, *, d_safe: float = 0.5, headway_s: float = 0.1,
                     t_until: float | None = None) -> dict | None:
    """How far the platoon has come apart: the largest follower gap beyond the gap it should hold.

    Excess = gap - (``d_safe`` + ``headway_s`` x the follower's speed), from
    ``t_from`` (the start-up is the join's business) until the leader slows
    (``t_until``, default: the leader 0.1 m/s below its fastest so far), so a
    brake or the mission's closing stop, where gaps legitimately open, is
    not counted. Scored from the simulator's trace. None for a trace too short.
    """
    if not trace.t.size or trace.v.shape[1] < 2:
        return None
    end = _leader_slows_at(trace, t_from) if t_until is None else t_until
    rows = (trace.t >= t_from) & (trace.t < end)
    if not rows.any():
        return None
    excess = trace.gap[rows] - (d_safe + headway_s * trace.v[rows, 1:])
    per = {trace.robots[i + 1]: round(float(excess[:, i].max()), 4) for i in range(excess.shape[1])}
    return {"max_m": max(per.values()), "per_robot": per, "from_s": t_from, "until_s": round(end, 2)}
