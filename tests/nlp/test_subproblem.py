"""The QP subproblem's derivatives: the one forward-over-reverse pass of the builder
(`subproblem._lagrangian_gradient`) against `jax.hessian`, `jax.jacfwd` and plain calls."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.examples import dubins_task
from jlmpc.nlp import functions as fn
from jlmpc.nlp.dubins import quadratic_dubins_ocp
from jlmpc.nlp.ocp import OCP
from jlmpc.nlp.subproblem import _lagrangian_gradient
from jlmpc.policies.local_lmpc import LocalLMPC


def _hull_ocp(K=4):
    """The relaxed LMPC's form (5.15): multipliers w, a terminal equality and cost."""
    base = quadratic_dubins_ocp(5)
    return OCP(n=3, m=2, N=5, num_extra=K, dynamics=base.dynamics,
               stage_cost=base.stage_cost, state_ineq=base.state_ineq,
               terminal_eq=lambda xN, w, p: jnp.concatenate([xN - p["pts"].T @ w,
                                                              jnp.sum(w)[None] - 1.0]),
               terminal_cost=lambda xN, w, p: p["J"] @ w)


def _cases():
    rng = np.random.default_rng(0)
    quad = quadratic_dubins_ocp(6)
    p_quad = {"goal": rng.uniform(5, 20, 3), "obstacle": np.array([7.0, 0.0, 2.0, 1.5]),
              "Q": rng.uniform(0.5, 2, 3), "R": rng.uniform(0.5, 2, 2),
              "Qf": rng.uniform(5, 20, 3)}
    local = LocalLMPC(dubins_task(progress=1e-2), 6, 10, 2)
    p_hull = {"pts": rng.normal(size=(4, 3)), "J": rng.uniform(1, 5, 4),
              **p_quad}
    return [("quadratic", quad, p_quad), ("minimum-time progress", local.ocp,
                                          local._params(1e-2)),
            ("hull", _hull_ocp(), p_hull)]


@pytest.mark.parametrize("case", range(3))
def test_one_pass_gives_hessian_jacobians_and_values(case):
    name, ocp, p = _cases()[case]
    p = jax.tree.map(jnp.asarray, p)
    rng = np.random.default_rng(case)
    z = jnp.asarray(rng.uniform(-3, 3, ocp.num_variables))
    x0 = jnp.asarray(rng.uniform(-1, 1, ocp.n))
    c0, g0 = fn.equalities(ocp, z, x0, p), fn.inequalities(ocp, z, p)
    ye = jnp.asarray(rng.standard_normal(c0.shape[0]))
    yi = jnp.asarray(rng.uniform(0, 2, g0.shape[0]))

    @jax.jit        # traced once: op-by-op evaluation of these derivatives takes seconds
    def both(z, ye, yi, x0, p):
        one_pass = jax.jacfwd(_lagrangian_gradient(ocp, ye, yi, x0, p), has_aux=True)(z)
        H = jax.hessian(lambda v: fn.objective(ocp, v, p) + ye @ fn.equalities(ocp, v, x0, p)
                        + yi @ fn.inequalities(ocp, v, p))(z)
        Jc = jax.jacfwd(lambda v: fn.equalities(ocp, v, x0, p))(z)
        Jg = jax.jacfwd(lambda v: fn.inequalities(ocp, v, p))(z)
        return one_pass, (H, Jc, Jg, fn.objective(ocp, z, p))

    ((H, Jc, Jg), (c, g, F)), (H_ref, Jc_ref, Jg_ref, F_ref) = both(z, ye, yi, x0, p)
    assert float(jnp.max(jnp.abs(H_ref))) > 0, name       # a curved Lagrangian
    for got, ref in ((H, H_ref), (Jc, Jc_ref), (Jg, Jg_ref), (c, c0), (g, g0),
                     (F, F_ref)):
        assert got.shape == ref.shape, name
        np.testing.assert_allclose(got, ref, rtol=1e-13, atol=1e-13, err_msg=name)


def test_violation_measures():
    """The merit's l1 measure and the convergence test's max measure, at z and from values."""
    _, ocp, p = _cases()[0]
    p = jax.tree.map(jnp.asarray, p)
    z = np.random.default_rng(5).uniform(-3, 3, ocp.num_variables)
    z[ocp.n:ocp.n + 2] = np.asarray(p["obstacle"])[:2]          # x_1 inside the ellipse
    z = jnp.asarray(z)
    x0 = jnp.zeros(ocp.n)
    c, g = np.asarray(fn.equalities(ocp, z, x0, p)), np.asarray(fn.inequalities(ocp, z, p))
    assert np.max(g) > 0 and np.max(np.abs(c)) > 0          # both parts count
    l1 = np.sum(np.abs(c)) + np.sum(np.maximum(g, 0.0))
    mx = max(np.max(np.abs(c)), np.max(g))
    np.testing.assert_allclose(float(fn.violation(ocp, z, x0, p)), l1, rtol=1e-14)
    np.testing.assert_allclose(float(fn.l1_violation(c, g)), l1, rtol=1e-14)
    np.testing.assert_allclose(float(fn.max_violation(ocp, z, x0, p)), mx, rtol=1e-14)
    np.testing.assert_allclose(float(fn.max_abs_violation(c, g)), mx, rtol=1e-14)
