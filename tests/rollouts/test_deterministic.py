"""Deterministic lax.scan closed loops against a Python loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rollouts.deterministic import rollout, trajectory_cost

A = jnp.array([[1.0, 1.0], [0.0, 1.0]])
B = jnp.array([[0.0], [1.0]])
K = jnp.array([[0.4, 1.1]])


def dynamics(x, u):
    return A @ x + B @ u


def policy(x):
    return -K @ x, jnp.linalg.norm(x)


def goal(x):
    return x @ x <= 1e-6


def test_rollout_equals_python_loop():
    x0 = jnp.array([-5.0, 1.0])
    r = rollout(dynamics, policy, x0, 60, goal)
    x, done = np.asarray(x0), bool(goal(x0))
    for t in range(60):
        np.testing.assert_allclose(r.x[t], x, atol=1e-12)
        assert bool(r.done[t]) == done
        u = np.zeros(1) if done else -np.asarray(K) @ x
        np.testing.assert_allclose(r.u[t], u, atol=1e-12)
        x = x if done else np.asarray(A) @ x + np.asarray(B) @ u
        done = done or bool(x @ x <= 1e-6)
    assert bool(r.done[-1])
    # the cost sums stage costs until the goal, plus the stage cost at the goal state
    h = lambda x, u: x @ x + u @ u  # noqa: E731
    first = int(np.argmax(np.asarray(r.done)))
    want = sum(float(h(r.x[t], r.u[t])) for t in range(first)) + float(r.x[first] @ r.x[first])
    assert float(trajectory_cost(h, r)) == pytest.approx(want, rel=1e-12)


def test_vmap_over_initial_states_equals_loop_and_does_not_recompile():
    traces = []

    @jax.jit
    def run(x0):
        traces.append(1)
        return rollout(dynamics, policy, x0, 40, goal).x

    x0s = jnp.asarray(np.random.default_rng(0).normal(size=(5, 2)))
    batched = jax.vmap(run)(x0s)
    for k in range(5):
        np.testing.assert_allclose(batched[k], run(x0s[k]), atol=1e-12)
    run(x0s[0] + 1.0)
    assert len(traces) == 1      # vmap batches the one trace; new numbers reuse it


def test_rollout_rejects_bad_steps():
    with pytest.raises(ValueError, match="'steps'"):
        rollout(dynamics, policy, jnp.zeros(2), 0)
