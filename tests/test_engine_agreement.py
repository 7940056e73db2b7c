"""The packed engine runs the plaintext solver's loop: same iterations, same inputs."""

from __future__ import annotations

import numpy as np
import pytest

from pmpc.control.closed_loop import plaintext_step, run_closed_loop
from pmpc.control.dual import FISTA, PGS
from pmpc.control.qp import PlatoonParams, build_qp
from pmpc.packing import default_int_bits
from pmpc_app.engine import Engine
from pmpc.crypto.tracked import TrackingError
from pmpc.wire.packed import SlotOverflowError
from tests.test_packed_crypto import fixed_key, fixed_keys


def _compare(qp, engine, solver, steps, scale=1.0):
    ref = run_closed_loop(qp, plaintext_step(solver), steps=steps, length_scale=scale)
    enc = run_closed_loop(qp, engine.step_fn(solver), steps=steps, length_scale=scale)
    return ref, enc


@pytest.mark.parametrize("V, solver, mode", [(2, FISTA, "full"), (3, PGS, "full"), (3, FISTA, "auto")])
def test_engine_matches_plaintext_closed_loop(V, solver, mode):
    qp = build_qp(PlatoonParams(V))
    eng = Engine(qp, fixed_keys(1024, V), mode=mode, coord_workers=2 if V == 3 else 1, pool_size=4,
                 robot_workers=2 if mode == "auto" else 1)
    try:
        assert eng.layout.mode == ("half" if mode == "auto" else mode)
        if mode == "auto":  # 1024-bit key: 5 slots below p, so each group spans 2 blocks
            assert all(len(eng.layout.blocks_of(i)) == 2 for i in range(V))
        ref, enc = _compare(qp, eng, solver, steps=40)
        assert ref.iterations.sum() > 40  # the transient really iterates
        np.testing.assert_array_equal(enc.iterations, ref.iterations)
        assert np.max(np.abs(enc.accels - ref.accels)) <= 1e-9
        s = eng.stats.summary()
        assert s["iterations"] == ref.iterations.sum() and s["steps"] == 40
        assert s["coord_s_per_iter"] > 0 and s["decrypt_s_per_iter"] > 0 and s["offline_s"] > 0
        if mode == "half":  # every result tracked, the first of each step from sealed randomness
            trackers = [t for r in eng.robots for t in r.trackers.values()]
            assert len(trackers) == 2 * V and all(t.full == 0 and t.first_tracked == 40 for t in trackers)
            assert len(eng.stats.robot_cpu_s) == ref.iterations.sum()
            assert sum(first for first, _ in eng.stats.robot_cpu_s) == 40
    finally:
        eng.close()


def test_engine_robot_scale_and_2048_bit_half_decryption():
    params = PlatoonParams(2).scaled(1 / 20)
    qp = build_qp(params)
    eng = Engine(qp, fixed_keys(2048, 2), coord_workers=1, pool_size=4, background=True)
    try:
        # 2048 bits: every robot's group is one block decrypted modulo p^2 alone
        assert eng.layout.mode == "half" and len(eng.layout.blocks) == 2
        assert eng.layout.int_bits == default_int_bits(qp) == 6
        ref, enc = _compare(qp, eng, FISTA, steps=8, scale=1 / 20)
        np.testing.assert_array_equal(enc.iterations, ref.iterations)
        assert np.max(np.abs(enc.accels - ref.accels)) <= 1e-9
        assert [(t.full, t.first_tracked) for r in eng.robots for t in r.trackers.values()] == [(0, 8)] * 2
    finally:
        eng.close()


def test_engine_with_one_shared_key_and_without_pair_keys():
    """One key for the fleet (the thesis's set-up) and ``seal=False``: same results, the
    follower's first result of each step half-decrypted (the leader's block has only its own share)."""
    qp = build_qp(PlatoonParams(2).scaled(1 / 20))
    eng = Engine(qp, [fixed_key(2048)], coord_workers=1, pool_size=4, seal=False)
    try:
        ref, enc = _compare(qp, eng, FISTA, steps=6, scale=1 / 20)
        np.testing.assert_array_equal(enc.iterations, ref.iterations)
        assert np.max(np.abs(enc.accels - ref.accels)) <= 1e-9
        assert [t.full for r in eng.robots for t in r.trackers.values()] == [0, 6]
    finally:
        eng.close()


def test_tampered_result_raises_instead_of_steering():
    qp = build_qp(PlatoonParams(2))
    eng = Engine(qp, fixed_keys(1024, 2), coord_workers=1, pool_size=2)
    real_apply = eng.coordinator.apply
    eng.coordinator.apply = lambda y: [c ^ (1 << 700) for c in real_apply(y)]
    states = qp.local_states(np.array([13.0]), qp.params.setpoints)
    try:
        # tracked (half-mode) robots see the wrong randomness, others the guard bits: refused either way
        with pytest.raises((SlotOverflowError, TrackingError)):
            eng.solve_step(states, np.zeros(qp.n_mu), FISTA)
    finally:
        eng.close()


def test_solve_step_returns_solver_solution():
    qp = build_qp(PlatoonParams(2))
    eng = Engine(qp, fixed_keys(1024, 2), coord_workers=1, pool_size=2)
    try:
        states = qp.local_states(np.array([13.0]), qp.params.setpoints)
        mu0 = np.zeros(qp.n_mu)
        sol = eng.solve_step(states, mu0, PGS)
        ref = PGS.solve_qp(qp, qp.c_mu(states), mu0)
        assert (sol.iterations, sol.converged) == (ref.iterations, ref.converged)
        np.testing.assert_allclose(sol.mu, ref.mu, atol=1e-9)
        assert len(eng.stats.contrib_s) == 1 and len(eng.stats.coord_s) == sol.iterations
    finally:
        eng.close()
