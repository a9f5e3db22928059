"""Local convex safe set and local convex Q-function in s (9.5)-(9.7), Section 9.2.

Each stored iteration i is one lap's closed loop *continued into the next lap* (Section
9.4: "each iteration collects the data of two consecutive laps"), in the lap's own
curvilinear coordinates: s runs from 0 past the finish line L, and the cost-to-go is the
signed number of steps to the finish line, J_t = T^i - t (negative after it). With that,
N + J(x_N) is the time to the finish line of any plan, before or after the line.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class LocalConvexSafeSet(NamedTuple):
    """The K nearest stored states of each of I iterations (M = I K columns).

    points [M, n]: the matrix D_l^j(x) of (9.6), one column per row here; successors [M, n]:
    S_l^j(x) (the stored states one step later); values [M]: J_l^j(x) of (9.7);
    mask [M]: valid columns (an iteration with fewer than K candidates is padded);
    iteration [M], time [M]: where each point is stored.
    """

    points: jax.Array
    successors: jax.Array
    values: jax.Array
    mask: jax.Array
    iteration: jax.Array
    time: jax.Array


def local_convex_safe_set(x, states, cost_to_go, length, K: int, weight) -> LocalConvexSafeSet:
    """(9.5)-(9.7): K nearest neighbours of x in the weighted norm ||.||_D of each iteration.

    x: [n] the centre (z_t of (9.10)); states: [I, T, n] stored iterations (padded);
    cost_to_go: [I, T] the signed steps to the finish line J_t = T^i - t; length: [I] valid
    states per iteration; K: static int (<= T); weight: [n] the diagonal of D
    (Table 9.1: (0,0,0,0,1,0), nearest in s). Only states with a stored successor
    (t < length - 1) are candidates, so that S (9.10) exists. Ties in the D-norm are broken
    by the full Euclidean distance at 1e-9 weight (a choice; the thesis leaves it open).
    """
    states = jnp.asarray(states)
    I, T, n = states.shape
    if not isinstance(K, int) or not 1 <= K <= T:
        raise ValueError(f"local_convex_safe_set: argument 'K' must be an int in [1, {T}], "
                         f"got {K!r}")
    w = jnp.asarray(weight, states.dtype)
    diff = states - x[None, None]
    d = jnp.sum((diff * w[None, None]) ** 2, axis=-1) + 1e-9 * jnp.sum(diff ** 2, axis=-1)  # [I, T]
    t = jnp.arange(T)
    valid = t[None, :] < (jnp.asarray(length)[:, None] - 1).astype(int)
    d = jnp.where(valid, d, jnp.inf)
    _, idx = jax.lax.top_k(-d, K)                                   # [I, K]
    idx = jnp.sort(idx, axis=-1)  # time order: consecutive steps' sets overlap column-wise,
    #                               so the solver's warm start stays meaningful
    pts = jnp.take_along_axis(states, idx[..., None], axis=1)
    succ = jnp.take_along_axis(states, jnp.minimum(idx + 1, T - 1)[..., None], axis=1)
    vals = jnp.take_along_axis(jnp.asarray(cost_to_go, states.dtype), idx, axis=1)
    mask = jnp.take_along_axis(valid, idx, axis=1)
    it = jnp.broadcast_to(jnp.arange(I)[:, None], (I, K))
    return LocalConvexSafeSet(
        points=jnp.where(mask[..., None], pts, 0.0).reshape(I * K, n),
        successors=jnp.where(mask[..., None], succ, 0.0).reshape(I * K, n),
        values=jnp.where(mask, vals, 0.0).reshape(I * K),
        mask=mask.reshape(I * K), iteration=it.reshape(I * K), time=idx.reshape(I * K))


def local_q_value(safe_set: LocalConvexSafeSet, lam):
    """Q_l^j(x_bar, x) of (9.7) at a given feasible multiplier lam [M]: J lam (the LP's
    objective; the minimum over lam is taken inside the LMPC QP)."""
    return jnp.sum(jnp.where(safe_set.mask, safe_set.values * lam, 0.0))
