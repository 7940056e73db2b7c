"""The platoon QP against the thesis (chapter 4) and an independent solver."""

from __future__ import annotations

import numpy as np
import pytest
import quadprog
from scipy.linalg import solve_discrete_are

from pmpc.control.qp import PlatoonParams, build_qp, dare_velocity_weight, thesis_start


def _random_state(qp, rng):
    V = qp.vehicles
    gaps = rng.uniform(qp.params.d_safe * 0.8, qp.params.d_safe * 2.0, V - 1)
    pos = -np.concatenate([[0.0], np.cumsum(gaps)]) + rng.uniform(-100, 100)
    speeds = qp.params.setpoints + rng.uniform(-2.0, 2.0, V) * qp.params.v_lead / 13.0
    return pos, speeds


def primal_solution(qp, speeds, e):
    """Reference: the primal QP ``min 1/2 u'Hu + f'u s.t. E u <= e`` by quadprog."""
    f = qp.linear_term(speeds)
    # quadprog solves min 1/2 x'Gx - a'x s.t. C'x >= b
    sol = quadprog.solve_qp(qp.H, -f, -qp.E.T, -e)[0]
    return sol


def test_terminal_weights_match_thesis_and_scipy():
    qp = build_qp(PlatoonParams(4))
    assert round(qp.Qf_lead[1, 1], 2) == 46.95
    assert round(qp.Qf_follow[1, 1], 2) == 39.12
    assert qp.Qf_lead[0, 0] == 0.0 and qp.Qf_follow[0, 0] == 0.0
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    for q in (15.0, 11.0):
        # position weight zero makes the full DARE singular; a tiny weight converges to it
        ref = solve_discrete_are(A, B, np.diag([1e-12, q]), np.array([[1.0]]))
        assert dare_velocity_weight(q, 1.0, 0.1) == pytest.approx(ref[1, 1], rel=1e-6)


@pytest.mark.parametrize("V", [2, 4, 10])
def test_dimensions(V):
    qp = build_qp(PlatoonParams(V))
    assert qp.n_mu == 10 + 9 * (V - 1)
    assert qp.H_mu.shape == (qp.n_mu, qp.n_mu)
    assert qp.E.shape == (qp.n_mu, 10 * V)
    assert [len(g) for g in qp.groups] == [10] + [9] * (V - 1)
    # groups are contiguous and ordered by owner
    assert np.array_equal(np.concatenate(qp.groups), np.arange(qp.n_mu))
    assert qp.eta == pytest.approx(1.0 / np.max(np.abs(np.linalg.eigvalsh(qp.H_mu))))
    assert np.all(np.linalg.eigvalsh(qp.H_mu) <= 1e-9)  # concave dual


@pytest.mark.parametrize("V", [2, 4, 10])
def test_gap_form_equals_absolute_form(V):
    qp = build_qp(PlatoonParams(V))
    rng = np.random.default_rng(V)
    for _ in range(20):
        pos, speeds = _random_state(qp, rng)
        states = qp.local_states(pos[:-1] - pos[1:], speeds)
        c_gap = qp.c_mu(states)
        c_abs = qp.c_mu_absolute(pos, speeds)
        assert np.max(np.abs(c_gap - c_abs)) < 1e-9
        # the same QP solution: solve the primal with each form's right-hand side
        Hinv_f = qp._hinv_apply(qp.linear_term(speeds))
        e_gap = -qp.E @ Hinv_f - c_gap
        e_abs = qp.rhs_absolute(pos, speeds)
        u_gap = primal_solution(qp, speeds, e_gap)
        u_abs = primal_solution(qp, speeds, e_abs)
        assert np.max(np.abs(u_gap - u_abs)) < 1e-9


def test_gap_form_is_translation_invariant():
    """Only gaps enter: shifting every position changes nothing."""
    qp = build_qp(PlatoonParams(4))
    pos, speeds = thesis_start(qp.params)
    a = qp.c_mu_absolute(pos, speeds)
    b = qp.c_mu_absolute(pos + 1234.5, speeds)
    assert np.max(np.abs(a - b)) < 1e-9


def test_robot_slices_reproduce_the_central_inputs():
    qp = build_qp(PlatoonParams(4))
    rng = np.random.default_rng(7)
    mu = rng.uniform(0, 2, qp.n_mu)
    speeds = qp.params.setpoints + rng.normal(0, 0.5, 4)
    central = qp.inputs(mu, speeds)
    for i in range(4):
        assert np.allclose(qp.robot_slice(i).inputs(mu, speeds[i]), central[i], atol=1e-12)
        # a robot's E columns only touch its own and the next robot's duals
        touched = set(np.flatnonzero(np.any(qp.robot_slice(i).E_cols != 0, axis=1)))
        allowed = set(qp.groups[i]) | (set(qp.groups[i + 1]) if i + 1 < 4 else set())
        assert touched <= allowed


def test_robot_scale_is_the_full_problem_divided_by_20():
    full = build_qp(PlatoonParams(4))
    robot = build_qp(PlatoonParams(4).scaled(1 / 20))
    assert np.allclose(full.H_mu, robot.H_mu) and full.eta == pytest.approx(robot.eta)
    pos, speeds = thesis_start(full.params)
    st_f = full.local_states(pos[:-1] - pos[1:], speeds)
    pos_r, speeds_r = thesis_start(robot.params, 1 / 20)
    st_r = robot.local_states(pos_r[:-1] - pos_r[1:], speeds_r)
    assert np.allclose(full.c_mu(st_f) / 20, robot.c_mu(st_r), atol=1e-12)


def test_params_reject_a_platoon_of_one():
    with pytest.raises(ValueError):
        PlatoonParams(1)


def test_setpoint_override_equals_a_qp_built_with_that_setpoint():
    """A leader whose scenario changes its speed shifts only its own share."""
    nominal = build_qp(PlatoonParams(4))
    braking = build_qp(PlatoonParams(4, v_lead=9.0))
    s, s2 = nominal.robot_slice(0), braking.robot_slice(0)
    state = np.array([12.0, 1.0])
    assert np.max(np.abs(s.contribution(state, v_set=9.0) - s2.contribution(state))) < 1e-12
    mu = np.random.default_rng(0).uniform(0, 1, nominal.n_mu)
    assert np.max(np.abs(s.inputs(mu, 12.0, v_set=9.0) - s2.inputs(mu, 12.0))) < 1e-12


def test_speed_cap_override_equals_a_qp_built_with_that_cap():
    nominal = build_qp(PlatoonParams(4))
    capped = build_qp(PlatoonParams(4, v_platoon=9.0))
    state = np.array([12.0, 1.0])
    got = nominal.robot_slice(0).contribution(state, v_cap=9.0)
    assert np.max(np.abs(got - capped.robot_slice(0).contribution(state))) < 1e-12
    assert nominal.robot_slice(1).cap_rows is None  # followers have no cap to lower


def test_headway_zero_is_the_thesis_qp_bit_for_bit():
    a, b = build_qp(PlatoonParams(4)), build_qp(PlatoonParams(4, headway=0.0))
    for name in ("E", "H_mu", "Ex"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert all(np.array_equal(x, y) for x, y in zip(a.G, b.G)) and a.eta == b.eta


@pytest.mark.parametrize("V", [2, 4])
def test_headway_gap_form_equals_absolute_form_and_keeps_the_time_gap(V):
    """With a headway h the follower's own speed enters only its own rows (its slice),
    and the solution keeps p_(i-1)(k) - p_i(k) >= d_safe + h v_i(k)."""
    h = 2.0  # s, full scale
    qp = build_qp(PlatoonParams(V, headway=h))
    rng = np.random.default_rng(10 + V)
    for _ in range(10):
        pos, speeds = _random_state(qp, rng)
        c_gap = qp.c_mu(qp.local_states(pos[:-1] - pos[1:], speeds))
        assert np.max(np.abs(c_gap - qp.c_mu_absolute(pos, speeds))) < 1e-9
    thesis = build_qp(PlatoonParams(V))
    for i in range(V):  # only follower i's own rows change (in its own slice): nobody else's share moves
        diff = qp.G[i] - thesis.G[i]
        assert np.allclose(diff[qp.owner != i], 0.0)
        assert (i == 0) == np.allclose(diff, 0.0)
    pos, speeds = thesis_start(qp.params)
    gaps = pos[:-1] - pos[1:]
    pos = pos.copy()
    pos[1:] += gaps - (qp.params.d_safe + 1.0)   # every gap 1 m over d_safe: h v binds
    u = primal_solution(qp, speeds, qp.rhs_absolute(pos, speeds)).reshape(V, -1)
    x = [qp.P @ np.array([p, v]) + qp.S @ ui for p, v, ui in zip(pos, speeds, u)]
    for i in range(1, V):
        p_ahead, p_own, v_own = x[i - 1][2::2], x[i][2::2], x[i][3::2]
        assert np.all(p_ahead - p_own >= qp.params.d_safe + h * v_own - 1e-6)


def test_per_robot_values_equal_to_the_fleet_wide_ones_give_the_same_qp_bit_for_bit():
    """Uniform per-robot tuples must not move a single bit of any matrix."""
    from dataclasses import replace

    base = PlatoonParams(vehicles=4, headway=0.1).scaled(1 / 20).soft()
    each = replace(base, q_each=tuple(base.qs), r_each=tuple(base.rs), v_set_each=tuple(base.setpoints),
                   d_safe_each=tuple(base.d_safes), headway_each=tuple(base.headways))
    a, b = build_qp(base), build_qp(each)
    for name in ("E", "Ex", "ex", "H_mu", "owner", "Qf_lead", "Qf_follow"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.eta == b.eta
    for x, y in zip(a.G + a.H_blocks + a.F_blocks, b.G + b.H_blocks + b.F_blocks):
        assert np.array_equal(x, y)


def test_per_robot_values_only_move_their_own_slice():
    """Robot 2's weight, set-point, d_safe and headway change its slice and no other robot's."""
    from dataclasses import replace

    base = PlatoonParams(vehicles=4, headway=0.1).scaled(1 / 20)

    def robot2(values, value):
        return tuple(value if i == 2 else float(v) for i, v in enumerate(values))

    tweak = replace(base, q_each=robot2(base.qs, 7.0), r_each=robot2(base.rs, 2.0),
                    v_set_each=robot2(base.setpoints, 0.75), d_safe_each=robot2(base.d_safes, 0.6),
                    headway_each=robot2(base.headways, 0.2))
    a, b = build_qp(base), build_qp(tweak)
    for i in (0, 1, 3):
        sa, sb = a.robot_slice(i), b.robot_slice(i)
        assert np.array_equal(sa.G, sb.G) and np.array_equal(sa.H_inv, sb.H_inv) and sa.v_set == sb.v_set
    assert not np.array_equal(a.robot_slice(2).G, b.robot_slice(2).G)
    assert not np.array_equal(a.robot_slice(2).H_inv, b.robot_slice(2).H_inv)
