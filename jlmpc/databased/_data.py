"""The stored data of the data-based policy (Section 10.1-10.2): states, inputs and realised
cost-to-go of closed-loop trajectories, as one flat list of samples, and the local selection
K^j(x) of (10.11): the K nearest stored states of each trajectory in the weighted norm D.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.memory import Memory, require_nonempty
from jlmpc.shapes import Arr, Bool, Float, Int


class PolicyData(NamedTuple):
    """K stored samples (10.3)-(10.5): states x [K, n] (x_k^j), inputs u [K, m] (u_k^j, the
    input applied at x_k^j; the terminal input of a trajectory is 0, Assumption 17), realised
    cost-to-go cost [K] (J_k^j of (10.7)) and mask [K] (valid samples; padding is False)."""

    x: Float[Arr, "K n"]
    u: Float[Arr, "K m"]
    cost: Float[Arr, " K"]
    mask: Bool[Arr, " K"]

    @property
    def size(self) -> int:
        return self.x.shape[0]


def policy_data(memory: Memory) -> PolicyData:
    """Every stored state of a Memory (its iterations = the trajectories j = 0..M), flat."""
    require_nonempty(memory, "policy_data")
    J, T = memory.capacity
    pts, vals, mask = memory.flat()
    return PolicyData(pts, memory.u.reshape(J * T, -1), jnp.where(mask, vals, 0.0), mask)


def _check_stack(where, states, inputs, cost, length, K):
    states = np.shape(states)
    if len(states) != 3:
        raise ValueError(f"{where}: argument 'states' must have shape (I, T, n), got {states}")
    I, T, n = states
    for name, v, shape in (("inputs", inputs, (I, T, None)), ("cost", cost, (I, T)),
                           ("length", length, (I,))):
        s = np.shape(v)
        if len(s) != len(shape) or any(a is not None and a != b for a, b in zip(shape, s)):
            raise ValueError(f"{where}: argument {name!r} must have shape "
                             f"{tuple('m' if a is None else a for a in shape)}, got {s}")
    if not isinstance(K, (int, np.integer)) or not 1 <= K <= T:
        raise ValueError(f"{where}: argument 'K' must be an int in [1, {T}], got {K!r}")


def local_data(x: Float[Arr, " n"], states: Float[Arr, "I T n"], inputs: Float[Arr, "I T m"],
               cost: Float[Arr, "I T"], length: Int[Arr, " I"], K: int,
               weight: Float[Arr, " n"]) -> PolicyData:
    """K^j(x) of (10.11): for each of the I stored trajectories, its K states nearest to x in
    ||.||_D^2 (D = diag(weight)) among its `length[j]` valid states; I K samples (a trajectory
    with fewer than K states is padded with masked samples). Ties in the D-norm are broken by
    the Euclidean distance at 1e-9 weight (as the racing safe set (9.5) does). Pure, jit and
    vmap over x; `local_data_host` is the NumPy twin for a host loop."""
    _check_stack("local_data", states, inputs, cost, length, K)
    states = jnp.asarray(states)
    I, T, n = states.shape
    diff = states - x[None, None]
    w = jnp.asarray(weight, states.dtype)
    d = (diff * diff) @ (w + 1e-9)                                                # [I, T]
    valid = jnp.arange(T)[None, :] < jnp.asarray(length)[:, None]
    _, idx = jax.lax.top_k(-jnp.where(valid, d, jnp.inf), K)                      # [I, K]
    take = lambda a: jnp.take_along_axis(jnp.asarray(a), idx, axis=1)             # noqa: E731
    mask = take(valid)
    pts = jnp.take_along_axis(states, idx[..., None], axis=1)
    us = jnp.take_along_axis(jnp.asarray(inputs), idx[..., None], axis=1)
    return PolicyData(jnp.where(mask[..., None], pts, 0.0).reshape(I * K, n),
                      jnp.where(mask[..., None], us, 0.0).reshape(I * K, -1),
                      jnp.where(mask, take(cost), 0.0).reshape(I * K), mask.reshape(I * K))


def local_indices_host(x, states, length, K: int, weight):
    """K^j(x) of (10.11) as indices: for each of the I stored trajectories (states [I, T, n],
    valid lengths [I]) its K states nearest to x in ||.||_D^2, nearest first. -> (flat
    indices into states.reshape(I * T, n) [I * K], mask [I * K]: False where a trajectory
    has fewer than K states)."""
    states = np.asarray(states)
    I, T, n = states.shape
    w = np.asarray(weight, np.float64) + 1e-9
    diff = states.reshape(I * T, n) - np.asarray(x)
    d = ((diff * diff) @ w).reshape(I, T)
    d[np.arange(T)[None, :] >= np.asarray(length)[:, None]] = np.inf
    idx = np.argpartition(d, K - 1, axis=1)[:, :K] if K < T else np.tile(np.arange(T), (I, 1))
    rows = np.arange(I)[:, None]
    idx = idx[rows, np.argsort(d[rows, idx], axis=1, kind="stable")]
    mask = (idx < np.asarray(length)[:, None]).reshape(I * K)
    return (idx + T * rows).reshape(I * K), mask


def local_data_host(x, states, inputs, cost, length, K: int, weight) -> PolicyData:
    """`local_data` in NumPy (the same selection; for per-step host loops, where a JAX
    dispatch would cost more than the selection)."""
    states = np.asarray(states)
    I, T, _ = states.shape
    flat, mask = local_indices_host(x, states, length, K, weight)
    take = lambda a: np.asarray(a).reshape(I * T, *np.shape(a)[2:])[flat]   # noqa: E731
    pts, us, c = take(states), take(inputs), take(cost)
    if not mask.all():
        pts, us, c = pts * mask[:, None], us * mask[:, None], c * mask
    return PolicyData(pts, us, c, mask)
