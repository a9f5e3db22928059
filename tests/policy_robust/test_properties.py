"""Chapter 7 properties on the Section 7.5 example (slow: builds CS^1 from the tube MPC of
iteration 0 and CS^2 from one LMPC iteration): Algorithm 1 batched vs Clarabel one by one,
Proposition 6 under random policies of SP^j, (7.22), recursive feasibility (Theorem 17)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.policy_robust.iteration import closed_loop, first_iterations
from jlmpc.policy_robust.lmpc import (
    algorithm1_one_by_one,
    algorithm1_problems,
    safe_set_forms,
    select,
    solve_algorithm1,
)
from jlmpc.policy_robust.problem import section_7_5
from jlmpc.policy_robust.qfunction import safe_policy
from jlmpc.policy_robust.vertex_set import padded
from jlmpc.solvers import INF, Status, solve_qp

jax.config.update("jax_enable_x64", True)
pytestmark = pytest.mark.slow
X0 = np.array([5.656, 0.0])


@pytest.fixture(scope="module")
def sets():
    p = section_7_5()
    first = first_iterations(p, X0)
    return p, first.cs1, first.cs2


def _random_states(cs, k, seed):
    rng = np.random.default_rng(seed)
    lam = rng.dirichlet(np.full(cs.size, 0.2), size=k)
    return lam @ np.asarray(cs.X)


@pytest.mark.parametrize("backend", ["jax-ipm", "daqp"])
def test_algorithm1_batched_equals_clarabel(sets, backend):
    p, cs1, _ = sets
    alg = algorithm1_problems(p, safe_set_forms(cs1))
    xs = _random_states(cs1, 6, 0)
    sol, shape = solve_algorithm1(alg, xs, fallback=False, backend=backend)
    obj = sol.obj.reshape(shape)
    st = sol.status.reshape(shape)
    for b, x in enumerate(xs):
        ref = algorithm1_one_by_one(alg, x)
        for i, (o, s, _) in enumerate(ref):
            if s == Status.SOLVED:
                assert st[b, i] == Status.SOLVED
                np.testing.assert_allclose(obj[b, i], o, rtol=1e-6, atol=1e-6)
            else:
                assert st[b, i] != Status.SOLVED
    steps = select(alg, sol, shape)
    assert all(s is not None for s in steps)


def _random_lambda(cs, x, rng):
    """A random element of Lambda(x) (random LP objective): a random policy of SP^j (7.20)."""
    X = np.asarray(cs.X)
    K = X.shape[0]
    A = np.vstack([X.T, np.ones((1, K)), np.eye(K)])
    lo = np.concatenate([x, [1.0], np.zeros(K)])
    hi = np.concatenate([x, [1.0], np.full(K, INF)])
    r = solve_qp(np.zeros((K, K)), rng.normal(size=K), A, lo, hi, backend="clarabel")
    assert r.status == Status.SOLVED
    return np.clip(np.asarray(r.x), 0, None)


def test_proposition_6_robust_invariance(sets):
    p, _, cs = sets
    forms = safe_set_forms(cs)
    rng = np.random.default_rng(1)
    # every column (vertex) of X^j: A v + B u + w in CS^j for every vertex w of W
    succ = (np.asarray(cs.X) @ p.A.T + np.asarray(cs.U) @ p.B.T)[:, None] + p.W_vertices[None]
    assert np.all(forms.cs.contains(succ.reshape(-1, 2), 1e-7))
    assert np.all(np.abs(np.asarray(cs.U)) <= 1 + 1e-9)
    # random states with random policies of SP^j
    for x in _random_states(cs, 15, 2):
        lam = _random_lambda(cs, x, rng)
        u = lam @ np.asarray(cs.U)
        assert np.all(np.abs(u) <= 1 + 1e-7)
        nxt = (p.A @ x + p.B @ u)[None] + p.W_vertices
        assert np.all(forms.cs.contains(nxt, 1e-7))


def test_safe_policy_decrease_7_22(sets):
    p, _, cs = sets
    xs = _random_states(cs, 200, 3)
    pc = padded(cs)
    u, Q, st = safe_policy(pc, jnp.asarray(xs))
    assert np.all(np.asarray(st) == 0)
    nxt = xs @ p.A.T + np.asarray(u) @ p.B.T
    _, Qn, st2 = safe_policy(pc, jnp.asarray(nxt))
    assert np.all(np.asarray(st2) == 0)
    h = np.asarray(p.stage_cost(jnp.asarray(xs), u))
    assert np.all(np.asarray(Q) >= h + np.asarray(Qn) - 1e-6 * (1 + np.abs(np.asarray(Q))))


def test_recursive_feasibility_under_sampled_disturbances(sets):
    p, _, cs = sets
    forms = safe_set_forms(cs)
    alg = algorithm1_problems(p, forms)
    rng = np.random.default_rng(5)
    for x0 in [X0, _random_states(cs, 1, 6)[0]]:
        ws = rng.uniform(-0.1, 0.1, size=(25, 2))
        loop = closed_loop(p, alg, forms, x0, ws, steps=25, keep_trees=False)
        assert np.all(np.abs(loop.x) <= 10 + 1e-9)
        assert np.all(np.abs(loop.u) <= 1 + 1e-9)
        assert loop.arrival >= 0
