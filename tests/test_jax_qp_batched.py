"""The JAX ADMM's equality elimination (`_eq_elim`) and batched engine (`solve_batch`,
`_admm_batched`): against Clarabel, against `vmap(solve)`, gradients against finite
differences."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.solvers import Status, _admm_batched
from jlmpc.solvers import _jax_backend as jb
from tests.test_jax_qp import clarabel, feasible_di, mpc_qp, rel_err

SOLVED = (Status.SOLVED, Status.SOLVED_INACCURATE)


def batch_of_states(P, q, A, l, u, n, X0):
    """L, U [B, nc]: the QP's bounds with the initial-state rows set to each row of X0."""
    L, U = np.tile(l, (len(X0), 1)), np.tile(u, (len(X0), 1))
    L[:, :n] = U[:, :n] = X0
    return L, U


def state_batch(seed, B=12, **kw):
    """One MPC QP (shared P, A) and B initial states, the last quarter far outside the
    region the input bound can hold (primal infeasible)."""
    rng = np.random.default_rng(seed)
    P, q, A, l, u = mpc_qp(rng, **kw)
    n = kw.get("n", 2) if not kw.get("double_integrator", True) else 2
    xmax = u[n + n * kw.get("N", 10)]  # first state-box row
    X0 = rng.uniform(-0.8, 0.8, (B, n)) * xmax
    X0[-(B // 4):] = 0.99 * xmax  # every state at the bound, moving outwards
    return (P, q, A, l, u), n, X0


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("kw", [dict(N=10), dict(N=5, double_integrator=False, n=3, m=2,
                                                 dense_cost=True)], ids=["di_N10", "rand_N5"])
def test_eliminated_batch_matches_clarabel(kw, dtype):
    """Null-space reduction + batched engine: objective within 1e-6 (f64) / 1e-3 (f32) of
    Clarabel, infeasible statuses agree, across feasible and infeasible initial states."""
    tol = 1e-6 if dtype == np.float64 else 1e-3
    (P, q, A, l, u), n, X0 = state_batch(3, **kw)
    L, U = batch_of_states(P, q, A, l, u, n, X0)
    st = jb.qp_structure(P, A, L[0], U[0])
    assert st.eq_full_rank
    eps = 1e-8 if dtype == np.float64 else None
    s = jb.JaxQPSettings(eliminate_equalities="always", eps_abs=eps, eps_rel=eps)
    f = jb.factorize(*(a.astype(dtype) for a in (P, A, L[:4], U[:4])), s, st, q=q.astype(dtype))
    assert f.red is not None
    r = jax.jit(jb.solve_batch)(f, q.astype(dtype), L.astype(dtype), U.astype(dtype))
    assert r.x.shape == (len(X0), q.size) and r.x.dtype == dtype
    kinds = set()
    for b in range(len(X0)):
        ref = clarabel(P, q, A, L[b], U[b])
        kinds.add(int(ref.status))
        if ref.status == Status.PRIMAL_INFEASIBLE:
            assert int(r.status[b]) == Status.PRIMAL_INFEASIBLE
            assert np.all(np.isnan(np.asarray(r.x[b])))
            continue
        assert ref.status == Status.SOLVED
        assert int(r.status[b]) in SOLVED, (b, int(r.status[b]), int(r.iterations[b]))
        assert rel_err(r.obj[b], ref.obj) <= tol, (b, float(r.obj[b]), ref.obj)
        # the full primal and dual come back: equality rows hold, stationarity holds
        x, y = np.asarray(r.x[b], float), np.asarray(r.y[b], float)
        eq = L[b] == U[b]
        assert np.max(np.abs(A[eq] @ x - L[b][eq])) <= 50 * tol
        assert np.max(np.abs(P @ x + q + A.T @ y)) <= 1e3 * tol * max(1.0, np.abs(q).max())
    assert kinds == {Status.SOLVED, Status.PRIMAL_INFEASIBLE}


@pytest.mark.parametrize("elim", [pytest.param("never", marks=pytest.mark.slow), "always"])
def test_solve_batch_equals_vmap(elim):
    """solve_batch (batch-last levels with compaction) = vmap(solve): the same statuses,
    iteration counts and solutions, problem by problem."""
    (P, q, A, l, u), n, X0 = state_batch(5, B=40, N=8)
    L, U = batch_of_states(P, q, A, l, u, n, X0)
    s = jb.JaxQPSettings(eliminate_equalities=elim)
    f = jb.factorize(P, A, L[:4], U[:4], s, jb.qp_structure(P, A, L[0], U[0]), q=q)
    assert (f.red is not None) == (elim == "always")
    a = jax.jit(jb.solve_batch)(f, q, L, U)
    b = jax.jit(jax.vmap(jb.solve, in_axes=(None, None, 0, 0)))(f, q, L, U)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    assert len(set(np.asarray(a.iterations).tolist())) > 1  # problems stop at different counts
    np.testing.assert_allclose(a.x, b.x, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(a.obj, b.obj, rtol=1e-9, atol=1e-10)


def test_level_sizes():
    assert _admm_batched.level_sizes(1000) == (1000, 500, 250, 125, 63, 32, 16)
    assert _admm_batched.level_sizes(10) == (10,)
    assert _admm_batched.level_sizes(17) == (17, 16)


def test_solve_batch_gradients_match_finite_differences():
    """d sum_b obj_b / d (x0 of each problem, q) through the reduction and the batched VJP,
    vs central differences (float64), and equal to the vmap(solve) gradient."""
    (P, q, A, l, u), ref = feasible_di(2, N=6, x_ref=np.array([4.0, 0.0]), xmax=3.0)
    X0 = np.array([[0.5, 0.2], [-1.0, 0.4], [1.2, -0.3]])
    s = jb.JaxQPSettings(eps_abs=1e-10, eps_rel=1e-10, eliminate_equalities="always")
    L, U = batch_of_states(P, q, A, l, u, 2, X0)
    f = jb.factorize(P, A, L, U, s, jb.qp_structure(P, A, L[0], U[0]), q=q)
    cvec = np.random.default_rng(0).standard_normal(q.size)

    @functools.partial(jax.jit, static_argnames="batched")
    def total(X0, q, batched=True):
        Lx = jnp.asarray(L).at[:, :2].set(X0)
        Ux = jnp.asarray(U).at[:, :2].set(X0)
        if batched:
            r = jb.solve_batch(f, q, Lx, Ux)
        else:
            r = jax.vmap(jb.solve, in_axes=(None, None, 0, 0))(f, q, Lx, Ux)
        return jnp.sum(r.obj) + jnp.sum(r.x @ cvec)

    gX, gq = jax.grad(total, argnums=(0, 1))(jnp.asarray(X0), jnp.asarray(q))
    gX2, gq2 = jax.grad(lambda a, b: total(a, b, False), argnums=(0, 1))(jnp.asarray(X0),
                                                                        jnp.asarray(q))
    np.testing.assert_allclose(gX, gX2, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(gq, gq2, rtol=1e-9, atol=1e-10)
    h = 1e-5
    rng = np.random.default_rng(1)
    for arg, g in ((0, gX), (1, gq)):
        base = [jnp.asarray(X0), jnp.asarray(q)]
        d = rng.standard_normal(np.shape(base[arg]))
        plus, minus = list(base), list(base)
        plus[arg] = base[arg] + h * d
        minus[arg] = base[arg] - h * d
        num = (float(total(*plus)) - float(total(*minus))) / (2 * h)
        ana = float(jnp.sum(g * d))
        assert abs(ana - num) <= 1e-5 * max(1.0, abs(num)), (arg, ana, num)


def test_changed_equality_row_is_a_status():
    """The row split is fixed at factorize: a solve that turns an eliminated equality row
    into an inequality gets NUMERICAL_ERROR (NaN solution), not a silently wrong answer."""
    (P, q, A, l, u), _ = feasible_di(1, N=5)
    s = jb.JaxQPSettings(eliminate_equalities="always")
    f = jb.factorize(P, A, l, u, s, jb.qp_structure(P, A, l, u), q=q)
    solve = jax.jit(jb.solve)
    ok = solve(f, q, l, u)
    assert int(ok.status) == Status.SOLVED
    u2 = np.array(u)
    u2[0] += 0.1
    bad = solve(f, q, l, u2)
    assert int(bad.status) == Status.NUMERICAL_ERROR
    assert np.all(np.isnan(np.asarray(bad.x)))


def test_solve_batch_validation():
    (P, q, A, l, u), _ = feasible_di(1, N=5)
    f = jb.factorize(P, A, l, u, jb.JaxQPSettings())
    with pytest.raises(ValueError, match="'L'"):
        jb.solve_batch(f, q, np.zeros((3, 2)), u)
    with pytest.raises(ValueError, match="batch axis"):
        jb.solve_batch(f, q, l, u)
    with pytest.raises(ValueError, match="'U'"):
        jb.solve_batch(f, q, np.tile(l, (3, 1)), np.tile(u, (4, 1)))
    with pytest.raises(ValueError, match="eliminate_equalities"):
        jb.JaxQPSettings(eliminate_equalities="yes")
