"""Deterministic closed loops as one `lax.scan`: x_{t+1} = f(x_t, pi(x_t)).

`rollout` runs a fixed number of steps (fixed shapes, so it `jit`s and `vmap`s over initial
states) and marks, with `done`, the steps after the goal test first holds; after that the
state is frozen (inputs zero, as at an equilibrium) so padded steps add nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class Rollout(NamedTuple):
    """x [T+1, n] states, u [T, m] inputs, done [T+1] (goal reached at or before t),
    info: whatever the policy returned per step, stacked [T, ...]."""

    x: jax.Array
    u: jax.Array
    done: jax.Array
    info: Any


def rollout(dynamics: Callable, policy: Callable, x0, steps: int,
            goal: Callable | None = None) -> Rollout:
    """Closed loop of `steps` steps from x0 [n].

    dynamics(x [n], u [m]) -> x+ [n]; policy(x [n]) -> (u [m], info); goal(x) -> bool (the
    task-completion test; default: never). Once goal(x_t) holds, the loop keeps x_t and
    applies u = 0 (the goal is an equilibrium of the unforced system, Section 4.1).
    """
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"rollout: argument 'steps' must be a positive int, got {steps!r}")
    goal = goal or (lambda x: jnp.asarray(False))

    def body(carry, _):
        x, done = carry
        u, info = policy(x)
        u = jnp.where(done, jnp.zeros_like(u), u)
        x_next = jnp.where(done, x, dynamics(x, u))
        done_next = done | goal(x_next)
        return (x_next, done_next), (x_next, u, done_next, info)

    done0 = jnp.asarray(goal(x0))
    _, (xs, us, dones, infos) = jax.lax.scan(body, (x0, done0), None, length=steps)
    return Rollout(jnp.concatenate([x0[None], xs]), us,
                   jnp.concatenate([done0[None], dones]), infos)


def trajectory_cost(stage_cost: Callable, r: Rollout):
    """sum_t h(x_t, u_t) over the steps before the goal is reached (4.10 at t = 0), plus
    h(x_T, 0) of the state where the goal was first reached."""
    h = jax.vmap(stage_cost)(r.x[:-1], r.u)
    active = ~r.done[:-1]
    first_done = r.done & ~jnp.concatenate([jnp.zeros((1,), bool), r.done[:-1]])
    h_end = jax.vmap(lambda x: stage_cost(x, jnp.zeros(r.u.shape[-1], r.u.dtype)))(r.x)
    return jnp.sum(jnp.where(active, h, 0.0)) + jnp.sum(jnp.where(first_done, h_end, 0.0))
