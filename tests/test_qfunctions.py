"""The convex Q-function (4.14) against an enumeration of simplices."""


import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.costs import quadratic_cost
from jlmpc.qfunctions import convex_q, in_convex_safe_set
from jlmpc.solvers import Status
from tests.helpers import random_memory

COST = quadratic_cost(np.eye(2), np.eye(1))


def brute_cost_to_go(x, u):
    L = x.shape[0]
    h = [x[t] @ x[t] + (u[t] @ u[t] if t < L - 1 else 0.0) for t in range(L)]
    return np.array([sum(h[t:]) for t in range(L)])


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
