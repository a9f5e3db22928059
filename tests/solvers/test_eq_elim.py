"""The equality elimination (`EqualityEliminated`) around the interior point, as the
hull-terminal closed loops use it: against Clarabel, finite differences, and its input
checks (the row kinds must be known: NumPy P, A or an explicit structure)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.solvers import IPM, EqualityEliminated, IPMSettings, Status, init, solve
from tests.solvers.problems import batch_of_states, clarabel, feasible_di, rel_err, state_batch

REDUCED_IPM = EqualityEliminated(IPM(IPMSettings(refine_iters=0)))


def test_reduced_ipm_matches_clarabel_feasible_and_infeasible():
    """Objective within 1e-7 relative of Clarabel; infeasible initial states PRIMAL_INFEASIBLE
    (NaN solution); the full y satisfies stationarity."""
    (P, q, A, l, u), n, X0 = state_batch(7, B=12, N=10)
    L, U = batch_of_states(P, q, A, l, u, n, X0)
    f = init(REDUCED_IPM, P, A, L, U)
    assert f.data.red.Z.shape[1] == 10  # N inputs remain
    r = jax.jit(jax.vmap(solve, in_axes=(None, None, 0, 0)))(f, q, L, U)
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
    f = init(REDUCED_IPM, P, A, l, u)
    cvec = np.random.default_rng(0).standard_normal(q.size)

    @jax.jit
    def outs(x0, qv):
        lx = jnp.asarray(l).at[:2].set(x0)
        ux = jnp.asarray(u).at[:2].set(x0)
        r = solve(f, qv, lx, ux)
        return r.obj + 0.0 * r.x[0], cvec @ r.x

    x0, qv = jnp.asarray(l[:2]), jnp.asarray(q)
    h = 1e-5
    rng = np.random.default_rng(2)
    # both outputs' gradients from one reverse-mode Jacobian (one compilation, not two)
    jx, jq = jax.jit(jax.jacrev(lambda a, b: jnp.stack(outs(a, b)), argnums=(0, 1)))(x0, qv)
    for j in range(2):
        gx, gq = jx[j], jq[j]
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
    with pytest.raises(ValueError, match="'l' and 'u'"):
        init(REDUCED_IPM, P, A, l)
    with pytest.raises(ValueError, match="'l'"):
        init(REDUCED_IPM, P, A, l[:-1], u[:-1])
    with pytest.raises(ValueError, match="row kinds"):
        init(REDUCED_IPM, jnp.asarray(P), jnp.asarray(A), l, u)   # JAX arrays: no structure
    f = init(REDUCED_IPM, P, A, l, u)
    with pytest.raises(ValueError, match="'q'"):
        solve(f, q[:-1], l, u)


@pytest.mark.slow  # ~9 s (CI budget): the same EqualityEliminated check runs by default with
# the ADMM (test_admm_batch.py::test_changed_equality_row_is_a_status)
def test_changed_equality_row_is_a_status_for_the_interior_point_too():
    (P, q, A, l, u), _ = feasible_di(1, N=5)
    f = init(REDUCED_IPM, P, A, l, u)
    assert int(solve(f, q, l, u).status) == Status.SOLVED
    u2 = np.array(u)
    u2[0] += 0.1
    bad = solve(f, q, l, u2)
    assert int(bad.status) == Status.NUMERICAL_ERROR and np.all(np.isnan(np.asarray(bad.x)))
