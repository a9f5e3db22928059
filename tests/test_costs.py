"""The quadratic stage cost (4.5a)."""

import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.costs import quadratic_cost


def dubins(x, u):
    """A discrete-time unicycle, x = [X, Y, v, theta], u = [a, omega], dt = 0.1."""
    dt = 0.1
    return x + dt * jnp.array([x[2] * jnp.cos(x[3]), x[2] * jnp.sin(x[3]), u[0], u[1]])


def test_quadratic_cost_value_and_checks():
    c = quadratic_cost(np.diag([1.0, 2.0]), 3.0, x_ref=[1.0, 0.0])
    assert float(c(jnp.array([2.0, 1.0]), jnp.array([1.0]))) == pytest.approx(1 + 2 + 3)
    assert float(c.terminal(jnp.array([1.0, 0.0]))) == 0.0
    with pytest.raises(ValueError, match="'x_ref' must have shape"):
        quadratic_cost(np.eye(2), 1.0, x_ref=[0.0])
    with pytest.raises(ValueError, match="symmetric"):
        quadratic_cost(np.array([[1.0, 1.0], [0.0, 1.0]]), 1.0)
