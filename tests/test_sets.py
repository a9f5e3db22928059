"""Box and polytope constraint sets (4.2)."""

import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.sets import box, polytope


def dubins(x, u):
    """A discrete-time unicycle, x = [X, Y, v, theta], u = [a, omega], dt = 0.1."""
    dt = 0.1
    return x + dt * jnp.array([x[2] * jnp.cos(x[3]), x[2] * jnp.sin(x[3]), u[0], u[1]])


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
