"""Chapter 7 core: the batched standard-form LP against Clarabel, pruning, the Q pieces, the
named errors on bad input (fast: no closed loop)."""

import jax
import numpy as np
import pytest

from jlmpc.policy_robust.iteration import InvalidTrajectory, check_trees
from jlmpc.policy_robust.lmpc import safe_set_forms
from jlmpc.policy_robust.problem import (
    InvalidDisturbanceSet,
    NotRobustInvariant,
    policy_problem,
    section_7_5,
)
from jlmpc.policy_robust.qfunction import Trees, barycentric, clarabel_barycentric
from jlmpc.policy_robust.vertex_set import VertexSafeSet, goal_set, prune, q_pieces
from jlmpc.sets import box

jax.config.update("jax_enable_x64", True)


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(3)
    X = rng.uniform(-5, 5, size=(40, 2))
    J = np.sum(X ** 2, axis=1) + rng.uniform(0, 5, 40)      # many points above the envelope
    U = rng.uniform(-1, 1, size=(40, 1))
    lam = rng.dirichlet(np.full(40, 0.3), size=30)
    return VertexSafeSet(X, U, J), lam @ X


def test_batched_barycentric_equals_clarabel(data):
    cs, xs = data
    sol = barycentric(cs.X, cs.J, xs)
    assert np.all(np.asarray(sol.status) == 0)
    ref = np.array([clarabel_barycentric(cs.X, cs.J, x) for x in xs])
    np.testing.assert_allclose(np.asarray(sol.obj), ref, rtol=1e-7, atol=1e-7)
    lam = np.asarray(sol.x)
    assert lam.min() >= 0
    np.testing.assert_allclose(lam @ cs.X, xs, atol=1e-7)


def test_pruning_changes_no_value(data):
    cs, xs = data
    pr = prune(cs)
    assert pr.size < cs.size
    rng = np.random.default_rng(4)
    vertices_x = cs.X[rng.choice(cs.size, 10)]
    pts = np.vstack([xs, vertices_x])
    full = np.array([clarabel_barycentric(cs.X, cs.J, x) for x in pts])
    pruned = np.array([clarabel_barycentric(pr.X, pr.J, x) for x in pts])
    np.testing.assert_allclose(pruned, full, rtol=1e-7, atol=1e-7)


def test_q_pieces_equal_the_barycentric_lp(data):
    cs, xs = data
    q = q_pieces(cs)
    ref = np.array([clarabel_barycentric(cs.X, cs.J, x) for x in xs])
    np.testing.assert_allclose(np.asarray(q(xs)), ref, rtol=1e-7, atol=1e-6)


def test_disturbance_set_without_origin_is_a_named_error():
    p = section_7_5()
    W = p.W_vertices + np.array([0.5, 0.0])
    with pytest.raises(InvalidDisturbanceSet, match="'W'"):
        policy_problem(p.A, p.B, W, box(-10, 10, dim=2), box(-1, 1, dim=1), 3, p.K,
                       p.O_vertices)


def test_goal_not_robust_invariant_is_a_named_error():
    p = section_7_5()
    with pytest.raises(NotRobustInvariant, match="'O'"):
        policy_problem(p.A, p.B, p.W_vertices, box(-10, 10, dim=2), box(-1, 1, dim=1), 3,
                       p.K, 0.5 * p.O_vertices)


def test_prediction_outside_constraints_is_a_named_error():
    p = section_7_5()
    forms = safe_set_forms(goal_set(p.O_vertices, p.K))
    states = tuple(np.zeros((1, 4 ** k, 2)) for k in range(4))
    inputs = [np.zeros((1, 4 ** k, 1)) for k in range(3)]
    inputs[1] = inputs[1] + 1.5                                  # |u| = 1.5 > 1
    with pytest.raises(InvalidTrajectory, match="level 1"):
        check_trees(p, forms, Trees(states, tuple(inputs)))


def test_safe_policy_from_facets_equals_clarabel(data):
    """(7.21) from Q^j's precomputed facets: Q^j(x) = Clarabel's optimum of (7.17), and the
    input is one an optimal lambda attains (Clarabel's LP with |U'lambda - u| <= 1e-7 added keeps
    the optimum); a state outside CS^j is infeasible, u NaN."""
    from jlmpc.policy_robust.qfunction import safe_policy_envelope, safe_policy_facets
    from jlmpc.qfunctions import barycentric_lp
    from jlmpc.solvers import Status, solve_qp, usable

    cs, xs = data
    env = safe_policy_facets(cs)
    u, q, status = (np.asarray(v) for v in safe_policy_envelope(env, xs))
    assert np.all(status == Status.SOLVED)
    for x, ux, qx in zip(xs, u, q):
        P, c, A, l, h = (np.asarray(v) for v in barycentric_lp(cs.X, cs.J, np.ones(cs.size, bool),
                                                               x))
        ref = solve_qp(P, c, A, l, h, backend="clarabel")
        assert usable(ref.status) and abs(qx - ref.obj) <= 1e-7 * max(1.0, abs(ref.obj))
        same = solve_qp(P, c, np.vstack([A, cs.U.T]), np.concatenate([l, ux - 1e-7]),
                        np.concatenate([h, ux + 1e-7]), backend="clarabel")
        assert usable(same.status) and abs(same.obj - ref.obj) <= 1e-7 * max(1.0, abs(ref.obj))
    out = safe_policy_envelope(env, np.array([[20.0, 20.0]]))
    assert int(out[2][0]) == Status.PRIMAL_INFEASIBLE and np.isnan(np.asarray(out[0])).all()
