"""The JAX interior point (`backend="jax-ipm"`, `IPM`) against Clarabel (tight): random
MPC-shaped LPs and QPs (float64 and float32), the chapter 6 robust LMPC LP, infeasible and
unbounded problems, jit/vmap, no recompilation on new numbers; its unrolled small Cholesky
against NumPy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.ftocp import with_initial_state
from jlmpc.solvers import INF, IPMSettings, Status, solve_qp
from jlmpc.solvers._linalg import small_chol
from tests.helpers import compilations
from tests.solvers.problems import clarabel, mpc_problem

SOLVED = int(Status.SOLVED)


@pytest.mark.parametrize("n", [1, 3, 8, 9])
def test_small_cholesky_matches_numpy(n):
    rng = np.random.default_rng(n)
    G = rng.standard_normal((n, n))
    M = G @ G.T + 0.1 * np.eye(n)
    b = rng.standard_normal(n)
    L = np.asarray(small_chol.factor(jnp.asarray(M)))
    np.testing.assert_allclose(L, np.linalg.cholesky(M), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(small_chol.solve(jnp.asarray(L), jnp.asarray(b)),
                               np.linalg.solve(M, b), rtol=1e-10, atol=1e-12)
    batched = jax.vmap(small_chol.factor)(jnp.stack([jnp.asarray(M), 2 * jnp.asarray(M)]))
    np.testing.assert_allclose(batched[1], np.sqrt(2) * L, rtol=1e-12, atol=1e-12)


def rel(a, b):
    return abs(float(a) - float(b)) / max(1.0, abs(float(b)))


@pytest.mark.parametrize("lp", [True, False])
def test_random_mpc_float64(lp):
    rng = np.random.default_rng(1 + lp)
    for _ in range(6):
        P, q, A, l, u = mpc_problem(rng, lp=lp)
        ref = clarabel(P, q, A, l, u)
        assert ref.status == SOLVED
        res = solve_qp(P, q, A, l, u, backend="jax-ipm")
        assert int(res.status) == SOLVED
        assert rel(res.obj, ref.obj) < 1e-7
        x, y = np.asarray(res.x), np.asarray(res.y)
        # KKT in OSQP's sign convention: P x + q + A'y = 0, y > 0 on active upper bounds
        assert np.abs(P @ x + q + A.T @ y).max() < 1e-6
        Ax = A @ x
        assert (Ax <= u + 1e-6).all() and (Ax >= l - 1e-6).all()
        ineq = l < u  # complementarity: y > 0 only at the upper bound, y < 0 at the lower
        assert (np.where(ineq & (u < INF), np.maximum(y, 0) * (u - Ax), 0) <= 1e-6).all()
        assert (np.where(ineq & (l > -INF), np.maximum(-y, 0) * (Ax - l), 0) <= 1e-6).all()
        assert (y[ineq & (u >= INF)] <= 1e-8).all() and (y[ineq & (l <= -INF)] >= -1e-8).all()
        if not lp:  # unique primal solution
            assert np.abs(x - ref.x).max() < 1e-5


@pytest.mark.parametrize("lp", [True, False])
def test_random_mpc_float32(lp):
    """float32: a SOLVED/SOLVED_INACCURATE answer is within 1e-3 of Clarabel; most (not all:
    see docs/JAX_IPM.md) of these problems are solved."""
    rng = np.random.default_rng(5 + lp)
    solved = 0
    for _ in range(4):
        P, q, A, l, u = mpc_problem(rng, lp=lp)
        ref = clarabel(P, q, A, l, u)
        res = solve_qp(*(np.asarray(a, np.float32) for a in (P, q, A, l, u)),
                       backend="jax-ipm")
        assert res.x.dtype == jnp.float32
        if int(res.status) in (SOLVED, int(Status.SOLVED_INACCURATE)):
            solved += 1
            assert rel(res.obj, ref.obj) < 1e-3
        else:
            assert int(res.status) != int(Status.PRIMAL_INFEASIBLE)
    assert solved >= 3


@pytest.fixture(scope="module")
def robust_lp():
    from jlmpc.examples import robust_double_integrator
    from jlmpc.terminals import polyhedral_terminal

    prob = robust_double_integrator(mrpi_epsilon=1e-2)
    return prob.ctrl.lp(polyhedral_terminal(prob.O))


@pytest.mark.slow  # ~15-20 s on 2 cores (CI budget): by default this LP is solved against
# Clarabel by test_pair_normal_matrix_equals_the_dense_vmap, an LP in float32 by
# test_random_mpc_float32
def test_robust_lmpc_lp(robust_lp):
    qp = [np.asarray(a) for a in with_initial_state(robust_lp, jnp.array([-1.5, 0.0]))]
    ref = clarabel(*qp)
    assert ref.status == SOLVED
    res = solve_qp(*qp, backend="jax-ipm")
    assert int(res.status) == SOLVED
    assert rel(res.obj, ref.obj) < 1e-7
    assert int(res.iterations) <= 30
    P, q, A, l, u = qp
    assert np.abs(q + A.T @ np.asarray(res.y)).max() < 1e-6
    res32 = solve_qp(*(a.astype(np.float32) for a in qp), backend="jax-ipm")
    assert int(res32.status) in (SOLVED, int(Status.SOLVED_INACCURATE))
    assert rel(res32.obj, ref.obj) < 1e-3


@pytest.mark.slow  # ~18 s on 2 cores (CI budget): the batched IPM on this LP is checked by
# test_pair_normal_matrix_equals_the_dense_vmap, and vmapped members by test_validation
def test_robust_lp_vmap_shared_A(robust_lp):
    """A vmap over initial states (A shared) equals a loop of single solves and Clarabel."""
    X = np.array([[-1.5, 0.0], [-1.0, 0.3], [0.5, -0.2], [2.0, -0.5]])
    ipm = jax.jit(lambda *a: solve_qp(*a, backend="jax-ipm", check=False))
    f = jax.jit(jax.vmap(lambda x: ipm(*with_initial_state(robust_lp, x))))
    res = f(jnp.asarray(X))
    for b, x in enumerate(X):
        one = ipm(*with_initial_state(robust_lp, jnp.asarray(x)))
        ref = clarabel(*[np.asarray(a) for a in with_initial_state(robust_lp, jnp.asarray(x))])
        assert int(res.status[b]) == int(one.status) == SOLVED == ref.status
        assert rel(res.obj[b], one.obj) < 1e-10
        assert rel(res.obj[b], ref.obj) < 1e-7


def test_infeasible_lp_agrees_with_clarabel():
    rng = np.random.default_rng(3)
    # moving right at 3 per step with |u| <= 0.3 and |x| <= 5 from x1 = 4.5: infeasible
    P, q, A, l, u = mpc_problem(rng, lp=True, x0=[4.5, 3.0], xmax=5.0, umax=0.3)
    ref = clarabel(P, q, A, l, u)
    assert ref.status == int(Status.PRIMAL_INFEASIBLE)
    res = solve_qp(P, q, A, l, u, backend="jax-ipm")
    assert int(res.status) == int(Status.PRIMAL_INFEASIBLE)
    assert np.isnan(np.asarray(res.x)).all() and np.isnan(float(res.obj))
    # a plainly contradictory pair of rows, QP
    res = solve_qp(np.eye(2), np.zeros(2), np.array([[1.0, 1.0], [1.0, 1.0]]),
                   np.array([2.0, -INF]), np.array([INF, 1.0]), backend="jax-ipm")
    assert int(res.status) == int(Status.PRIMAL_INFEASIBLE)


def test_unbounded_lp():
    A = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, -1.0]])
    l = np.array([0.0, -INF, -1.0])
    u = np.array([INF, 3.0, INF])
    res = solve_qp(np.zeros((2, 2)), np.array([-1.0, 0.0]), A, l, u, backend="jax-ipm")
    assert clarabel(np.zeros((2, 2)), np.array([-1.0, 0.0]), A, l, u).status == \
        int(Status.DUAL_INFEASIBLE)
    assert int(res.status) == int(Status.DUAL_INFEASIBLE)


def test_free_rows_and_batched_eager():
    rng = np.random.default_rng(7)
    P, q, A, l, u = mpc_problem(rng)
    # rows with both bounds infinite are dropped (+-inf and +-INF both mean infinite)
    A2 = np.vstack([A, rng.standard_normal((2, A.shape[1]))])
    l2 = np.concatenate([l, [-np.inf, -INF]])
    u2 = np.concatenate([u, [np.inf, INF]])
    r1 = solve_qp(P, q, A, l, u, backend="jax-ipm")
    r2 = solve_qp(P, q, A2, l2, u2, backend="jax-ipm")
    assert rel(r1.obj, r2.obj) < 1e-9
    assert np.abs(np.asarray(r2.y)[-2:]).max() == 0.0
    # a leading batch axis on q, l, u (P, A shared) is vmapped
    Q = np.stack([q, -q, 0.5 * q])
    L, U = np.tile(l, (3, 1)), np.tile(u, (3, 1))
    rb = solve_qp(P, Q, A, L, U, backend="jax-ipm")
    assert rb.x.shape == (3, A.shape[1]) and rb.status.shape == (3,)
    for b in range(3):
        ref = clarabel(P, Q[b], A, L[b], U[b])
        assert int(rb.status[b]) == SOLVED and rel(rb.obj[b], ref.obj) < 1e-7


def test_under_jit_via_bridge_and_no_recompilation():
    rng = np.random.default_rng(11)
    P, q, A, l, u = mpc_problem(rng, lp=True)
    f = jax.jit(lambda q, l, u: solve_qp(P, q, A, l, u, backend="jax-ipm"))
    r = f(q, l, u)
    assert int(r.status) == SOLVED
    solve_qp(P, q, A, l, u, backend="jax-ipm")
    for _ in range(2):  # new numbers, same shapes: no new compilation
        P2, q2, A2, l2, u2 = mpc_problem(rng, lp=True)
        assert compilations(solve_qp, P2, q2, A2, l2, u2, backend="jax-ipm") == 0
        r2 = solve_qp(P2, q2, A2, l2, u2, backend="jax-ipm")
        ref = clarabel(P2, q2, A2, l2, u2)
        assert int(r2.status) == SOLVED and rel(r2.obj, ref.obj) < 1e-7


def test_settings_validation():
    with pytest.raises(ValueError, match="max_iter"):
        IPMSettings(max_iter=0)
    with pytest.raises(ValueError, match="IPMSettings"):
        solve_qp(np.eye(1), np.zeros(1), np.eye(1), np.zeros(1), np.ones(1),
                 backend="jax-ipm", settings=object())
    r = solve_qp(np.eye(1), np.ones(1), np.eye(1), np.zeros(1), np.ones(1),
                 backend="jax-ipm", settings=IPMSettings(max_iter=1))
    assert int(r.status) in (int(Status.MAX_ITER), int(Status.SOLVED),
                             int(Status.SOLVED_INACCURATE))



def _robust_batch(robust_lp):
    """(P, q, A, L, U) of 24 states of the robust LP, and the dense vmap's solution."""
    from jlmpc.ftocp import set_initial_state
    from jlmpc.solvers import init, solve_batch

    P, q, A, l, u = (np.asarray(a) for a in robust_lp)
    X = np.random.default_rng(5).uniform([-4.0, -2.0], [4.0, 2.0], (24, 2))
    L, U = set_initial_state(l, u, X)
    ref = solve_batch(init("jax-ipm", jnp.asarray(P), jnp.asarray(A)), q, L, U)
    return (P, q, A, L, U), ref


def _equal_to_the_dense_vmap(res, ref):
    st = np.asarray(ref.status)
    ok = st == SOLVED
    np.testing.assert_array_equal(np.asarray(res.status), st)
    np.testing.assert_array_equal(np.asarray(res.stats.iterations),
                                  np.asarray(ref.stats.iterations))
    # values to rounding (the minimisers need not be unique: x agrees to the tolerance)
    np.testing.assert_allclose(np.asarray(res.obj)[ok], np.asarray(ref.obj)[ok],
                               rtol=1e-9, atol=1e-12)
    assert np.abs(np.asarray(res.x)[ok] - np.asarray(ref.x)[ok]).max() < 1e-6


def test_pair_normal_matrix_equals_the_dense_vmap(robust_lp):
    """A state set up from host matrices assembles A'WA from A's nonzero pairs
    (`ipm.normal_pairs`, the form of the robust loops' `LOOP_IPM`): it gives each problem the
    iterations, status and value of the dense vmap (a state from JAX arrays), the values
    Clarabel's; the gradient through the pair-form state is the closed form
    d value / d q = x."""
    from jlmpc.solvers import init, solve, solve_batch
    from jlmpc.solvers._solver.ipm import normal_pairs

    (P, q, A, L, U), ref = _robust_batch(robust_lp)
    n = A.shape[1]
    pairs = normal_pairs(A)
    assert pairs is not None and len(pairs[0]) <= n * n / 4
    assert all(p <= c for p, c in zip(*pairs)) and {(i, i) for i in range(n)} <= set(zip(*pairs))
    assert normal_pairs(np.ones((6, 5))) is None            # dense: the dense product
    sp = init("jax-ipm", P, A)
    assert sp.data.K is not None and init("jax-ipm", jnp.asarray(P), jnp.asarray(A)).data.K is None
    st = np.asarray(ref.status)
    assert len(set(st.tolist())) > 1 and len(set(np.asarray(ref.stats.iterations))) > 2
    _equal_to_the_dense_vmap(solve_batch(sp, q, L, U), ref)
    for b in range(0, len(L), 6):
        c = clarabel(P, q, A, L[b], U[b])
        assert int(st[b]) == c.status
        if c.status == SOLVED:
            assert rel(ref.obj[b], c.obj) < 1e-7
    b = int(np.nonzero(st == SOLVED)[0][0])
    g = jax.grad(lambda q: solve(sp, q, L[b], U[b]).obj)(jnp.asarray(q))
    np.testing.assert_allclose(np.asarray(g), np.asarray(ref.x)[b], rtol=1e-8, atol=1e-8)


@pytest.mark.slow   # ~30 s each on 2 cores (one compilation of the batched IPM per form)
@pytest.mark.parametrize("form", ["compact", "inverse_factor", "blocked_factor"])
def test_normal_matrix_forms_equal_the_dense_vmap(robust_lp, form):
    """The interior point's options off by default: `IPMSettings(compact=True)` runs the
    batch in levels, `inverse_factor=True` solves by the inverted Cholesky factor,
    `blocked_factor=True` by the inverse from 8 x 8 blocks: each gives each problem the
    iterations, status and value of the dense vmap."""
    from jlmpc.solvers import IPM, init, solve_batch

    (P, q, A, L, U), ref = _robust_batch(robust_lp)
    res = solve_batch(init(IPM(IPMSettings(**{form: True})), P, A), q, L, U)
    _equal_to_the_dense_vmap(res, ref)


@pytest.mark.parametrize("n", [3, 8, 13, pytest.param(30, marks=pytest.mark.slow)])
def test_blocked_factor_inverse_equals_the_library_cholesky(n):
    """`_linalg.blocked_chol.factor_inverse`: L = numpy's Cholesky, L^{-1} L = I, both lower
    triangular, batched = one at a time, NaN on a matrix that is not positive definite."""
    from jlmpc.solvers._linalg.blocked_chol import factor_inverse

    rng = np.random.default_rng(n)
    G = rng.normal(size=(4, n, n))
    M = G @ np.swapaxes(G, 1, 2) + 1e-2 * np.eye(n)
    L, Li = jax.jit(jax.vmap(factor_inverse))(jnp.asarray(M))
    Lr = np.linalg.cholesky(M)
    np.testing.assert_allclose(np.asarray(L), Lr, rtol=0, atol=1e-12 * np.abs(Lr).max())
    for b in range(4):
        np.testing.assert_allclose(np.asarray(Li[b]) @ Lr[b], np.eye(n), atol=1e-9)
        one = factor_inverse(jnp.asarray(M[b]))[1]
        np.testing.assert_allclose(np.asarray(one), np.asarray(Li[b]), rtol=1e-12, atol=1e-12)
    assert np.all(np.triu(np.asarray(Li), 1) == 0) and np.all(np.triu(np.asarray(L), 1) == 0)
    bad = -np.eye(n)
    assert np.isnan(np.asarray(factor_inverse(jnp.asarray(bad))[1])).any()
