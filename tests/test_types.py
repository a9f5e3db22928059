"""Core types: systems (linearisation by jacfwd), sets, costs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.costs import quadratic_cost
from jlmpc.sets import box, polytope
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


def test_box_and_polytope_agree():
    b = box([-1.0, -2.0], [1.0, 3.0])
    p = b.as_polytope()
    pts = jnp.asarray(np.random.default_rng(0).uniform(-4, 4, size=(200, 2)))
    np.testing.assert_array_equal(b.contains(pts), p.contains(pts))
    # infinite bounds drop their rows in H-form
    half = box([-1.0, -np.inf], [1.0, np.inf])
    assert half.as_polytope().H.shape == (2, 2)
    tri = polytope(np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]]), np.array([0.0, 0.0, 1.0]))
    assert bool(tri.contains(jnp.array([0.2, 0.2])))
    assert not bool(tri.contains(jnp.array([1.0, 1.0])))
    with pytest.raises(ValueError, match="'h' must have shape"):
        polytope(np.eye(2), np.ones(3))
    with pytest.raises(ValueError, match="finite"):
        polytope(np.eye(2), np.array([1.0, np.inf]))
    with pytest.raises(ValueError, match="'upper' must have shape"):
        box([0.0, 0.0], [1.0])


def test_quadratic_cost_value_and_checks():
    c = quadratic_cost(np.diag([1.0, 2.0]), 3.0, x_ref=[1.0, 0.0])
    assert float(c(jnp.array([2.0, 1.0]), jnp.array([1.0]))) == pytest.approx(1 + 2 + 3)
    assert float(c.terminal(jnp.array([1.0, 0.0]))) == 0.0
    with pytest.raises(ValueError, match="'x_ref' must have shape"):
        quadratic_cost(np.eye(2), 1.0, x_ref=[0.0])
    with pytest.raises(ValueError, match="symmetric"):
        quadratic_cost(np.array([[1.0, 1.0], [0.0, 1.0]]), 1.0)
