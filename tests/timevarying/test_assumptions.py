"""The sampling check of Assumption 6 (Appendix 5.7.2) and the check of Assumption 4 (5.7.1)."""

import jax.numpy as jnp
import numpy as np

from jlmpc.timevarying import MinTimeProblem, point_goal
from jlmpc.timevarying.assumptions import check_assumption4_double_integrator, sample_assumption6


def _simulate(f, x0, u):
    x = [np.asarray(x0, float)]
    for uk in u:
        x.append(np.asarray(f(jnp.asarray(x[-1]), jnp.asarray(uk))))
    return np.array(x)


def test_linear_system_always_satisfies_assumption6():
    A = jnp.array([[1.0, 0.3], [0.0, 1.0]])
    B = jnp.array([[0.05], [0.3]])
    p = MinTimeProblem(f=lambda x, u: A @ x + B @ u, n=2, m=1, u_lo=(-1.0,), u_hi=(1.0,),
                       x_lo=(-np.inf, -np.inf), x_hi=(np.inf, np.inf),
                       goal=point_goal(jnp.zeros(2)), x_start=(3.0, -1.0))
    u = np.random.default_rng(0).uniform(-1, 1, (25, 1))
    x = _simulate(p.f, p.x_start, u)
    r = sample_assumption6(p, x, u, samples=5000, seed=1, include_last=False)
    assert r.fraction == 1.0
    assert r.samples.shape == (5000, 2) and np.all(np.abs(r.u) <= 1.0)


def test_a_strictly_convex_map_violates_assumption6():
    # x0+ = x0^2 - 1 + 0.01 u (strictly convex, the input too weak), x1+ = 0.5 x0 + 0.3 x1:
    # the successor of a convex combination lies below the chord of the successors
    def f(x, u):
        return jnp.stack([x[0] ** 2 - 1.0 + 0.01 * u[0], 0.5 * x[0] + 0.3 * x[1]])

    p = MinTimeProblem(f=f, n=2, m=1, u_lo=(-1.0,), u_hi=(1.0,), x_lo=(-np.inf,) * 2,
                       x_hi=(np.inf,) * 2, goal=point_goal(jnp.zeros(2)), x_start=(0.3, 0.2))
    u = np.random.default_rng(2).uniform(-1, 1, (30, 1))
    x = _simulate(f, p.x_start, u)
    r = sample_assumption6(p, x, u, samples=4000, seed=3, include_last=False)
    assert r.fraction < 0.5
    assert np.all(r.residual[~r.holds] > 1e-8)


def test_assumption4_closed_form_for_the_double_integrator():
    r = check_assumption4_double_integrator(samples=20000, seed=4)
    assert r.max_dynamics_error < 1e-12          # a* reproduces the combination exactly
    assert r.fraction_in_U == 1.0                # and is admissible: Theorem 10 applies
    assert r.fraction_in_conv_u_and_0 == 1.0
    assert r.fraction_in_conv_u < 1.0            # the appendix's [min a_k, max a_k] fails
