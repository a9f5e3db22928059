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
from jaxtyping import Array, Bool, Float


class Rollout(NamedTuple):
    """x [T+1, n] states, u [T, m] inputs, done [T+1] (goal reached at or before t),
    info: whatever the policy returned per step, stacked [T, ...]."""

    x: Float[Array, "*batch T1 n"]
    u: Float[Array, "*batch T m"]
    done: Bool[Array, "*batch T1"]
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


def rollout_batch(dynamics: Callable, policy: Callable, X0, steps: int,
                  goal: Callable | None = None, chunk: int | None = None) -> Rollout:
    """B closed loops of `steps` steps at once: one `lax.scan` over time whose body calls the
    batched policy(X [b, n]) -> (U [b, m], info with leading axis b); dynamics(x, u) and
    goal(x) are per state (vmapped). The same closed loops as `vmap(rollout)`; returns a
    Rollout with leading axis B.

    chunk: if given, each step calls the policy only on the loops that have not reached the
    goal, gathered into chunks of `chunk` states (a `while_loop` over as many chunks as there
    are unfinished loops), so a step costs what its unfinished loops cost. Finished loops
    then get u = 0 and zeros as info (their entries are masked by `done` anyway)."""
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"rollout_batch: argument 'steps' must be a positive int, "
                         f"got {steps!r}")
    if jnp.ndim(X0) != 2:
        raise ValueError(f"rollout_batch: argument 'X0' must have shape (B, n), got "
                         f"{jnp.shape(X0)}")
    if chunk is not None and (not isinstance(chunk, int) or chunk < 1):
        raise ValueError(f"rollout_batch: argument 'chunk' must be a positive int or None, "
                         f"got {chunk!r}")
    goal = jax.vmap(goal or (lambda x: jnp.asarray(False)))
    dyn = jax.vmap(dynamics)
    B = X0.shape[0]

    def act(X, done):
        if chunk is None or chunk >= B:
            return policy(X)
        C = chunk
        n_chunks = -(-B // C)
        order = jnp.argsort(done, stable=True)          # unfinished loops first
        pad = jnp.concatenate([order, jnp.full((n_chunks * C - B,), order[0])])
        n_open = jnp.sum(~done)
        todo = -(-n_open // C)
        U0, info0 = jax.eval_shape(policy, X[:C])
        U = jnp.zeros((B,) + U0.shape[1:], U0.dtype)
        info = jax.tree_util.tree_map(lambda a: jnp.zeros((B,) + a.shape[1:], a.dtype), info0)

        def body(c):
            i, U, info = c
            idx = jax.lax.dynamic_slice(pad, (i * C,), (C,))
            Uc, ic = policy(X[idx])
            put = jnp.where(jnp.arange(C) + i * C < n_open, idx, B)  # only unfinished loops
            U = U.at[put].set(Uc, mode="drop")
            info = jax.tree_util.tree_map(lambda a, b: a.at[put].set(b, mode="drop"), info, ic)
            return i + 1, U, info

        _, U, info = jax.lax.while_loop(lambda c: c[0] < todo, body, (0, U, info))
        return U, info

    def body(carry, _):
        X, done = carry
        U, info = act(X, done)
        U = jnp.where(done[:, None], jnp.zeros_like(U), U)
        X_next = jnp.where(done[:, None], X, dyn(X, U))
        done_next = done | goal(X_next)
        return (X_next, done_next), (X_next, U, done_next, info)

    done0 = goal(X0)
    _, (xs, us, dones, infos) = jax.lax.scan(body, (X0, done0), None, length=steps)

    def swap(a):
        return jnp.swapaxes(a, 0, 1)

    return Rollout(jnp.concatenate([X0[:, None], swap(xs)], axis=1), swap(us),
                   jnp.concatenate([done0[:, None], swap(dones)], axis=1),
                   jax.tree_util.tree_map(swap, infos))


def trajectory_cost(stage_cost: Callable, r: Rollout):
    """sum_t h(x_t, u_t) over the steps before the goal is reached (4.10 at t = 0), plus
    h(x_T, 0) of the state where the goal was first reached."""
    h = jax.vmap(stage_cost)(r.x[:-1], r.u)
    active = ~r.done[:-1]
    first_done = r.done & ~jnp.concatenate([jnp.zeros((1,), bool), r.done[:-1]])
    h_end = jax.vmap(lambda x: stage_cost(x, jnp.zeros(r.u.shape[-1], r.u.dtype)))(r.x)
    return jnp.sum(jnp.where(active, h, 0.0)) + jnp.sum(jnp.where(first_done, h_end, 0.0))
