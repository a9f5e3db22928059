"""The interior point on the null space of the equality rows (`_ipm_reduced`) and the
unrolled small Cholesky (`_small_chol`): against Clarabel, numpy and finite differences."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.solvers import Status, _ipm_reduced, _small_chol
from tests.test_jax_qp import clarabel, feasible_di, rel_err
from tests.test_jax_qp_batched import batch_of_states, state_batch


@pytest.mark.parametrize("n", [1, 3, 8, 9])
def test_small_cholesky_matches_numpy(n):
    rng = np.random.default_rng(n)
    G = rng.standard_normal((n, n))
    M = G @ G.T + 0.1 * np.eye(n)
    b = rng.standard_normal(n)
    L = np.asarray(_small_chol.factor(jnp.asarray(M)))
    np.testing.assert_allclose(L, np.linalg.cholesky(M), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(_small_chol.solve(jnp.asarray(L), jnp.asarray(b)),
                               np.linalg.solve(M, b), rtol=1e-10, atol=1e-12)
    batched = jax.vmap(_small_chol.factor)(jnp.stack([jnp.asarray(M), 2 * jnp.asarray(M)]))
    np.testing.assert_allclose(batched[1], np.sqrt(2) * L, rtol=1e-12, atol=1e-12)


def test_reduced_ipm_matches_clarabel_feasible_and_infeasible():
    """Objective within 1e-7 relative of Clarabel; infeasible initial states PRIMAL_INFEASIBLE
    (NaN solution); the full y satisfies stationarity."""
    (P, q, A, l, u), n, X0 = state_batch(7, B=12, N=10)
    L, U = batch_of_states(P, q, A, l, u, n, X0)
    f = _ipm_reduced.factorize(P, A, L, U)
    assert f.red is not None and f.red.Z.shape[1] == 10  # N inputs remain
    r = jax.jit(jax.vmap(_ipm_reduced.solve, in_axes=(None, None, 0, 0)))(f, q, L, U)
    kinds = set()
    for b in range(len(X0)):
        ref = clarabel(P, q, A, L[b], U[b])
        kinds.add(int(ref.status))
        if ref.status == Status.PRIMAL_INFEASIBLE:
            assert int(r.status[b]) == Status.PRIMAL_INFEASIBLE
            assert np.all(np.isnan(np.asarray(r.x[b])))
            continue
        assert int(r.status[b]) == Status.SOLVED, (b, int(r.status[b]))
        assert rel_err(r.obj[b], ref.obj) <= 1e-7
        x, y = np.asarray(r.x[b]), np.asarray(r.y[b])
        assert np.max(np.abs(P @ x + q + A.T @ y)) <= 1e-6 * max(1.0, np.abs(q).max())
    assert kinds == {Status.SOLVED, Status.PRIMAL_INFEASIBLE}


def test_reduced_ipm_gradients_match_finite_differences():
    """d obj / d (x0, q) and d (c'x) / d x0 through the custom VJP vs central differences."""
    (P, q, A, l, u), ref = feasible_di(3, N=6, x_ref=np.array([4.0, 0.0]), xmax=3.0)
    f = _ipm_reduced.factorize(P, A, l, u)
    cvec = np.random.default_rng(0).standard_normal(q.size)

    @jax.jit
    def outs(x0, qv):
        lx = jnp.asarray(l).at[:2].set(x0)
        ux = jnp.asarray(u).at[:2].set(x0)
        r = _ipm_reduced.solve(f, qv, lx, ux)
        return r.obj + 0.0 * r.x[0], cvec @ r.x

    x0, qv = jnp.asarray(l[:2]), jnp.asarray(q)
    h = 1e-5
    rng = np.random.default_rng(2)
    for j in range(2):
        gx, gq = jax.jit(jax.grad(lambda a, b, j=j: outs(a, b)[j], argnums=(0, 1)))(x0, qv)
        for arg, g in ((0, gx), (1, gq)):
            d = rng.standard_normal(np.shape((x0, qv)[arg]))
            plus = [x0, qv]
            minus = [x0, qv]
            plus[arg] = plus[arg] + h * d
            minus[arg] = minus[arg] - h * d
            num = (float(outs(*plus)[j]) - float(outs(*minus)[j])) / (2 * h)
            ana = float(jnp.sum(g * d))
            assert abs(ana - num) <= 1e-5 * max(1.0, abs(num)), (j, arg, ana, num)


def test_reduced_ipm_validation():
    (P, q, A, l, u), _ = feasible_di(1, N=4)
    with pytest.raises(ValueError, match="'settings'"):
        _ipm_reduced.factorize(P, A, l, u, settings="fast")
    with pytest.raises(ValueError, match="'l', 'u'"):
        _ipm_reduced.factorize(P, A, l[:-1], u[:-1])
    f = _ipm_reduced.factorize(P, A, l, u)
    with pytest.raises(ValueError, match="'q'"):
        _ipm_reduced.solve(f, q[:-1], l, u)
