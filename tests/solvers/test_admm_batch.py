"""The ADMM's batched engine (`solve_batch`: batch-last levels with compaction) and the
equality elimination around it (`EqualityEliminated(ADMM)`): against Clarabel, against
`vmap(solve)`, gradients against finite differences."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.solvers import (
    EqualityEliminated,
    JaxQPSettings,
    Status,
    init,
    qp_structure,
    solve,
    solve_batch,
)
from tests.solvers.problems import (
    batch_of_states,
    clarabel,
    feasible_di,
    rel_err,
    state_batch,
)

SOLVED = (Status.SOLVED, Status.SOLVED_INACCURATE)


_DI, _RAND = dict(N=10), dict(N=5, double_integrator=False, n=3, m=2, dense_cost=True)


# each family in one precision by default, the other two combinations with -m slow (CI budget)
@pytest.mark.parametrize("kw, dtype", [
    pytest.param(_DI, np.float64, id="di_N10-float64"),
    # ~16 s (CI budget): the random family in float32 is checked against Clarabel by default
    # without the elimination (test_admm.py::test_matches_clarabel)
    pytest.param(_RAND, np.float32, id="rand_N5-float32", marks=pytest.mark.slow),
    pytest.param(_DI, np.float32, id="di_N10-float32", marks=pytest.mark.slow),
    pytest.param(_RAND, np.float64, id="rand_N5-float64", marks=pytest.mark.slow)])
def test_eliminated_batch_matches_clarabel(kw, dtype):
    """Null-space reduction + batched engine: objective within 1e-6 (f64) / 1e-3 (f32) of
    Clarabel, infeasible statuses agree, across feasible and infeasible initial states."""
    tol = 1e-6 if dtype == np.float64 else 1e-3
    (P, q, A, l, u), n, X0 = state_batch(3, **kw)
    L, U = batch_of_states(P, q, A, l, u, n, X0)
    st = qp_structure(P, A, L[0], U[0])
    assert st.eq_full_rank
    eps = 1e-8 if dtype == np.float64 else None
    s = JaxQPSettings(eliminate_equalities="always", eps_abs=eps, eps_rel=eps)
    f = init("jax", *(a.astype(dtype) for a in (P, A, L[:4], U[:4], q)), settings=s,
             structure=st)
    assert isinstance(f.solver, EqualityEliminated)
    r = jax.jit(solve_batch)(f, q.astype(dtype), L.astype(dtype), U.astype(dtype))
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
    s = JaxQPSettings(eliminate_equalities=elim)
    f = init("jax", P, A, L[:4], U[:4], q, settings=s, structure=qp_structure(P, A, L[0], U[0]))
    assert isinstance(f.solver, EqualityEliminated) == (elim == "always")
    a = jax.jit(solve_batch)(f, q, L, U)
    b = jax.jit(jax.vmap(solve, in_axes=(None, None, 0, 0)))(f, q, L, U)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    assert len(set(np.asarray(a.iterations).tolist())) > 1  # problems stop at different counts
    np.testing.assert_allclose(a.x, b.x, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(a.obj, b.obj, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("B", [1, 10, 16, 17, 100, 1000, 4097])
def test_level_sizes_properties(B):
    """The compaction levels: the first is B, each at most half the last (rounded up) and
    strictly smaller, never below MIN_LEVEL, and the last is MIN_LEVEL or B itself."""
    from jlmpc.solvers._iterate import MIN_LEVEL, SHRINK, level_sizes

    s = level_sizes(B)
    assert s[0] == B
    assert all(b < a and b >= -(-a // SHRINK) for a, b in zip(s, s[1:]))
    assert all(b >= MIN_LEVEL for b in s[1:])
    assert s[-1] <= max(B, MIN_LEVEL) and (s[-1] == MIN_LEVEL or len(s) == 1)


@pytest.mark.slow   # ~20 s; the default run keeps the ADMM's FD gradient tests (test_adjoint)
def test_solve_batch_gradients_match_finite_differences():
    """d sum_b obj_b / d (x0 of each problem, q) through the reduction and the batched VJP,
    vs central differences (float64), and equal to the vmap(solve) gradient."""
    (P, q, A, l, u), ref = feasible_di(2, N=6, x_ref=np.array([4.0, 0.0]), xmax=3.0)
    X0 = np.array([[0.5, 0.2], [-1.0, 0.4], [1.2, -0.3]])
    s = JaxQPSettings(eps_abs=1e-10, eps_rel=1e-10, eliminate_equalities="always")
    L, U = batch_of_states(P, q, A, l, u, 2, X0)
    f = init("jax", P, A, L, U, q, settings=s, structure=qp_structure(P, A, L[0], U[0]))
    cvec = np.random.default_rng(0).standard_normal(q.size)

    @functools.partial(jax.jit, static_argnames="batched")
    def total(X0, q, batched=True):
        Lx = jnp.asarray(L).at[:, :2].set(X0)
        Ux = jnp.asarray(U).at[:, :2].set(X0)
        if batched:
            r = solve_batch(f, q, Lx, Ux)
        else:
            r = jax.vmap(solve, in_axes=(None, None, 0, 0))(f, q, Lx, Ux)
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
    s = JaxQPSettings(eliminate_equalities="always")
    f = init("jax", P, A, l, u, q, settings=s, structure=qp_structure(P, A, l, u))
    jsolve = jax.jit(solve)
    ok = jsolve(f, q, l, u)
    assert int(ok.status) == Status.SOLVED
    u2 = np.array(u)
    u2[0] += 0.1
    bad = jsolve(f, q, l, u2)
    assert int(bad.status) == Status.NUMERICAL_ERROR
    assert np.all(np.isnan(np.asarray(bad.x)))


def test_solve_batch_validation():
    (P, q, A, l, u), _ = feasible_di(1, N=5)
    f = init("jax", P, A, l, u)
    with pytest.raises(ValueError, match="'L'"):
        solve_batch(f, q, np.zeros((3, 2)), u)
    with pytest.raises(ValueError, match="batch axis"):
        solve_batch(f, q, l, u)
    with pytest.raises(ValueError, match="'U'"):
        solve_batch(f, q, np.tile(l, (3, 1)), np.tile(u, (4, 1)))
    with pytest.raises(ValueError, match="eliminate_equalities"):
        JaxQPSettings(eliminate_equalities="yes")


@pytest.mark.slow   # 3 set-ups, ~20 s on the loaded 2-core machine
def test_calibration_batched_over_the_ladder_picks_the_same_rho():
    """calibrate_batch (how many ladder rhos are tried at once): sequential (1), one vmapped
    trial of the whole ladder, and a batch that does not divide it pick the same rho."""
    (P, q, A, l, u), n, X0 = state_batch(5, B=6, N=4)
    L, U = batch_of_states(P, q, A, l, u, n, X0)
    rhos = []
    for batch in (1, 5, len(JaxQPSettings().calibrate_rhos)):
        f = init("jax", P, A, L[:3], U[:3], q, settings=JaxQPSettings(calibrate_batch=batch),
                 structure=qp_structure(P, A, L[0], U[0]))
        data = getattr(f.data, "inner", f.data)          # EqualityEliminated wraps the ADMM
        rhos.append(float(data.op.rho))
    assert rhos[0] == rhos[1] == rhos[2]
    with pytest.raises(ValueError, match="'calibrate_batch'"):
        JaxQPSettings(calibrate_batch=0)
