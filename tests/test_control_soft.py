"""Soft constraints (exact L1 penalty) = the dual box 0 <= mu <= mu_max."""

from __future__ import annotations

import numpy as np
import quadprog

from pmpc.control.closed_loop import plaintext_step, run_closed_loop
from pmpc.control.dual import FISTA, PGS
from pmpc.control.qp import PlatoonParams, build_qp

ROBOT = 1 / 20


def test_reference_run_is_unchanged_by_the_cap():
    hard = build_qp(PlatoonParams(4).scaled(ROBOT))
    soft = build_qp(PlatoonParams(4).soft().scaled(ROBOT))
    assert soft.params.mu_max == 32 * 4 * 10 * ROBOT
    a = run_closed_loop(hard, plaintext_step(FISTA), 300, ROBOT)
    b = run_closed_loop(soft, plaintext_step(FISTA), 300, ROBOT)
    assert np.array_equal(a.iterations, b.iterations)
    assert np.max(np.abs(a.accels - b.accels)) == 0.0


def _violated(qp):
    """Gaps 1 cm below d_safe (robot scale), everyone at the platoon speed."""
    V = qp.vehicles
    return qp.local_states(np.full(V - 1, qp.params.d_safe - 0.01), np.full(V, 0.7))


def test_a_measured_violation_makes_the_hard_dual_explode_and_the_soft_one_capped():
    hard = build_qp(PlatoonParams(4).scaled(ROBOT))
    soft = build_qp(PlatoonParams(4).soft().scaled(ROBOT))
    states = _violated(hard)
    h = FISTA.solve_qp(hard, hard.c_mu(states), np.zeros(hard.n_mu))
    s = FISTA.solve_qp(soft, soft.c_mu(states), np.zeros(soft.n_mu))
    assert h.mu.max() > 10 * soft.params.mu_max and h.iterations > 300
    assert s.mu.max() <= soft.params.mu_max and s.iterations < h.iterations / 2


def test_soft_solution_equals_the_l1_penalty_qp_by_quadprog():
    qp = build_qp(PlatoonParams(4).soft().scaled(ROBOT))
    states = _violated(qp)
    speeds = np.full(4, 0.7)
    c = qp.c_mu(states)
    sol = PGS.solve(qp.H_mu, c, qp.eta, 1e-9, qp.groups, np.zeros(qp.n_mu), mu_max=qp.params.mu_max)
    assert sol.converged
    u = qp.inputs(sol.mu, speeds).ravel()
    # primal: min 1/2 u'Hu + f'u + rho 1's  s.t.  E u - s <= e,  s >= 0  (eps on s for quadprog)
    f = qp.linear_term(speeds)
    e = -qp.E @ qp._hinv_apply(f) - c
    n, m = qp.H.shape[0], qp.n_mu
    G = np.zeros((n + m, n + m))
    G[:n, :n] = qp.H
    G[n:, n:] = 1e-10 * np.eye(m)
    a = -np.concatenate([f, np.full(m, qp.params.mu_max)])
    C = np.vstack([np.hstack([-qp.E, np.eye(m)]), np.hstack([np.zeros((m, n)), np.eye(m)])])
    b = np.concatenate([-e, np.zeros(m)])
    ref = quadprog.solve_qp(G, a, C.T, b)[0][:n]
    assert np.max(np.abs(u - ref)) < 1e-5
