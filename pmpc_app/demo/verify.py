"""Check a demo run's encrypted loop against plaintext, fed the same measured states.

The robots record, every period, the fused gap and speed they contributed
and the acceleration they applied. Replaying those states through the
plaintext solver (same fleet QP, solver, iteration budget, warm start and
momentum) must give the same accelerations: the encrypted loop adds no error
of its own; only sensing does. Steps that did not complete for every robot
break the replay's warm start, so the comparison stops at the first one.
"""

from __future__ import annotations

import numpy as np

__all__ = ["replay_plaintext"]


def _v_set(i: int, rec: dict, t: float, setpoint) -> float | None:
    """The set-point robot ``i`` used: as it recorded it (the leader's mission, its end
    included; a follower's own speed plus ``follow_margin_mps``), else the leader's
    mission given here, else the provisioned one."""
    if "v_set" in rec and rec["v_set"] is not None:
        return rec["v_set"]
    if i == 0:
        return setpoint(t) if setpoint is not None else None
    return None


def replay_plaintext(run, fleet_path, solver_name: str, max_iter: int | None, setpoint=None,
                     speed_cap=None) -> dict:
    """Max |a_encrypted - a_plaintext| over the run's complete steps."""
    from onboard.service import preview_cap
    from pmpc.control.dual import SOLVERS
    from pmpc.control.qp import build_qp
    from pmpc.provision import _load_fleet, _params

    qp = build_qp(_params(_load_fleet(fleet_path)))
    solver = SOLVERS[solver_name]
    robots = run.trace.robots
    rows = [run.onboard[name] for name in robots]
    steps = min(len(r) for r in rows)
    slices = [qp.robot_slice(i) for i in range(len(robots))]
    momentum = solver.new_momentum()
    mu = np.zeros(qp.n_mu)
    worst, compared = 0.0, 0
    for k in range(steps):
        recs = [r[k] for r in rows]
        if any(rec["link"] not in ("ok",) or rec["accel"] is None for rec in recs):
            break
        t = recs[0]["t"]
        shares = []
        for i, (sl, rec) in enumerate(zip(slices, recs)):
            s = np.array([rec["v"], 1.0]) if i == 0 else np.array([rec["gap"], rec["v"], 1.0])
            v_set = _v_set(i, rec, t, setpoint)
            v_cap = None
            if i == 0 and rec.get("cap_preview") is not None:
                v_cap = np.asarray(rec["cap_preview"])   # as the leader recorded it (mission end included)
            elif i == 0 and speed_cap is not None:
                v_cap = preview_cap(speed_cap, t, qp.params.dt, qp.params.horizon)
            shares.append(sl.contribution(s, v_set=v_set, v_cap=v_cap))
        sol = solver.solve_qp(qp, np.sum(shares, axis=0), mu, max_iter, momentum=momentum)
        mu = sol.mu
        for i, (sl, rec) in enumerate(zip(slices, recs)):
            v_set = _v_set(i, rec, t, setpoint)
            a = sl.inputs(mu, rec["v"], v_set=v_set)[0]
            worst = max(worst, abs(a - rec["accel"]))
        compared += 1
    return {"steps_compared": compared, "steps": steps, "max_accel_diff": worst}
