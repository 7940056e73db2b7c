"""Dual solvers against the thesis's figures and an independent QP solver."""

from __future__ import annotations

import numpy as np
import pytest
import quadprog
from hypothesis import given, settings
from hypothesis import strategies as st

from pmpc.control.closed_loop import plaintext_step, run_closed_loop
from pmpc.control.dual import FISTA, FISTA_CARRY, PGS, SOLVERS
from pmpc.control.qp import PlatoonParams, build_qp
from pmpc.dualstep import robot_update

QP = {V: build_qp(PlatoonParams(V)) for V in (2, 4, 10)}


def loop(V, solver, K=None, scale=1.0):
    qp = QP[V] if scale == 1.0 else build_qp(PlatoonParams(V).scaled(scale))
    trace = run_closed_loop(qp, plaintext_step(solver), 300, scale, K)
    return trace, trace.summary(qp, solver.name)


# --- the thesis's published figures (chapter 5) ------------------------------
def test_pgs_two_vehicles_at_most_25_iterations():
    _, s = loop(2, PGS)
    assert s["iterations_max"] == 25


def test_pgs_four_vehicles_reproduces_the_thesis():
    _, s = loop(4, PGS)
    assert s["iterations_total"] == 2230
    assert s["iterations_max"] == 105
    assert round(s["min_gap_m"], 3) == 9.999
    assert s["min_gap_pair"] == [3, 4]
    assert s["max_gap_violation_m"] < 0.01  # within delta


def test_pgs_ten_vehicles():
    _, s = loop(10, PGS)
    assert (s["iterations_total"], s["iterations_max"]) == (9096, 264)


@pytest.mark.parametrize("solver", [FISTA, FISTA_CARRY], ids=lambda s: s.name)
def test_fista_beats_the_thesis(solver):
    _, s4 = loop(4, solver)
    assert s4["iterations_total"] <= 1000 and s4["iterations_max"] <= 30
    assert s4["min_gap_m"] >= 10.0 - 0.01
    _, s10 = loop(10, solver)
    assert s10["iterations_max"] <= 50
    assert s10["min_gap_m"] >= 10.0 - 0.01


@pytest.mark.parametrize("solver", [FISTA, FISTA_CARRY], ids=lambda s: s.name)
def test_iteration_budget_four_keeps_the_gap(solver):
    trace, s = loop(4, solver, K=4)
    assert s["iterations_max"] <= 4
    assert s["steps_cut"] > 0  # the budget really bites
    assert s["min_gap_m"] >= 10.0 - 0.01
    assert np.allclose(trace.speeds[-1], 14.0, atol=0.02)  # reaches the platoon speed


@pytest.mark.parametrize("solver", [PGS, FISTA], ids=lambda s: s.name)
def test_robot_scale_same_iterations_gaps_over_20(solver):
    t_full, s_full = loop(4, solver)
    t_rob, s_rob = loop(4, solver, scale=1 / 20)
    assert np.array_equal(t_full.iterations, t_rob.iterations)
    assert np.allclose(t_rob.gaps, t_full.gaps / 20, atol=1e-9)


# --- against an independent QP solver -----------------------------------------
def _random_feasible(qp, rng):
    V = qp.vehicles
    gaps = rng.uniform(10.2, 14.0, V - 1)
    pos = -np.concatenate([[0.0], np.cumsum(gaps)])
    speeds = qp.params.setpoints + rng.uniform(-0.5, 1.5, V)  # closing in: constraints bite
    return qp.local_states(pos[:-1] - pos[1:], speeds), speeds


@pytest.mark.parametrize("name", sorted(SOLVERS))
@pytest.mark.parametrize("V", [2, 4])
def test_final_inputs_match_quadprog(name, V):
    qp = QP[V]
    rng = np.random.default_rng(100 + V)
    active = 0
    for _ in range(5):
        states, speeds = _random_feasible(qp, rng)
        c = qp.c_mu(states)
        sol = SOLVERS[name].solve(qp.H_mu, c, qp.eta, 1e-10, qp.groups, np.zeros(qp.n_mu))
        assert sol.converged
        u = qp.inputs(sol.mu, speeds).ravel()
        f = qp.linear_term(speeds)
        e = -qp.E @ qp._hinv_apply(f) - c
        ref = quadprog.solve_qp(qp.H, -f, -qp.E.T, -e)[0]
        assert np.max(np.abs(u - ref)) < 1e-6
        active += int(np.any(sol.mu > 1e-6))
    assert active >= 3  # the problems really have active constraints


# --- properties -------------------------------------------------------------
vectors = st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=30)


@given(vectors)
def test_projection_keeps_mu_nonnegative(values):
    x = np.array(values)
    up = robot_update(x, np.zeros_like(x), np.zeros_like(x), 1e-3)
    assert np.all(up.mu_plus >= 0)
    assert np.array_equal(up.mu_plus, np.maximum(x, 0))


def _kkt_residual(qp, mu, c):
    """Norm of the projected-gradient step: zero exactly at the dual optimum."""
    return float(np.max(np.abs(np.maximum(0, mu + qp.eta * (qp.H_mu @ mu + c)) - mu)))


@settings(max_examples=30)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["pgs", "fista"]))
def test_kkt_residual_falls_with_iterations(seed, name):
    qp = QP[4]
    states, _ = _random_feasible(qp, np.random.default_rng(seed))
    c = qp.c_mu(states)
    solver = SOLVERS[name]
    few = solver.solve(qp.H_mu, c, qp.eta, 1e-12, qp.groups, np.zeros(qp.n_mu), max_iter=5).mu
    many = solver.solve(qp.H_mu, c, qp.eta, 1e-12, qp.groups, np.zeros(qp.n_mu), max_iter=400).mu
    assert _kkt_residual(qp, many, c) <= _kkt_residual(qp, few, c) + 1e-12
    assert np.all(many >= 0)


@settings(max_examples=30)
@given(st.integers(0, 2**32 - 1))
def test_pgs_dual_objective_never_decreases(seed):
    """With step 1/L the projected gradient ascent is monotone on the concave dual."""
    qp = QP[4]
    states, _ = _random_feasible(qp, np.random.default_rng(seed))
    c = qp.c_mu(states)
    g = lambda m: 0.5 * m @ qp.H_mu @ m + c @ m  # noqa: E731  (dual up to a constant)
    mu = np.zeros(qp.n_mu)
    last = g(mu)
    for _ in range(50):
        mu = PGS.solve(qp.H_mu, c, qp.eta, 1e-12, qp.groups, mu, max_iter=1).mu
        assert g(mu) >= last - 1e-9 * max(1.0, abs(last))
        last = g(mu)


def test_budget_counts_cut_steps():
    qp = QP[4]
    states, _ = _random_feasible(qp, np.random.default_rng(3))
    c = qp.c_mu(states)
    sol = PGS.solve(qp.H_mu, c, qp.eta, 1e-12, qp.groups, np.zeros(qp.n_mu), max_iter=3)
    assert sol.iterations == 3 and sol.cut and not sol.converged
