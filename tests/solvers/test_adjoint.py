"""The one implicit adjoint (`ImplicitKKT`) around every JAX solver: gradients of obj and of
c'x with respect to q and the initial state (the x0 rows of l = u) against central finite
differences, for the ADMM and the interior point (plain; their eliminated forms are checked
in test_admm_batch.py and test_eq_elim.py). Cheap enough for the default run."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.solvers import ADMM, IPM, IPMSettings, JaxQPSettings, Status, init, solve, solve_qp
from tests.solvers.problems import feasible_di, strictly_complementary

SOLVERS = {
    "admm": ADMM(JaxQPSettings(eps_abs=1e-10, eps_rel=1e-10, rho_rule="adaptive")),
    "ipm": IPM(IPMSettings(eps=1e-11)),
}


@pytest.fixture(scope="module")
def problem():
    for seed in range(1, 40):
        (P, q, A, l, u), ref = feasible_di(seed, N=5, x_ref=np.array([4.0, 0.0]), xmax=3.0)
        if strictly_complementary(P, q, A, l, u, ref):
            assert np.any(np.abs(ref.y[2 + 10:]) > 1e-5)  # some inequality is active
            return P, q, A, l, u
    raise AssertionError("no strictly complementary problem found")


@pytest.mark.parametrize("name", list(SOLVERS))
def test_gradients_match_finite_differences(problem, name):
    P, q, A, l, u = problem
    state = init(SOLVERS[name], P, A, l, u, q)
    cvec = np.random.default_rng(0).standard_normal(q.size)

    @jax.jit
    def outs(x0, qv):
        lx, ux = jnp.asarray(l).at[:2].set(x0), jnp.asarray(u).at[:2].set(x0)
        r = solve(state, qv, lx, ux)
        return jnp.stack([r.obj, cvec @ r.x]), r.status

    x0, qv = jnp.asarray(l[:2]), jnp.asarray(q)
    assert int(outs(x0, qv)[1]) == Status.SOLVED
    jac = jax.jit(jax.jacrev(lambda a, b: outs(a, b)[0], argnums=(0, 1)))(x0, qv)
    h = 1e-5
    rng = np.random.default_rng(2)
    for arg in (0, 1):
        d = rng.standard_normal(np.shape((x0, qv)[arg]))
        plus, minus = [x0, qv], [x0, qv]
        plus[arg] = plus[arg] + h * d
        minus[arg] = minus[arg] - h * d
        num = (np.asarray(outs(*plus)[0]) - np.asarray(outs(*minus)[0])) / (2 * h)
        ana = np.asarray(jac[arg]) @ d
        np.testing.assert_allclose(ana, num, rtol=1e-5, atol=1e-5, err_msg=f"{name} {arg}")


@pytest.mark.slow  # ~15 s on 2 cores (CI budget): by default the interior point's gradients
# are checked against central differences above, and through solve_qp by the NaN test below
def test_jax_ipm_through_solve_qp_is_differentiable(problem):
    """backend="jax-ipm" had no derivative rule before the shared adjoint; it now agrees with
    the ADMM's gradient (the KKT conditions at the same solution)."""
    P, q, A, l, u = problem

    def obj(qv, backend, settings):
        return solve_qp(P, qv, A, l, u, backend=backend, settings=settings, check=False).obj

    g_ipm = jax.grad(obj)(jnp.asarray(q), "jax-ipm", IPMSettings(eps=1e-11))
    g_admm = jax.grad(obj)(jnp.asarray(q), "jax", JaxQPSettings(eps_abs=1e-10, eps_rel=1e-10))
    np.testing.assert_allclose(g_ipm, g_admm, rtol=1e-6, atol=1e-7)


def test_a_failed_solve_gives_nan_gradients_not_silent_numbers():
    """An infeasible QP: x is NaN, and so is its gradient (never a silently used number)."""
    P, A = np.eye(2), np.array([[1.0, 1.0], [1.0, 1.0]])
    l, u = np.array([2.0, -1e20]), np.array([1e20, 1.0])
    g = jax.grad(lambda qv: solve_qp(P, qv, A, l, u, backend="jax-ipm").obj)(jnp.zeros(2))
    assert np.all(np.isnan(np.asarray(g)))
