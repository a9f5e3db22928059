"""Memory (4.10), safe sets (4.6), (4.8), (4.9) and Q-functions (4.11), (4.14), (4.15)
against brute-force definitions."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.costs import quadratic_cost
from jlmpc.memory import add_iteration, empty_memory
from jlmpc.terminals import terminal_hull
from jlmpc.qfunctions import convex_q, in_convex_safe_set, local_q, sampled_q
from jlmpc.safe_sets import in_sampled_safe_set, local_safe_set, lower_hull_indices
from jlmpc.solvers import Status

COST = quadratic_cost(np.eye(2), np.eye(1))


def random_memory(seed=0, iterations=3, steps=12):
    rng = np.random.default_rng(seed)
    mem = empty_memory(iterations + 1, steps, 2, 1)
    trajs = []
    for _ in range(iterations):
        L = int(rng.integers(4, steps + 1))
        x = rng.normal(size=(L, 2)) * 3
        u = rng.normal(size=(L - 1, 1))
        mem = add_iteration(mem, COST, x, u)
        trajs.append((x, u))
    return mem, trajs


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


def brute_convex_q(points, values, x):
    """(4.14) by enumerating every simplex of n+1 stored points (Caratheodory)."""
    best = np.inf
    n = points.shape[1]
    for idx in itertools.combinations(range(len(points)), n + 1):
        M = np.vstack([points[list(idx)].T, np.ones(n + 1)])
        if abs(np.linalg.det(M)) < 1e-12:
            continue
        lam = np.linalg.solve(M, np.append(x, 1.0))
        if (lam >= -1e-12).all():
            best = min(best, lam @ values[list(idx)])
    return best


def test_convex_q_against_simplex_enumeration():
    mem, trajs = random_memory(seed=2, iterations=2, steps=5)
    pts = np.concatenate([x for x, _ in trajs])
    vals = np.concatenate([brute_cost_to_go(x, u) for x, u in trajs])
    rng = np.random.default_rng(0)
    queries = np.concatenate([rng.uniform(pts.min(0), pts.max(0), size=(12, 2)),
                              pts[:3], [[100.0, 100.0]]])
    res = jax.vmap(lambda x: convex_q(mem, x))(jnp.asarray(queries))
    for k, x in enumerate(queries):
        expect = brute_convex_q(pts, vals, x)
        if np.isinf(expect):
            assert np.isinf(float(res.value[k]))
            assert int(res.status[k]) == Status.PRIMAL_INFEASIBLE
            assert not bool(in_convex_safe_set(mem, jnp.asarray(x)))
        else:
            assert float(res.value[k]) == pytest.approx(expect, rel=1e-7, abs=1e-7)
            lam = np.asarray(res.lam[k])
            P, _, M = (np.asarray(a) for a in mem.flat())
            np.testing.assert_allclose(lam[M] @ P[M], x, atol=1e-7)
            assert abs(lam.sum() - 1) < 1e-7 and lam.min() > -1e-8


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
