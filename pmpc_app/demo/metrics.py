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

from onboard.service import PARKED
from pmpc_app.demo.plan_limits import clipped_inputs
from pmpc_app.demo.string_stability import steady_window, trace_string_stability

__all__ = ["load_onboard_trace", "compute_metrics", "round_cpu", "gap_excess_after", "leader_slows_at",
           "brakes_before_leader", "WINDOWS", "MOVING_MPS"]

#: A follower slower than this is standing, and its time gap is not defined.
MOVING_MPS = 0.05

#: The time gap (gap / speed) is a headway while driving: below this speed (a follower
#: creeping the last centimetres up to d_safe after a stop) it grows without bound and
#: says nothing about whether the platoon holds together.
DRIVING_MPS = 0.2

#: At most this fast counts as standing (the run's end).
STANDING_MPS = 0.02

#: The leader "slows" once its speed falls below this fraction of its speed at the start of
#: the gap-excess window (the brake, the tram's slow section, the mission's closing stop; a
#: sinusoid's swing of +-15 % is not slowing).
SLOWING_FRACTION = 0.75

#: Gap excess is scored from this long after the start (the platoon forms before).
EXCESS_AFTER_S = 5.0

#: What each figure of ``metrics.json`` is taken over (written into it as ``windows``).
WINDOWS = {
    "collisions": "whole run, every pair of robots (the simulator's contacts)",
    "min_gap_m": "whole run, every simulator sample of every neighbour pair, start-up included "
                 "(true bumper-to-bumper gaps, not the sensors')",
    "time_gap_s": f"whole run, the samples where that follower drives faster than {DRIVING_MPS} m/s (gap / speed)",
    "distance_m": "first to last simulator sample",
    "deadline_misses": "whole run, robot-steps (one per robot per period) that ended late or that the robot "
                       "skipped (skipped_periods), from each robot's first command (its parked periods before "
                       "the world started are in parked_s)",
    "robot_steps": "whole run, periods every robot ran or skipped from its first command (the denominator of "
                   "deadline_misses)",
    "skipped_periods": "per robot, periods of the protocol's step grid it ran no tick for (its loop overran "
                       "past the next period, or its process was down), from its first command",
    "parked_s": "per robot, seconds parked before its first command: the world had not started and the "
                "robot commanded nothing while the platoon's stacks came up (the readiness barrier)",
    "plan_clipped": "whole run, pmpc periods whose planned acceleration exceeded the firmware's ramp "
                    "(mattered: a clip that closes a gap within d_safe + near_m)",
    "fallback_s": "whole run, seconds per robot in fallback, including the start-up hysteresis (5 good steps)",
    "brake_s": "whole run, seconds per robot in brake",
    "steps_cut": "whole run, the leader's steps ended by the iteration budget",
    "iterations_total": "whole run, rounds of the leader's steps",
    "iterations_max": "whole run, the most rounds in one step",
    "step_latency_ms": "steps that ran the protocol from each robot's first command; per step the slowest "
                       "robot's wall-clock time from its contribution to the final mu",
    "wall_s": "the whole demo run on this machine, provisioning (key generation) included",
    "standing_at_end": f"every robot slower than {STANDING_MPS} m/s at the last simulator sample "
                       "(the mission ends at the scenario's duration and the platoon stops before the run does)",
    "worst_step": "the coordinator's slowest step (wall clock); its parts add up to wall_ms",
    "gap_excess_m": f"from {EXCESS_AFTER_S:g} s after the start until the leader slows (its speed below "
                    f"{SLOWING_FRACTION:g} x its speed then), every follower: true gap - (d_safe + headway x "
                    "its speed), from the simulator's trace; the largest is how far the platoon came apart",
    "brake_before_leader": "the start until the leader slows (as for gap_excess_m), per follower: the periods "
                           "it spent in brake and the first of them",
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
        driving = v > DRIVING_MPS
        tg = gap[driving] / v[driving]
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


def skipped_periods(rows: list[dict]) -> int:
    """Steps of the grid between a robot's consecutive ticks that it ran no tick for.

    A skipped period is a step without this robot's contribution (the
    coordinator closes it degraded for every robot): a missed deadline of
    this robot's too, though no trace row says so.
    """
    ks = [int(r["k"]) for r in rows if "k" in r]
    return int(sum(b - a - 1 for a, b in zip(ks, ks[1:]) if b > a + 1))


def _quantiles(values: list[float]) -> dict | None:
    if not values:
        return None
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "count": int(a.size)}


def leader_slows_at(trace, after_s: float = EXCESS_AFTER_S) -> float | None:
    """When the leader slows (see :data:`SLOWING_FRACTION`), from ``after_s`` on; the last sample's
    time if it never does; None when the trace ends before ``after_s`` or the leader stands then."""
    t, v = trace.t, trace.v
    if not t.size or t[-1] < after_s:
        return None
    k0 = int(np.searchsorted(t, after_s))
    v0 = float(v[k0, 0])
    if v0 <= MOVING_MPS:
        return None
    slow = np.nonzero(v[k0:, 0] < SLOWING_FRACTION * v0)[0]
    return float(t[k0 + slow[0]]) if slow.size else float(t[-1])


def gap_excess_after(trace, d_safe, headway, after_s: float = EXCESS_AFTER_S) -> dict | None:
    """The largest gap excess over the followers, ``gap - (d_safe + headway x v)``, from ``after_s``
    until the leader slows, from the simulator's trace (true gaps and speeds).

    ``d_safe`` and ``headway`` are one value for every follower or one per follower. A follower
    that fell behind shows as a large excess: the platoon came apart; one that holds its gap, as
    about zero. None without such a window.
    """
    end = leader_slows_at(trace, after_s)
    followers = trace.v.shape[1] - 1 if trace.v.ndim == 2 else 0
    if end is None or followers < 1:
        return None
    d = np.broadcast_to(np.asarray(d_safe, dtype=float), (followers,))
    h = np.broadcast_to(np.asarray(headway, dtype=float), (followers,))
    win = (trace.t >= after_s) & (trace.t < end)
    if not win.any():
        return None
    excess = trace.gap[win] - (d + h * trace.v[win, 1:])
    k, i = np.unravel_index(int(np.argmax(excess)), excess.shape)
    return {
        "max_m": float(excess[k, i]),
        "robot": trace.robots[i + 1],
        "t_s": float(trace.t[win][k]),
        "per_robot": {trace.robots[j + 1]: float(excess[:, j].max()) for j in range(followers)},
        "window_s": [after_s, end],
    }


def brakes_before_leader(onboard: dict[str, list[dict]], robots: list[str], until_s: float | None,
                         dt: float) -> dict:
    """Per follower, its time in brake before ``until_s`` (the leader slows) and when it began."""
    out = {}
    for name in robots[1:]:
        early = [float(r["t"]) for r in onboard.get(name, [])
                 if r.get("mode") == "brake" and (until_s is None or float(r["t"]) < until_s)]
        out[name] = {"periods": len(early), "s": round(dt * len(early), 3),
                     "first_t_s": min(early) if early else None}
    return out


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
                    ramp_mps2: float = 1.5, mission_end_s: float | None = None,
                    headway=0.0, d_safe_each=None) -> dict:
    """The ``metrics.json`` document of a run (``headway``, ``d_safe_each``: one value, or one per
    follower, for the gap excess; ``d_safe_each`` defaults to ``d_safe``)."""
    robots = trace.robots
    parked = {name: sum(1 for r in rows if r.get("mode") == PARKED) for name, rows in onboard.items()}
    onboard = {name: [r for r in rows if r.get("mode") != PARKED] for name, rows in onboard.items()}
    leader_rows = onboard.get(robots[0], []) if robots else []
    iterations = [int(r.get("rounds", 0)) for r in leader_rows]
    skipped = {name: skipped_periods(rows) for name, rows in onboard.items()}
    misses = sum(1 for rows in onboard.values() for r in rows if r.get("link") == "late") + sum(skipped.values())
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
        "gap_excess_m": gap_excess_after(trace, d_safe if d_safe_each is None else d_safe_each, headway),
        "brake_before_leader": brakes_before_leader(onboard, list(robots), leader_slows_at(trace), dt),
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
        "robot_steps": int(sum(len(rows) for rows in onboard.values()) + sum(skipped.values())),
        "skipped_periods": skipped,
        "plan_clipped": clipped_inputs(onboard, robots, ramp_mps2, d_safe),
        "fallback_s": {name: round(dt * sum(1 for r in rows if r.get("mode") == "fallback"), 3)
                       for name, rows in onboard.items()},
        "parked_s": {name: round(dt * n, 3) for name, n in parked.items()},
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
