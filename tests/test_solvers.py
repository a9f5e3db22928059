"""The solver bridge: OSQP against Clarabel (tight), statuses, jit/vmap paths, bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.solvers import ClarabelSettings, OSQPSettings, Status, make_solver, solve_qp


def random_qp(rng, nz=8, nc=10, feasible=True):
    M = rng.normal(size=(nz, nz))
    P = M @ M.T + 1e-3 * np.eye(nz)
    q = rng.normal(size=nz)
    A = rng.normal(size=(nc, nz))
    z0 = rng.normal(size=nz)
    Az = A @ z0
    lo = Az - rng.uniform(0.1, 1.0, nc)
    hi = Az + rng.uniform(0.1, 1.0, nc)
    lo[:2] = hi[:2] = Az[:2]                      # equalities
    hi[2] = np.inf                                # one-sided rows
    lo[3] = -np.inf
    if not feasible:                              # two contradictory copies of a row
        A[4] = A[5]
        lo[4], hi[4] = 10.0 + abs(Az[5]), 11.0 + abs(Az[5])
        lo[5], hi[5] = -11.0 - abs(Az[5]), -10.0 - abs(Az[5])
    return P, q, A, lo, hi


def kkt_residuals(P, q, A, l, u, x, y):
    """Stationarity, primal feasibility and complementarity of the OSQP-form KKT system."""
    stat = np.abs(P @ x + q + A.T @ y).max()
    Ax = A @ x
    prim = np.maximum(0, np.maximum(l - Ax, Ax - u)).max()
    upper = np.where(y > 0, np.abs(np.where(np.isfinite(u), u - Ax, 0)) * y, 0)
    lower = np.where(y < 0, np.abs(np.where(np.isfinite(l), Ax - l, 0)) * -y, 0)
    return stat, prim, max(upper.max(), lower.max())


@pytest.mark.parametrize("seed", range(12))
def test_osqp_matches_clarabel_on_random_qps(seed):
    rng = np.random.default_rng(seed)
    P, q, A, l, u = random_qp(rng)
    ref = solve_qp(P, q, A, l, u, backend="clarabel")
    res = solve_qp(P, q, A, l, u, backend="osqp")
    assert ref.status == Status.SOLVED and res.status == Status.SOLVED
    assert abs(res.obj - ref.obj) <= 1e-6 * max(1.0, abs(ref.obj))
    for r in (ref, res):
        stat, prim, comp = kkt_residuals(P, q, A, l, u, r.x, r.y)
        assert stat < 1e-6 and prim < 1e-6 and comp < 1e-6
    np.testing.assert_allclose(res.x, ref.x, atol=1e-6)
    np.testing.assert_allclose(res.y, ref.y, atol=1e-5)


@pytest.mark.parametrize("backend", ["osqp", "clarabel"])
def test_infeasible_is_a_status_not_an_exception(backend):
    P, q, A, l, u = random_qp(np.random.default_rng(3), feasible=False)
    res = solve_qp(P, q, A, l, u, backend=backend)
    assert res.status == Status.PRIMAL_INFEASIBLE
    assert np.isnan(res.x).all() and np.isnan(res.obj)


@pytest.mark.parametrize("backend", ["osqp", "clarabel"])
def test_unbounded_lp_is_dual_infeasible(backend):
    P = np.zeros((2, 2))
    res = solve_qp(P, np.array([-1.0, 0.0]), np.eye(2), np.array([0.0, 0.0]),
                   np.array([np.inf, 1.0]), backend=backend)
    assert res.status == Status.DUAL_INFEASIBLE


def test_persistent_osqp_updates_without_setup():
    rng = np.random.default_rng(0)
    P, q, A, l, u = random_qp(rng)
    solver = make_solver("osqp")
    for k in range(5):
        res = solver.solve(P, q + 0.1 * k, A, l, u)
        ref = solve_qp(P, q + 0.1 * k, A, l, u, backend="clarabel")
        assert abs(res.obj - ref.obj) <= 1e-6 * max(1.0, abs(ref.obj))
    assert solver.setups == 1
    solver.solve(P, q, A.copy(), l, u)       # same pattern, new object: update, no setup
    assert solver.setups == 1
    A2 = A.copy()
    A2[0, 0] = 0.0                            # pattern changes: set up again
    solver.solve(P, q, A2, l, u)
    assert solver.setups == 2


def test_warm_start_reduces_osqp_iterations():
    rng = np.random.default_rng(1)
    P, q, A, l, u = random_qp(rng, nz=30, nc=40)
    solver = make_solver("osqp", OSQPSettings(eps_abs=1e-6, eps_rel=1e-6, refine_eps=None))
    cold = solver.solve(P, q, A, l, u, warm_start=False).iterations
    warm = solver.solve(P, q + 1e-4, A, l, u, warm_start=True).iterations
    assert warm < cold


@pytest.mark.parametrize("backend", ["osqp", "clarabel"])
def test_jit_and_vmap_equal_a_loop(backend):
    rng = np.random.default_rng(2)
    P, q, A, l, u = random_qp(rng)
    qs = q + 0.3 * rng.normal(size=(6, q.size))
    loop = [solve_qp(P, qi, A, l, u, backend=backend) for qi in qs]
    f = jax.jit(lambda qi: solve_qp(P, qi, A, l, u, backend=backend))
    batched = jax.vmap(f)(jnp.asarray(qs))
    eager_batch = solve_qp(P, qs, A, l, u, backend=backend)
    for i, r in enumerate(loop):
        np.testing.assert_allclose(batched.x[i], r.x, atol=1e-9)
        np.testing.assert_allclose(eager_batch.x[i], r.x, atol=1e-9)
        assert int(batched.status[i]) == r.status


def test_jitted_call_does_not_recompile():
    rng = np.random.default_rng(4)
    P, q, A, l, u = random_qp(rng)
    traces = []

    @jax.jit
    def f(qi):
        traces.append(1)
        return solve_qp(P, qi, A, l, u).obj

    f(jnp.asarray(q))
    f(jnp.asarray(q + 1.0))
    assert len(traces) == 1


@pytest.mark.parametrize("case,match", [
    (dict(q=np.zeros(3)), "'P' must have shape"),
    (dict(A=np.zeros((10, 3))), "'A' must have shape"),
    (dict(u=np.zeros(4)), "'u' must have shape"),
    (dict(P=-np.eye(8)), "positive semidefinite"),
    (dict(P=np.triu(np.ones((8, 8)))), "symmetric"),
    (dict(l=np.full(10, 2.0), u=np.full(10, 1.0)), "l <= u"),
])
def test_bad_input_names_the_argument(case, match):
    P, q, A, l, u = random_qp(np.random.default_rng(0))
    args = dict(P=P, q=q, A=A, l=l, u=u) | case
    with pytest.raises(ValueError, match=match):
        solve_qp(**args)


def test_bad_backend_and_settings():
    P, q, A, l, u = random_qp(np.random.default_rng(0))
    with pytest.raises(ValueError, match="'backend'"):
        solve_qp(P, q, A, l, u, backend="gurobi")
    with pytest.raises(ValueError, match="'settings'"):
        solve_qp(P, q, A, l, u, backend="osqp", settings=ClarabelSettings())
