"""Linear and nonlinear systems (4.1): linearisation, pytrees, disturbances."""

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.systems import NonlinearSystem, linear_system


def dubins(x, u):
    """A discrete-time unicycle, x = [X, Y, v, theta], u = [a, omega], dt = 0.1."""
    dt = 0.1
    return x + dt * jnp.array([x[2] * jnp.cos(x[3]), x[2] * jnp.sin(x[3]), u[0], u[1]])


def test_nonlinear_linearisation_matches_finite_differences():
    sys_ = NonlinearSystem(dubins, n=4, m=2)
    x = jnp.array([1.0, -2.0, 0.7, 0.3])
    u = jnp.array([0.2, -0.1])
    A, B, c = sys_.linearize(x, u)
    eps = 1e-6
    for i in range(4):
        e = jnp.zeros(4).at[i].set(eps)
        fd = (dubins(x + e, u) - dubins(x - e, u)) / (2 * eps)
        np.testing.assert_allclose(A[:, i], fd, atol=1e-8)
    for i in range(2):
        e = jnp.zeros(2).at[i].set(eps)
        fd = (dubins(x, u + e) - dubins(x, u - e)) / (2 * eps)
        np.testing.assert_allclose(B[:, i], fd, atol=1e-8)
    # exact at the linearisation point, second order away from it
    np.testing.assert_allclose(A @ x + B @ u + c, dubins(x, u), atol=1e-12)
    errs = []
    for h in (1e-1, 5e-2):
        dx, du = h * jnp.array([1.0, 1.0, 1.0, 1.0]), h * jnp.array([1.0, 1.0])
        errs.append(float(jnp.abs(A @ (x + dx) + B @ (u + du) + c - dubins(x + dx, u + du)).max()))
    assert errs[1] < errs[0] / 3.5          # ~4x: quadratic remainder


def test_nonlinear_system_is_a_pytree_with_static_function():
    sys_ = NonlinearSystem(dubins, n=4, m=2)
    leaves = jax.tree_util.tree_leaves(sys_)
    assert leaves == []
    f = jax.jit(lambda s, x, u: s.step(x, u))
    np.testing.assert_allclose(f(sys_, jnp.ones(4), jnp.ones(2)), dubins(jnp.ones(4), jnp.ones(2)))


def test_linear_system_step_with_disturbance():
    s = linear_system(np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]]))
    x, u, w = jnp.array([1.0, 2.0]), jnp.array([0.5]), jnp.array([0.1, -0.1])
    np.testing.assert_allclose(s.step(x, u, w), [3.1, 2.4])
    A, B, c = s.linearize(x, u)
    assert (A == s.A).all() and (c == 0).all()
