#!/usr/bin/env python3
"""Plaintext model of the robot-scale platoon on a leader profile, for sweeping
string-stability candidates before confirming them hardware-in-the-loop.

The controller is the deployed one (the fleet's soft QP, its robot slices and
contributions, the leader's previewed cap, FISTA-carry with the demo's
iteration budget, the command shaper); the plant is a lagged double
integrator fitted to a lockstep demo's onboard traces (the measured speed a
period later is ``v + 0.75 (v_cmd - v)``: a first-order lag of ~0.07 s on
the commanded speed, behind the firmware's 1.5 m/s^2 ramp). No sensor noise,
no supervisor: a ranking tool, not a replacement for ``pmpc demo``.

    python3 scripts/string_sweep.py                       # every candidate
    python3 scripts/string_sweep.py --only base,own+0.1   # some of them

``follower_ref``: ``fixed`` (v_follow, the thesis), ``cap`` (the leader's
previewed cap: needs the leader's mission at every follower), ``ahead`` (the
robot ahead's speed a period ago, noise-free here; the fused estimate on the
robots is 3.4 cm/s noisy), ``own`` (the follower's own speed), each plus
``ref_margin`` and never above v_follow (except ``cap``).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hw_config import load_fleet, load_scenario  # noqa: E402
from onboard.command import CommandShaper  # noqa: E402
from onboard.runtime import leader_speed_cap  # noqa: E402
from onboard.service import preview_cap  # noqa: E402
from pmpc.control.dual import FISTA_CARRY  # noqa: E402
from pmpc.control.qp import build_qp  # noqa: E402
from pmpc_app.demo.string_stability import string_stability  # noqa: E402
from pmpc.provision import _params  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TAU_S = 0.072          # speed lag behind the commanded speed (alpha 0.75 per 0.1 s)
RAMP = 1.5
SUB = 10               # plant substeps per control period


def simulate(params, scenario, *, follower_ref: str = "fixed", ref_margin: float = 0.0,
             duration: float | None = None, max_iter: int | None = 8, tau: float = TAU_S,
             start_gaps=None, start_speeds=None, ahead_lag: int = 1) -> dict:
    qp = build_qp(params)
    V, N, dt = params.vehicles, params.horizon, params.dt
    slices = [qp.robot_slice(i) for i in range(V)]
    setpoint = scenario.leader.setpoint
    cap = leader_speed_cap(setpoint, params.v_lead, params.v_platoon)
    duration = scenario.duration_s if duration is None else duration
    steps = int(round(duration / dt))
    gaps = np.array(start_gaps, float)
    v = np.array(start_speeds, float)
    x = np.concatenate([[0.0], -np.cumsum(gaps)])
    shapers = [CommandShaper(dt, 1.0, RAMP) for _ in range(V)]
    for s, vi in zip(shapers, v):
        s.reset(vi)
    drive = v.copy()                      # the firmware's ramped set-point
    mu = np.zeros(qp.n_mu)
    mom = FISTA_CARRY.new_momentum()
    alpha = 1.0 - math.exp(-dt / SUB / tau)
    ts, vs, gs = [], [], []
    v_prev = v.copy()                     # speeds a period ago: a sensed speed lags
    for k in range(steps):
        t = k * dt
        v_caps = preview_cap(cap, t, dt, N)
        refs = [setpoint(t)]
        for i in range(1, V):
            if follower_ref == "fixed":
                refs.append(None)
            elif follower_ref == "cap":          # the leader's cap now, plus a margin
                refs.append(float(v_caps[0]) + ref_margin)
            elif follower_ref == "ahead":        # the robot ahead's speed (sensed), plus a margin
                refs.append(min(params.v_follow, float(v_prev[i - 1]) + ref_margin))
            elif follower_ref == "own":          # its own speed, plus a margin
                refs.append(min(params.v_follow, float(v[i]) + ref_margin))
            else:
                raise ValueError(follower_ref)
        shares = [slices[0].contribution(np.array([v[0], 1.0]), v_set=refs[0], v_cap=v_caps)]
        shares += [slices[i].contribution(np.array([x[i - 1] - x[i], v[i], 1.0]), v_set=refs[i])
                   for i in range(1, V)]
        sol = FISTA_CARRY.solve_qp(qp, np.sum(shares, axis=0), mu, max_iter, momentum=mom)
        mu = sol.mu
        cmds = [shapers[i].from_accel(slices[i].inputs(mu, v[i], v_set=refs[i])[0], v[i]) for i in range(V)]
        v_prev = v.copy() if ahead_lag == 0 else v_prev
        for _ in range(SUB):
            ts.append(len(ts) * dt / SUB)
            vs.append(v.copy())
            gs.append(x[:-1] - x[1:])
            step = RAMP * dt / SUB
            drive = drive + np.clip(np.array(cmds) - drive, -step, step)
            v = v + alpha * (drive - v)
            x = x + v * dt / SUB
        if ahead_lag:
            v_prev = v.copy()
    names = [f"r{i + 1}" for i in range(V)]
    ss = string_stability(np.array(ts), np.array(vs), np.array(gs), names)
    ss["min_gap_m"] = float(np.min(gs))
    ss["max_speed"] = float(np.max(vs))
    ss["max_gap"] = round(float(np.max(np.array(gs)[len(gs) // 5:])), 3)
    return ss


# Each candidate changes one thing of the thesis's controller (``base``), except the last two.
CANDIDATES = {
    "base": {},
    "converged": {"max_iter": None},                      # no iteration budget (not real time)
    "budget=16": {"max_iter": 16},
    "ref-cap+0.03": {"follower_ref": "cap", "ref_margin": 0.03},   # the leader's cap as followers' reference
    "v_follow=0.72": {"params": {"v_follow": 0.72}},
    "v_follow=0.75": {"params": {"v_follow": 0.75}},
    "q_follow=3": {"params": {"q_follow": 3.0}},
    "q_follow=30": {"params": {"q_follow": 30.0}},
    "r=4": {"params": {"r": 4.0}},                          # heavier (smoother) inputs
    "ahead+0.05": {"follower_ref": "ahead", "ref_margin": 0.05},
    "own+0.1": {"follower_ref": "own", "ref_margin": 0.1},
    "headway=0.05": {"params": {"headway": 0.05}},
    "headway=0.1": {"params": {"headway": 0.1}},
    "headway=0.2": {"params": {"headway": 0.2}},
    "headway=0.05+own+0.1": {"params": {"headway": 0.05}, "follower_ref": "own", "ref_margin": 0.1},
    "headway=0.1+own+0.1": {"params": {"headway": 0.1}, "follower_ref": "own", "ref_margin": 0.1},
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fleet", default=str(ROOT / "hw_config/fleets/platoon4-robot.yaml"))
    ap.add_argument("--scenario", default=str(ROOT / "hw_config/scenarios/sinusoid.yaml"))
    ap.add_argument("--only", default="")
    ap.add_argument("--duration", type=float, default=None)
    args = ap.parse_args()
    fleet, scenario = load_fleet(args.fleet), load_scenario(args.scenario)
    # the thesis's controller at robot scale, whatever the fleet file enables
    base = dataclasses.replace(_params(fleet), headway=0.0)
    names = [n for n in args.only.split(",") if n] or list(CANDIDATES)
    for name in names:
        opts = dict(CANDIDATES[name])
        params = dataclasses.replace(base, **opts.pop("params", {}))
        params = dataclasses.replace(params, mu_max=None).soft()
        r = simulate(params, scenario, duration=args.duration, start_gaps=fleet.start_gaps_m,
                     start_speeds=fleet.start_speeds_mps, **opts)
        sp = " / ".join(f"{f['speed_oscillation_ratio']:.3f}" for f in r["followers"])
        l2 = " / ".join(f"{f['l2_spacing_error_ratio']:.3f}" for f in r["followers"][1:])
        mg = " / ".join(f"{f['gap_mean_m']:.3f}" for f in r["followers"])
        print(f"{name:21s} speed ratios {sp}   L2 {l2}   min gap {r['min_gap_m']:.4f}   "
              f"mean gaps {mg}   lead std {r['leader_speed_std_mps']:.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
