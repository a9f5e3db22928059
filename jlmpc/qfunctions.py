"""Q-functions built from stored iterations (Section 4.3).

- sampled Q^j (4.11): the least cost-to-go among stored states equal to x, +inf elsewhere;
- convex Q_c^j (4.14): the barycentric LP over all stored states;
- local Q_l^j (4.15): (4.11) restricted to a local safe set (4.9).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jlmpc.memory import Memory, require_nonempty
from jlmpc.safe_sets import LocalSafeSet
from jlmpc.solvers import INF, Status, solve_qp


def sampled_q(memory: Memory, x, tol: float = 1e-9):
    """(4.11): min J^i_t over stored x^i_t with |x^i_t - x|_inf <= tol; +inf if none."""
    require_nonempty(memory, "sampled_q")
    pts, vals, mask = memory.flat()
    close = (jnp.max(jnp.abs(pts - x[None]), axis=-1) <= tol) & mask
    return jnp.min(jnp.where(close, vals, jnp.inf))


def local_q(local: LocalSafeSet, x, tol: float = 1e-9):
    """(4.15): min cost-to-go over the local safe set's points equal to x; +inf if none."""
    close = (jnp.max(jnp.abs(local.points - x[None, None]), axis=-1) <= tol) & local.mask
    return jnp.min(jnp.where(close, local.values, jnp.inf))


class ConvexQ(NamedTuple):
    """Value of (4.14) at one point: `value` (+inf outside CS^j), the multipliers `lam` [K]
    (NaN where not solved) and the LP `status`."""

    value: jax.Array
    lam: jax.Array
    status: jax.Array


def barycentric_lp(points, values, mask, x):
    """The LP (4.14) in canonical form, over K stored points: variables lambda [K],
    `sum_k lam_k x_k = x`, `sum_k lam_k = 1`, `0 <= lam_k` (`= 0` where mask is False).

    Returns (P, q, A, l, u)."""
    K, n = points.shape
    dtype = points.dtype
    A = jnp.concatenate([points.T, jnp.ones((1, K), dtype), jnp.eye(K, dtype=dtype)])
    b = jnp.concatenate([x, jnp.ones((1,), dtype)])
    l = jnp.concatenate([b, jnp.zeros((K,), dtype)])
    u = jnp.concatenate([b, jnp.where(mask, INF, 0.0).astype(dtype)])
    q = jnp.where(mask, values, 0.0).astype(dtype)
    return jnp.zeros((K, K), dtype), q, A, l, u


def convex_q(memory: Memory, x, backend: str = "clarabel", settings=None) -> ConvexQ:
    """(4.14): Q_c^j(x) = min lam' J s.t. x = sum lam x_k, sum lam = 1, lam >= 0.

    x [n]. Solved by the solver bridge (default Clarabel, the accurate one); works under
    `jit` and `vmap` (the batch reaches the host once). `x` outside CS^j (4.8) gives
    value +inf and status PRIMAL_INFEASIBLE.
    """
    require_nonempty(memory, "convex_q")
    pts, vals, mask = memory.flat()
    res = solve_qp(*barycentric_lp(pts, vals, mask, x), backend=backend, settings=settings)
    solved = (res.status == int(Status.SOLVED)) | (res.status == int(Status.SOLVED_INACCURATE))
    value = jnp.where(solved, res.obj, jnp.inf)
    return ConvexQ(value, res.x, res.status)


def in_convex_safe_set(memory: Memory, x, backend: str = "clarabel"):
    """(4.8): True if x [n] is in the convex hull of the stored states."""
    return jnp.isfinite(convex_q(memory, x, backend=backend).value)


__all__ = ["ConvexQ", "barycentric_lp", "convex_q", "in_convex_safe_set", "local_q", "sampled_q"]
