#!/usr/bin/env python3
"""Two more string-stability candidates on the plaintext model of
scripts/string_sweep.py (its plant, the thesis's robot-scale controller):

- a smoothness term ``rd * sum_k (u(k) - u(k-1))^2`` on each follower's own
  inputs, ``u(-1)`` the input it applied last period (its own QP block; the
  dual's matrices are rebuilt, so this is a model, not a deployable option);
- the followers' terminal weight ``Qf`` scaled (the thesis: the DARE's).

``rd = 0`` and scale 1 are the thesis's controller (string_sweep.py's ``base``).

    python3 scripts/string_sweep_extra.py
"""
import dataclasses
import importlib.util
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import numpy as np


def _sibling(name: str):
    """The sibling script ``name``.py as a module (scripts/ is not a package)."""
    spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name(f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


sweep = _sibling("string_sweep")
ROOT, RAMP, SUB, TAU_S, simulate = sweep.ROOT, sweep.RAMP, sweep.SUB, sweep.TAU_S, sweep.simulate
from hw_config import load_fleet, load_scenario
from onboard.command import CommandShaper
from onboard.runtime import leader_speed_cap
from onboard.service import preview_cap
from pmpc.control.dual import FISTA_CARRY
from pmpc.control.qp import build_qp
from pmpc_app.demo.string_stability import string_stability
from pmpc.provision import _params

def run(rd, params, sc, gaps0, v0):
    qp = build_qp(params); V, N, dt = params.vehicles, params.horizon, params.dt
    D = np.eye(N) - np.eye(N, k=-1)
    Hb = [qp.H_blocks[i] + (rd * D.T @ D if i > 0 else 0) for i in range(V)]
    Hinv = [np.linalg.inv(h) for h in Hb]
    E = qp.E
    EH = np.hstack([E[:, i*N:(i+1)*N] @ Hinv[i] for i in range(V)])
    H_mu = -EH @ E.T; H_mu = 0.5*(H_mu+H_mu.T); eta = 1/np.linalg.norm(H_mu, 2)
    sp = sc.leader.setpoint; cap = leader_speed_cap(sp, params.v_lead, params.v_platoon)
    gaps = np.array(gaps0, float); v = np.array(v0, float); x = np.concatenate([[0.0], -np.cumsum(gaps)])
    sh = [CommandShaper(dt, 1.0, RAMP) for _ in range(V)]; [s.reset(vi) for s, vi in zip(sh, v)]
    drive = v.copy(); mu = np.zeros(qp.n_mu); mom = FISTA_CARRY.new_momentum(); u_prev = np.zeros(V)
    alpha = 1 - math.exp(-dt/SUB/TAU_S); ts, vs, gs = [], [], []
    setp = params.setpoints.copy()
    for k in range(int(sc.duration_s/dt)):
        t = k*dt; setp[0] = sp(t); vc = preview_cap(cap, t, dt, N)
        f = [qp.F_blocks[i][:, 1]*(v[i]-setp[i]) for i in range(V)]
        for i in range(1, V): f[i] = f[i] - rd*u_prev[i]*np.eye(N)[0]
        ex = qp.rhs_absolute(x, v).copy(); ex[:N] += vc - params.v_platoon
        c = -E @ np.concatenate([Hinv[i] @ f[i] for i in range(V)]) - ex
        sol = FISTA_CARRY.solve(H_mu, c, eta, params.delta, qp.groups, mu, 8, momentum=mom, mu_max=params.mu_max)
        mu = sol.mu
        a = [-(Hinv[i] @ (E[:, i*N:(i+1)*N].T @ mu + f[i]))[0] for i in range(V)]
        u_prev = np.array(a)
        cmds = [sh[i].from_accel(a[i], v[i]) for i in range(V)]
        for _ in range(SUB):
            ts.append(len(ts)*dt/SUB); vs.append(v.copy()); gs.append(x[:-1]-x[1:])
            st = RAMP*dt/SUB; drive = drive + np.clip(np.array(cmds)-drive, -st, st); v = v + alpha*(drive-v); x = x + v*dt/SUB
    r = string_stability(np.array(ts), np.array(vs), np.array(gs), [f"r{i+1}" for i in range(V)])
    return r, float(np.min(gs))

fleet = load_fleet(ROOT/"hw_config/fleets/platoon4-robot.yaml"); sc = load_scenario(ROOT/"hw_config/scenarios/sinusoid.yaml")
base = dataclasses.replace(_params(fleet), headway=0.0)
import pmpc.control.qp as qpm
orig = qpm.dare_velocity_weight
for scale in (0.0, 0.3, 1.0, 3.0, 10.0):
    qpm.dare_velocity_weight = lambda q, r, dt, s=scale: orig(q, r, dt) * (s if q == base.q_follow else 1.0)
    r = simulate(base, sc, start_gaps=fleet.start_gaps_m, start_speeds=fleet.start_speeds_mps)
    print(f"follower Qf x{scale:<5}", " / ".join(f"{x['speed_oscillation_ratio']:.3f}" for x in r["followers"]),
          "L2", round(r["worst_l2_spacing_error_ratio"], 3), "min gap %.4f" % r["min_gap_m"])
qpm.dare_velocity_weight = orig
for rd in (0.0, 1.0, 5.0, 20.0):
    r, mg = run(rd, base, sc, fleet.start_gaps_m, fleet.start_speeds_mps)
    print(f"smoothness rd={rd:<5}", " / ".join(f"{x['speed_oscillation_ratio']:.3f}" for x in r["followers"]), "L2", round(r["worst_l2_spacing_error_ratio"], 3), "min gap %.4f" % mg)
