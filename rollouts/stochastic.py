"""Closed loops under additive disturbances, x_{t+1} = f(x_t, pi(x_t)) + w_t (6.1), as one
`lax.scan`, batched with `vmap` over disturbance sequences and initial states, optionally
sharded across devices."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float


class StochasticRollout(NamedTuple):
    """x [T+1, n], u [T, m], done [T+1] (goal set reached at or before t), info [T, ...]."""

    x: Float[Array, "*batch T1 n"]
    u: Float[Array, "*batch T m"]
    done: Bool[Array, "*batch T1"]
    info: Any


def rollout_disturbed(dynamics: Callable, policy: Callable, x0, w,
                      goal: Callable | None = None) -> StochasticRollout:
    """Closed loop from x0 [n] under the disturbance sequence w [T, n].

    dynamics(x, u) -> nominal x+; policy(x) -> (u, info); goal(x) -> bool. Unlike the
    deterministic rollout, the loop keeps running after the goal set is reached (a robust
    invariant set O is a set, not an equilibrium: the policy must keep the state in it); `done`
    marks the steps from the first arrival on, for the task-duration statistics.
    """
    w = jnp.asarray(w)
    if w.ndim != 2 or w.shape[1] != jnp.shape(x0)[-1]:
        raise ValueError(f"rollout_disturbed: argument 'w' must have shape (T, "
                         f"{jnp.shape(x0)[-1]}), got {w.shape}")
    goal = goal or (lambda x: jnp.asarray(False))

    def body(carry, wt):
        x, done = carry
        u, info = policy(x)
        x_next = dynamics(x, u) + wt
        done_next = done | goal(x_next)
        return (x_next, done_next), (x_next, u, done_next, info)

    done0 = jnp.asarray(goal(x0))
    _, (xs, us, dones, infos) = jax.lax.scan(body, (x0, done0), w)
    return StochasticRollout(jnp.concatenate([x0[None], xs]), us,
                             jnp.concatenate([done0[None], dones]), infos)


def batch_rollouts(dynamics: Callable, policy: Callable, x0s, ws,
                   goal: Callable | None = None, shard: bool = True) -> StochasticRollout:
    """R closed loops at once: x0s [R, n] (or [n], shared) and ws [R, T, n].

    With several devices visible and `shard`, the batch axis is split across them with
    `jax.sharding` (no hand-written communication); results equal the unsharded ones.
    """
    ws = jnp.asarray(ws)
    if ws.ndim != 3:
        raise ValueError(f"batch_rollouts: argument 'ws' must have shape (R, T, n), got "
                         f"{ws.shape}")
    R = ws.shape[0]
    x0s = jnp.broadcast_to(jnp.asarray(x0s), (R, ws.shape[2]))
    run = jax.jit(jax.vmap(lambda x0, w: rollout_disturbed(dynamics, policy, x0, w, goal)))
    if shard and jax.device_count() > 1:
        x0s, ws = shard_batch(x0s), shard_batch(ws)
    return run(x0s, ws)


def shard_batch(a):
    """Places a [B, ...] across all devices along the batch axis (B padded-free: it must be
    divisible by the device count)."""
    devices = np.array(jax.devices())
    if a.shape[0] % devices.size:
        raise ValueError(f"shard_batch: batch size {a.shape[0]} is not divisible by the "
                         f"{devices.size} devices")
    mesh = jax.sharding.Mesh(devices, ("batch",))
    spec = jax.sharding.PartitionSpec("batch", *([None] * (a.ndim - 1)))
    return jax.device_put(a, jax.sharding.NamedSharding(mesh, spec))
