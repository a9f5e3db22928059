"""Stored iterations ("memory"): fixed-shape padded arrays with a validity mask.

Iteration j's closed loop (4.3) is stored as states x[j, :length[j]], inputs
u[j, :length[j]] (the input applied at each state; at the last state, the rest input u_ref)
and the realised cost-to-go (4.10) of every stored state. Adding an iteration returns a new
value; shapes never change, so a Memory can be a `jit` argument or a `lax.scan` carry.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc._checks import check_finite, check_shape
from jlmpc.shapes import Arr, Float, Int


class Memory(NamedTuple):
    """x [J, T, n], u [J, T, m], cost_to_go [J, T], length [J] (valid states per slot; 0 for
    an empty slot), count [] (iterations stored). J and T are the capacities."""

    x: Float[Arr, "J T n"]
    u: Float[Arr, "J T m"]
    cost_to_go: Float[Arr, "J T"]
    length: Int[Arr, " J"]
    count: Int[Arr, ""]

    @property
    def capacity(self) -> tuple[int, int]:
        return self.x.shape[0], self.x.shape[1]

    @property
    def mask(self) -> jax.Array:
        """[J, T] bool: which entries hold stored states."""
        return jnp.arange(self.x.shape[1])[None, :] < self.length[:, None].astype(int)

    def iteration_cost(self) -> jax.Array:
        """[J]: J^j_{0->inf}(x_S), the cost-to-go of each stored iteration's first state."""
        return jnp.where(self.length > 0, self.cost_to_go[:, 0], jnp.inf)

    def flat(self):
        """(points [J*T, n], values [J*T], mask [J*T]): every slot as one list of samples."""
        J, T = self.capacity
        return (self.x.reshape(J * T, -1), self.cost_to_go.reshape(J * T),
                self.mask.reshape(J * T))


def empty_memory(iterations: int, steps: int, n: int, m: int, dtype=None) -> Memory:
    """A Memory with room for `iterations` trajectories of up to `steps` states."""
    for name, v in (("iterations", iterations), ("steps", steps), ("n", n), ("m", m)):
        if not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"empty_memory: argument {name!r} must be a positive int, got {v!r}")
    dtype = dtype or jax.dtypes.canonicalize_dtype(np.float64)
    # built on the host and transferred: jnp.zeros would compile one fill per shape
    return Memory(*jax.device_put((
        np.zeros((iterations, steps, n), dtype), np.zeros((iterations, steps, m), dtype),
        np.full((iterations, steps), np.inf, dtype), np.zeros((iterations,), np.int32),
        np.zeros((), np.int32))))


def cost_to_go(stage_cost: Callable, x, u, length):
    """(4.10): J_t = sum_{k >= t} h(x_k, u_k) over the valid part (t < length) of one
    trajectory; x [T, n], u [T, m] with u[length-1] the rest input. Invalid entries are inf."""
    T = x.shape[0]
    valid = jnp.arange(T) < jnp.asarray(length).astype(int)
    h = jax.vmap(stage_cost)(x, u)
    h = jnp.where(valid, h, 0.0)
    ctg = jnp.cumsum(h[::-1])[::-1]
    return jnp.where(valid, ctg, jnp.inf)


def add_iteration(memory: Memory, stage_cost: Callable, x, u, u_rest=None) -> Memory:
    """Stores one closed-loop trajectory: x [L, n] states x_0..x_{L-1}, u [L-1, m] inputs.

    The last state is stored with the rest input `u_rest` (default zeros), so its cost-to-go
    is h(x_{L-1}, u_rest). Raises ValueError if the memory is full or shapes are wrong.
    """
    J, T = memory.capacity
    n, m = memory.x.shape[-1], memory.u.shape[-1]
    x, u = np.asarray(x, memory.x.dtype), np.asarray(u, memory.u.dtype)   # host-side checks
    if x.ndim != 2 or x.shape[1] != n:
        raise ValueError(f"add_iteration: argument 'x' must have shape (L, {n}), got {x.shape}")
    L = x.shape[0]
    check_shape("u", u, (L - 1, m), "add_iteration")
    check_finite("x", x, "add_iteration")
    check_finite("u", u, "add_iteration")
    if L > T:
        raise ValueError(f"add_iteration: trajectory has {L} states but the memory holds at most "
                         f"{T} per iteration; create it with empty_memory(..., steps>={L})")
    j = int(memory.count)
    if j >= J:
        raise ValueError(f"add_iteration: memory is full ({J} iterations); create it with a "
                         f"larger 'iterations'")
    u_rest = np.zeros((m,), u.dtype) if u_rest is None else np.asarray(u_rest, u.dtype)
    u_full = np.concatenate([u, u_rest[None]], axis=0)
    xp = np.zeros((T, n), x.dtype)
    up = np.zeros((T, m), u.dtype)
    xp[:L], up[:L] = x, u_full
    if isinstance(stage_cost, tuple):      # a pytree cost (e.g. QuadraticCost): one compile
        ctg = _cost_to_go(stage_cost, xp, up, np.int32(L))
    else:                                  # a callable: compiled once per callable
        ctg = _compiled_cost_to_go(stage_cost)(xp, up, np.int32(L))
    return _store(memory, ctg, xp, up, np.int32(L))


_cost_to_go = jax.jit(cost_to_go)


@functools.lru_cache(maxsize=64)
def _compiled_cost_to_go(stage_cost: Callable):
    """cost_to_go with a callable stage cost, jitted once per callable (functions and bound
    methods hash by identity; eager, it dispatched and compiled ~12 small operations a call)."""
    return jax.jit(functools.partial(cost_to_go, stage_cost))


@jax.jit
def _store(memory: Memory, ctg, xp, up, L) -> Memory:
    j = memory.count
    return Memory(
        x=memory.x.at[j].set(xp),
        u=memory.u.at[j].set(up),
        cost_to_go=memory.cost_to_go.at[j].set(ctg),
        length=memory.length.at[j].set(L),
        count=memory.count + 1,
    )


def require_nonempty(memory: Memory, where: str) -> None:
    """Raises ValueError naming `where` when a concrete `memory` holds no iteration (the safe
    set built from it would be empty)."""
    if not isinstance(memory.count, jax.core.Tracer) and int(memory.count) == 0:
        raise ValueError(f"{where}: argument 'memory' holds no iteration: the safe set is empty "
                         f"(store a first feasible trajectory with add_iteration)")
