"""Disturbance samplers, disturbed closed loops (batched, sharded) and Monte Carlo stats."""

import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rollouts.disturbances import (
    box_uniform,
    box_vertices,
    polytope_uniform,
    truncated_gaussian,
    vertex_sampler,
)
from rollouts.monte_carlo import proportion, summary
from rollouts.stochastic import batch_rollouts, rollout_disturbed

A = jnp.array([[1.0, 1.0], [0.0, 1.0]])
B = jnp.array([[0.0], [1.0]])
K = jnp.array([[-0.42, -1.24]])


def dyn(x, u):
    return A @ x + B @ u


def pol(x):
    return jnp.clip(K @ x, -1.0, 1.0), jnp.abs(x).max()


def goal(x):
    return jnp.abs(x).max() <= 0.5


def test_samplers_respect_their_sets_and_keys():
    key = jax.random.PRNGKey(0)
    w = box_uniform(key, [-0.1, -0.2], [0.1, 0.2], (4000,))
    assert w.shape == (4000, 2)
    assert bool(jnp.all(jnp.abs(w) <= jnp.array([0.1, 0.2])[None, :]))
    np.testing.assert_allclose(np.asarray(w).mean(0), 0.0, atol=0.01)
    np.testing.assert_array_equal(w, box_uniform(key, [-0.1, -0.2], [0.1, 0.2], (4000,)))
    assert not np.array_equal(w, box_uniform(jax.random.PRNGKey(1), [-0.1, -0.2], [0.1, 0.2],
                                             (4000,)))
    V = box_vertices([-0.1, -0.1], [0.1, 0.1])
    assert V.shape == (4, 2)
    s = vertex_sampler(key, V, (100, 3))
    assert s.shape == (100, 3, 2) and bool(jnp.all(jnp.abs(s) == 0.1))
    g = truncated_gaussian(key, [-0.1, -0.1], [0.1, 0.1], 0.05, (2000,))
    assert bool(jnp.all(jnp.abs(g) <= 0.1)) and float(jnp.std(g)) < 0.05
    with pytest.raises(ValueError, match="'lower'"):
        box_uniform(key, [0.1], [-0.1])


def test_polytope_uniform_is_inside_and_centred():
    V = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    s, fallback = polytope_uniform(jax.random.PRNGKey(2), V, (3000,))
    s = np.asarray(s)
    assert np.all(s >= -1e-12) and np.all(s.sum(1) <= 1 + 1e-12)
    np.testing.assert_allclose(s.mean(0), [1 / 3, 1 / 3], atol=0.02)
    assert float(np.mean(np.asarray(fallback))) < 0.1


def test_disturbed_rollout_equals_python_loop():
    w = box_uniform(jax.random.PRNGKey(3), [-0.1, -0.1], [0.1, 0.1], (30,))
    x0 = jnp.array([-4.0, 1.0])
    r = rollout_disturbed(dyn, pol, x0, w, goal)
    x, done = np.asarray(x0), False
    for t in range(30):
        np.testing.assert_allclose(r.x[t], x, atol=1e-12)
        u = np.clip(np.asarray(K) @ x, -1, 1)
        x = np.asarray(A) @ x + np.asarray(B) @ u + np.asarray(w[t])
        done = done or np.abs(x).max() <= 0.5
        assert bool(r.done[t + 1]) == done


def test_batched_rollouts_equal_single_ones():
    ws = box_uniform(jax.random.PRNGKey(4), [-0.1, -0.1], [0.1, 0.1], (16, 25))
    x0s = jnp.asarray(np.random.default_rng(0).uniform(-3, 3, size=(16, 2)))
    rb = batch_rollouts(dyn, pol, x0s, ws, goal)
    for i in range(0, 16, 5):
        ri = rollout_disturbed(dyn, pol, x0s[i], ws[i], goal)
        np.testing.assert_allclose(rb.x[i], ri.x, atol=1e-12)
        np.testing.assert_array_equal(rb.done[i], ri.done)


def test_sharded_run_equals_unsharded():
    code = textwrap.dedent("""
        import os
        os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
        import jax, jax.numpy as jnp, numpy as np
        jax.config.update("jax_enable_x64", True)
        assert jax.device_count() == 4, jax.devices()
        from rollouts.disturbances import box_uniform
        from rollouts.stochastic import batch_rollouts
        A = jnp.array([[1.0, 1.0], [0.0, 1.0]]); B = jnp.array([[0.0], [1.0]])
        K = jnp.array([[-0.42, -1.24]])
        dyn = lambda x, u: A @ x + B @ u
        pol = lambda x: (jnp.clip(K @ x, -1.0, 1.0), x[0])
        ws = box_uniform(jax.random.PRNGKey(5), [-0.1, -0.1], [0.1, 0.1], (64, 20))
        a = batch_rollouts(dyn, pol, jnp.array([-3.0, 1.0]), ws, shard=True)
        b = batch_rollouts(dyn, pol, jnp.array([-3.0, 1.0]), ws, shard=False)
        assert len(a.x.sharding.device_set) == 4
        np.testing.assert_allclose(np.asarray(a.x), np.asarray(b.x), rtol=0, atol=1e-13)
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr[-2000:]


def test_proportion_interval_covers_the_truth():
    rng = np.random.default_rng(6)
    covered = 0
    for _ in range(200):
        p = proportion(rng.random(1000) < 0.036)
        covered += p.low <= 0.036 <= p.high
    assert covered >= 180            # nominal 95%
    zero = proportion(np.zeros(100, bool))
    assert zero.estimate == 0 and zero.low == 0 and 0 < zero.high < 0.05
    s = summary(rng.normal(2.0, 1.0, 400))
    assert s.low < 2.0 < s.high and s.count == 400
    with pytest.raises(ValueError, match="empty"):
        proportion([])
