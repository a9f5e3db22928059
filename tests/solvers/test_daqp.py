"""DAQP (host, dual active set) against Clarabel (tight): random QPs with equality and
one-sided rows, MPC LPs and QPs, statuses (infeasible, unbounded), the persistent session
(set up once; q, l, u and the fixed-pattern values updated) and its warm start."""

import numpy as np
import pytest
import scipy.sparse as sp

from jlmpc.solvers import DAQP, Status, init, solve, solve_qp, update, usable
from tests.solvers.problems import kkt_residuals, mpc_problem, random_qp


@pytest.mark.parametrize("seed", range(8))
def test_daqp_matches_clarabel_on_random_qps(seed):
    P, q, A, l, u = random_qp(np.random.default_rng(seed))
    ref = solve_qp(P, q, A, l, u, backend="clarabel")
    res = solve_qp(P, q, A, l, u, backend="daqp")
    assert ref.status == res.status == Status.SOLVED
    assert abs(res.obj - ref.obj) <= 1e-8 * max(1.0, abs(ref.obj))
    stat, prim, comp = kkt_residuals(P, q, A, l, u, res.x, res.y)
    assert stat < 1e-8 and prim < 1e-8 and comp < 1e-8
    np.testing.assert_allclose(res.x, ref.x, atol=1e-7)
    np.testing.assert_allclose(res.y, ref.y, atol=1e-6)


@pytest.mark.parametrize("lp", [False, True], ids=["qp", "lp"])
@pytest.mark.parametrize("seed", range(4))
def test_daqp_matches_clarabel_on_mpc_problems(seed, lp):
    P, q, A, l, u = mpc_problem(np.random.default_rng(seed), lp=lp)[:5]
    ref = solve_qp(P, q, A, l, u, backend="clarabel")
    res = solve_qp(P, q, A, l, u, backend="daqp")
    assert res.status == ref.status
    if usable(ref.status):
        assert abs(res.obj - ref.obj) <= 1e-6 * max(1.0, abs(ref.obj))
        assert np.maximum(0, np.maximum(l - A @ res.x, A @ res.x - u)).max() < 1e-6


def test_infeasible_and_unbounded_are_statuses():
    P, q, A, l, u = random_qp(np.random.default_rng(3), feasible=False)
    res = solve_qp(P, q, A, l, u, backend="daqp")
    assert res.status == Status.PRIMAL_INFEASIBLE and np.isnan(res.x).all()
    unb = solve_qp(np.zeros((2, 2)), np.array([-1.0, 0.0]), np.eye(2), np.zeros(2),
                   np.array([np.inf, 1.0]), backend="daqp")
    assert unb.status == Status.DUAL_INFEASIBLE


def test_session_is_set_up_once_and_tracks_new_data():
    rng = np.random.default_rng(4)
    P, q, A, l, u = random_qp(rng)
    state = init("daqp", P, A)
    for k in range(4):
        ineq = l != u                               # (the equality rows stay equalities)
        qk, lk, uk = q + 0.2 * k, l - 0.01 * k * ineq, u + 0.01 * k * ineq
        res = solve(state, qk, lk, uk)
        ref = solve_qp(P, qk, A, lk, uk, backend="clarabel")
        np.testing.assert_allclose(res.x, ref.x, atol=1e-7)
    assert state.session.setups == 1
    pattern = sp.csc_matrix(np.ones_like(A))        # dense pattern, values sent each step
    fixed = init(DAQP(), P, pattern)
    for k in range(3):
        Ak = A * (1.0 + 0.1 * k)
        fixed = update(fixed, A_data=Ak.T.ravel())  # CSC order of a dense pattern
        res = solve(fixed, q, l, u)
        ref = solve_qp(P, q, Ak, l, u, backend="clarabel")
        np.testing.assert_allclose(res.x, ref.x, atol=1e-7)
    assert fixed.session.setups == 1


def test_new_matrices_are_solved_in_one_call_and_a_repeat_sets_up_the_model():
    """The SQP pattern (new P and A every call) never sets up a model: each is one
    `daqp.solve` call with the answer of a fresh model; the same P and A a second time set up
    the persistent model, warm-started from the first answer's working set."""
    rng = np.random.default_rng(7)
    session = DAQP().session()
    for _ in range(4):
        P, q, A, l, u = random_qp(rng)
        res = session.solve(P, q, A, l, u)
        ref = solve_qp(P, q, A, l, u, backend="clarabel")
        assert res.status == ref.status == Status.SOLVED
        np.testing.assert_allclose(res.x, ref.x, atol=1e-7)
        np.testing.assert_allclose(res.y, ref.y, atol=1e-6)
        assert abs(res.obj - ref.obj) <= 1e-8 * max(1.0, abs(ref.obj))
    assert (session.one_shots, session.setups) == (4, 0)
    again = session.solve(P, q, A, l, u)           # the same objects: the model, warm
    assert (session.one_shots, session.setups) == (4, 1)
    np.testing.assert_allclose(again.x, res.x, atol=1e-9)
    assert again.iterations <= 1                     # started from the optimal working set
    moved = session.solve(P, q + 0.1, A, l, u)     # an update of the model, no new set-up
    ref = solve_qp(P, q + 0.1, A, l, u, backend="clarabel")
    np.testing.assert_allclose(moved.x, ref.x, atol=1e-7)
    assert (session.one_shots, session.setups) == (4, 1)


def test_warm_start_from_the_working_set_saves_iterations():
    P, q, A, l, u = mpc_problem(np.random.default_rng(1), N=20)[:5]
    state = init("daqp", P, A)
    cold = solve(state, q, l, u)
    warm = solve(state, q * (1 + 1e-6), l, u)
    assert usable(cold.status) and usable(warm.status)
    assert warm.iterations < cold.iterations


def test_failed_setup_is_a_status_and_the_session_recovers():
    """DAQP refuses to set up an overdetermined set of equality rows (exit -6): a status, not
    an exception at solve; the same session then solves a valid problem."""
    A = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    b = np.array([1.0, 1.0, 3.0])                      # x = (1, 1) and x1 + x2 = 3: none
    state = init(DAQP(), np.eye(2), A)
    r = solve(state, np.zeros(2), b, b)
    assert not usable(r.status) and int(r.status) == Status.NUMERICAL_ERROR
    assert np.isnan(np.asarray(r.x)).all()
    ok = solve(state, np.zeros(2), np.array([1.0, 1.0, -10.0]), np.array([1.0, 1.0, 10.0]))
    assert int(ok.status) == Status.SOLVED
    np.testing.assert_allclose(ok.x, [1.0, 1.0], atol=1e-8)
