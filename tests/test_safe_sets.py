"""Safe sets (4.6), (4.8), (4.9) and the sampled Q (4.11) against brute force; the lower-hull
pruning of the terminal block."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.costs import quadratic_cost
from jlmpc.memory import add_iteration, empty_memory
from jlmpc.qfunctions import convex_q, local_q, sampled_q
from jlmpc.safe_sets import in_sampled_safe_set, local_safe_set, lower_hull_indices
from jlmpc.terminals import terminal_hull
from tests.helpers import random_memory

COST = quadratic_cost(np.eye(2), np.eye(1))


def brute_cost_to_go(x, u):
    L = x.shape[0]
    h = [x[t] @ x[t] + (u[t] @ u[t] if t < L - 1 else 0.0) for t in range(L)]
    return np.array([sum(h[t:]) for t in range(L)])


def test_empty_safe_set_is_an_error():
    mem = empty_memory(2, 5, 2, 1)
    for fn in (lambda: in_sampled_safe_set(mem, jnp.zeros(2)),
               lambda: sampled_q(mem, jnp.zeros(2)),
               lambda: convex_q(mem, jnp.zeros(2)),
               lambda: local_safe_set(mem, jnp.zeros(2), 2, 1),
               lambda: terminal_hull(mem)):
        with pytest.raises(ValueError, match="safe set is empty"):
            fn()


def test_sampled_safe_set_and_q_against_brute_force():
    mem, trajs = random_memory(seed=1)
    # make one state appear twice, with different costs-to-go: (4.11) takes the minimum
    x_dup = trajs[0][0][1]
    mem = add_iteration(mem, COST, np.stack([x_dup, np.zeros(2)]), np.zeros((1, 1)))
    pts = np.concatenate([x for x, _ in trajs] + [np.stack([x_dup, np.zeros(2)])])
    ctg = np.concatenate([brute_cost_to_go(x, u) for x, u in trajs]
                         + [brute_cost_to_go(np.stack([x_dup, np.zeros(2)]), np.zeros((1, 1)))])
    queries = np.concatenate([pts, pts + 1e-3])
    member = jax.vmap(lambda x: in_sampled_safe_set(mem, x))(jnp.asarray(queries))
    values = jax.vmap(lambda x: sampled_q(mem, x))(jnp.asarray(queries))
    for k, x in enumerate(queries):
        same = np.all(np.abs(pts - x) <= 1e-9, axis=1)
        assert bool(member[k]) == same.any()
        expect = ctg[same].min() if same.any() else np.inf
        assert float(values[k]) == pytest.approx(expect)


def test_local_safe_set_against_brute_force():
    mem, trajs = random_memory(seed=4, iterations=3, steps=12)
    x = jnp.array([0.3, -0.2])
    K = 3
    for num in (1, 2, 3):
        ls = local_safe_set(mem, x, K, num)
        for i, j in enumerate(range(len(trajs) - num, len(trajs))):
            X, U = trajs[j]
            d = np.linalg.norm(X - np.asarray(x), axis=1)
            want = np.argsort(d, kind="stable")[:K]
            np.testing.assert_array_equal(np.sort(np.asarray(ls.time[i])), np.sort(want))
            np.testing.assert_allclose(ls.points[i], X[np.asarray(ls.time[i])])
            assert int(ls.iteration[i]) == j
        # local Q (4.15): the stored values of exactly-matching points
        p = ls.points[0, 0]
        assert float(local_q(ls, p)) == pytest.approx(float(ls.values[0, 0]))
        assert np.isinf(float(local_q(ls, p + 10.0)))
    # fewer states than K in an iteration: masked entries, never selected as valid
    short = add_iteration(empty_memory(2, 12, 2, 1), COST, np.zeros((2, 2)), np.zeros((1, 1)))
    ls = local_safe_set(short, x, 4, 2)
    assert int(np.asarray(ls.mask).sum()) == 2
    with pytest.raises(ValueError, match="'K'"):
        local_safe_set(mem, x, 0, 1)
    with pytest.raises(ValueError, match="'num_iterations'"):
        local_safe_set(mem, x, 2, 9)


def test_vmap_of_local_safe_set_equals_loop():
    mem, _ = random_memory(seed=5)
    xs = jnp.asarray(np.random.default_rng(0).normal(size=(7, 2)))
    batched = jax.vmap(lambda x: local_safe_set(mem, x, 3, 2))(xs)
    for k in range(xs.shape[0]):
        single = local_safe_set(mem, xs[k], 3, 2)
        np.testing.assert_array_equal(batched.time[k], single.time)
        np.testing.assert_allclose(batched.points[k], single.points)


def test_lower_hull_pruning_keeps_the_convex_q():
    mem, _ = random_memory(seed=3, iterations=3, steps=12)
    pts, vals, mask = (np.asarray(a) for a in mem.flat())
    P, V = pts[mask], vals[mask]
    keep = lower_hull_indices(P, V)
    assert keep.size < P.shape[0]
    rng = np.random.default_rng(1)
    lo, hi = P.min(0), P.max(0)
    pruned = empty_memory(1, keep.size, 2, 1)
    pruned = pruned._replace(x=pruned.x.at[0].set(P[keep]),
                             cost_to_go=pruned.cost_to_go.at[0].set(V[keep]),
                             length=pruned.length.at[0].set(keep.size), count=jnp.int32(1))
    for x in rng.uniform(lo, hi, size=(15, 2)):
        a = convex_q(mem, jnp.asarray(x)).value
        b = convex_q(pruned, jnp.asarray(x)).value
        assert float(a) == pytest.approx(float(b), rel=1e-8, abs=1e-8)
