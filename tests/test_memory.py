"""The fixed-shape Memory (4.3) and its cost-to-go (4.10)."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.costs import quadratic_cost
from jlmpc.memory import add_iteration, empty_memory
from tests.helpers import random_memory

COST = quadratic_cost(np.eye(2), np.eye(1))


def brute_cost_to_go(x, u):
    L = x.shape[0]
    h = [x[t] @ x[t] + (u[t] @ u[t] if t < L - 1 else 0.0) for t in range(L)]
    return np.array([sum(h[t:]) for t in range(L)])


def test_cost_to_go_matches_definition():
    mem, trajs = random_memory()
    for j, (x, u) in enumerate(trajs):
        L = x.shape[0]
        np.testing.assert_allclose(mem.cost_to_go[j, :L], brute_cost_to_go(x, u), rtol=1e-12)
        assert np.isinf(np.asarray(mem.cost_to_go[j, L:])).all()
        assert int(mem.length[j]) == L
    assert int(mem.count) == len(trajs)
    np.testing.assert_allclose(mem.iteration_cost()[: len(trajs)],
                               [brute_cost_to_go(x, u)[0] for x, u in trajs])


def test_memory_keeps_shape_and_rejects_bad_input():
    mem, _ = random_memory(iterations=1, steps=6)
    shapes = jax.tree_util.tree_map(jnp.shape, mem)
    mem2 = add_iteration(mem, COST, np.zeros((3, 2)), np.zeros((2, 1)))
    assert jax.tree_util.tree_map(jnp.shape, mem2) == shapes
    with pytest.raises(ValueError, match="'x' must have shape"):
        add_iteration(mem, COST, np.zeros((3, 3)), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="'u' must have shape"):
        add_iteration(mem, COST, np.zeros((3, 2)), np.zeros((3, 1)))
    with pytest.raises(ValueError, match="at most 6"):
        add_iteration(mem, COST, np.zeros((7, 2)), np.zeros((6, 1)))
    with pytest.raises(ValueError, match="finite"):
        add_iteration(mem, COST, np.full((3, 2), np.nan), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="full"):
        add_iteration(mem2, COST, np.zeros((2, 2)), np.zeros((1, 1)))
    with pytest.raises(ValueError, match="'steps'"):
        empty_memory(2, 0, 2, 1)


def test_a_callable_stage_cost_is_compiled_once_and_equals_the_definition():
    from jlmpc.memory import _compiled_cost_to_go

    def cost(x, u):                      # a plain function: the compiled, cached path
        return x @ x + u @ u

    rng = np.random.default_rng(3)
    mem = empty_memory(3, 8, 2, 1)
    trajs = [(rng.normal(size=(L, 2)), rng.normal(size=(L - 1, 1))) for L in (5, 8, 3)]
    before = _compiled_cost_to_go.cache_info()
    for x, u in trajs:
        mem = add_iteration(mem, cost, x, u)
    after = _compiled_cost_to_go.cache_info()
    assert after.misses == before.misses + 1 and after.hits == before.hits + 2
    for j, (x, u) in enumerate(trajs):
        L = len(x)
        np.testing.assert_allclose(mem.cost_to_go[j, :L], brute_cost_to_go(x, u), rtol=1e-12)
        assert np.isinf(np.asarray(mem.cost_to_go[j, L:])).all()
    # the pytree cost (QuadraticCost) gives the same memory
    ref = empty_memory(3, 8, 2, 1)
    for x, u in trajs:
        ref = add_iteration(ref, COST, x, u)
    for a, b in zip(jax.tree.leaves(mem), jax.tree.leaves(ref)):
        np.testing.assert_allclose(a, b, rtol=1e-12)
