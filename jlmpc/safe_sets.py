"""Safe sets built from stored iterations (Section 4.2).

- sampled safe set SS^j (4.6): the stored states themselves;
- convex safe set CS^j = conv(SS^j) (4.8): membership by the barycentric LP;
- local safe set LS^j_l(x) (4.9): the K nearest stored states of each iteration l..j.

All functions take a `Memory` and evaluate on one point; use `jax.vmap` for batches.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.memory import Memory, require_nonempty
from jlmpc.shapes import Arr, Bool, Float, Int


def in_sampled_safe_set(memory: Memory, x, tol: float = 1e-9):
    """(4.6): True if x [n] equals a stored state (max-norm distance <= tol)."""
    require_nonempty(memory, "in_sampled_safe_set")
    pts, _, mask = memory.flat()
    close = jnp.max(jnp.abs(pts - x[None]), axis=-1) <= tol
    return jnp.any(close & mask)


class LocalSafeSet(NamedTuple):
    """(4.9): points [I, K, n], their cost-to-go [I, K], mask [I, K], and where they are stored
    (iteration [I], time [I, K]), for the I = j - l + 1 iterations used."""

    points: Float[Arr, "I K n"]
    values: Float[Arr, "I K"]
    mask: Bool[Arr, "I K"]
    iteration: Int[Arr, " I"]
    time: Int[Arr, "I K"]


def local_safe_set(memory: Memory, x, K: int, num_iterations: int, ord: int | float = 2,
                   weight=None) -> LocalSafeSet:
    """(4.9): the K nearest stored states to x [n] in each of the last `num_iterations` stored
    iterations (l = j - num_iterations + 1 ... j), nearest in the (weighted) `ord`-norm.

    `weight` [n] scales each coordinate before the norm (e.g. Chapter 9's D). Iterations with
    fewer than K states, or missing, have masked entries.
    """
    require_nonempty(memory, "local_safe_set")
    J, T = memory.capacity
    if not isinstance(K, int) or K < 1 or K > T:
        raise ValueError(f"local_safe_set: argument 'K' must be an int in [1, {T}], got {K!r}")
    if not isinstance(num_iterations, int) or not 1 <= num_iterations <= J:
        raise ValueError(f"local_safe_set: argument 'num_iterations' must be an int in "
                         f"[1, {J}], got {num_iterations!r}")
    return _local_safe_set(memory, x, K, num_iterations, ord, weight)


@partial(jax.jit, static_argnames=("K", "num_iterations", "ord"))
def _local_safe_set(memory, x, K, num_iterations, ord, weight) -> LocalSafeSet:
    J = memory.capacity[0]
    its = memory.count.astype(int) - num_iterations + jnp.arange(num_iterations)  # <0: masked
    valid_it = its >= 0
    its_c = jnp.clip(its, 0, J - 1)
    X = memory.x[its_c]                      # [I, T, n]
    diff = X - x[None, None]
    if weight is not None:
        diff = diff * jnp.broadcast_to(weight, diff.shape)
    d = jnp.linalg.norm(diff, ord=ord, axis=-1)  # [I, T]
    valid = memory.mask[its_c] & valid_it[:, None]
    d = jnp.where(valid, d, jnp.inf)
    _, t_idx = jax.lax.top_k(-d, K)          # [I, K], nearest first
    pts = jnp.take_along_axis(X, t_idx[..., None], axis=1)
    vals = jnp.take_along_axis(memory.cost_to_go[its_c], t_idx, axis=1)
    mask = jnp.take_along_axis(valid, t_idx, axis=1)
    return LocalSafeSet(pts, jnp.where(mask, vals, jnp.inf), mask, its_c, t_idx)


def lower_hull_indices(points, values, tol: float = 1e-9) -> np.ndarray:
    """Indices of the stored points that can carry weight in the barycentric LP (4.14).

    The convex Q-function is the lower convex envelope of the lifted points (x_i, J_i), so
    only vertices of its lower facets matter; dropping the others changes neither CS^j (4.8)
    nor Q_c^j (4.14), up to qhull's precision: points whose lifted distance to a facet is
    below about 1e-12 of the data's extent may be merged away (seen: Q_c changed by 5e-9 on
    data of extent 800). Host-side (qhull through scipy); falls back to all points when the
    lifted points are degenerate (fewer than n + 2, or flat).
    """
    from scipy.spatial import ConvexHull, QhullError

    P = np.asarray(points, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    n = P.shape[1]
    every = np.arange(P.shape[0])
    if P.shape[0] < n + 2:
        return every
    lifted = np.column_stack([P, v])
    scale = np.maximum(np.ptp(lifted, axis=0), 1e-12)
    try:
        hull = ConvexHull(lifted / scale)
    except (QhullError, ValueError):
        return every
    lower = hull.equations[:, n] < -tol       # outward normal points down: a lower facet
    keep = np.unique(hull.simplices[lower].ravel())
    return keep if keep.size else every
