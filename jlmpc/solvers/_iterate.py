"""The one iteration loop of the JAX solvers (the ADMM's phases and the interior point).

A solver supplies `interval(state) -> state`: some iterations followed by one termination
check, which sets `state.status` to a final `Status` or leaves it `RUNNING`, and advances
`state.k`. The loop runs intervals while the status is RUNNING and k < max_iter. A state is
any pytree (NamedTuple) with fields `k` (iterations so far) and `status` (int32).

Three strategies, same intervals, same results problem by problem:

* `run`: one problem (vmap it freely: a vmapped while_loop runs until every problem stops);
* `run_fixed`: exactly n intervals, no early exit (the GPU throughput mode);
* `run_compacted`: a batch laid out batch-last ([..., B] leaves), iterated in levels: all B
  problems until at most B/2 are undecided, those gathered into a [..., B/2] batch and so on
  down to `MIN_LEVEL` problems, whose level runs to the end (`SHRINK` = 2 measured 15% faster
  than 4 on the MPC QP: the iteration counts are concentrated). A batch then costs about
  sum_l B_l x (iterations of the B_l-th slowest problem) instead of B x its maximum, which is
  what `vmap` of a while_loop costs (finished problems are frozen by selects but computed).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import lax

from jlmpc.solvers._solution import Status

#: In-loop status of a problem that is still iterating (never returned by a solver).
RUNNING = -1

MIN_LEVEL = 16
SHRINK = 2


def running(state):
    return state.status == RUNNING


def run(interval: Callable, state, max_iter: int):
    """Intervals while the status is RUNNING and k < max_iter."""
    return lax.while_loop(lambda s: running(s) & (s.k < max_iter), interval, state)


def run_fixed(interval: Callable, last: Callable, state, n: int):
    """n - 1 intervals of `interval` (no checks needed), then one of `last` (with the check)."""
    return last(lax.fori_loop(0, n - 1, lambda _, s: interval(s), state))


def level_sizes(B: int) -> tuple:
    """Static batch sizes of the levels: B, B/2, B/4, ... (>= MIN_LEVEL)."""
    sizes = [B]
    while sizes[-1] > MIN_LEVEL:
        sizes.append(max(MIN_LEVEL, -(-sizes[-1] // SHRINK)))
    return tuple(sizes)


def _cols(tree, idx, axis=-1):
    if axis == 0:
        return jax.tree_util.tree_map(lambda a: a[idx], tree)
    return jax.tree_util.tree_map(lambda a: a[..., idx], tree)


def _put(tree, put, sub, axis=-1):
    if axis == 0:
        return jax.tree_util.tree_map(lambda a, b: a.at[put].set(b, mode="drop"), tree, sub)
    return jax.tree_util.tree_map(lambda a, b: a.at[..., put].set(b, mode="drop"), tree, sub)


def _select(act, new, old, axis):
    if axis == 0:
        return jnp.where(act.reshape(act.shape + (1,) * (new.ndim - 1)), new, old)
    return jnp.where(act, new, old)


def run_compacted(interval: Callable, data, state, max_iter: int, axis: int = -1):
    """`run` for a batch with compaction (module docstring).

    interval(data, state) -> state on batched pytrees (every leaf of `data` and `state`
    has the batch along its LAST axis, or its first with axis=0; k and status are [B]).
    Problems that are no longer RUNNING keep their state (updates are selected per
    problem)."""
    B = state.status.shape[-1]

    def open_(s):
        return running(s) & (s.k < max_iter)

    def run_level(d, s, stop_at):
        def body(s):
            new = interval(d, s)
            act = open_(s)    # as `run`: a problem at max_iter stops, whatever the others do
            return jax.tree_util.tree_map(lambda n, o: _select(act, n, o, axis), new, s)

        return lax.while_loop(lambda s: jnp.sum(open_(s)) > stop_at, body, s)

    sizes = level_sizes(B)
    s = run_level(data, state, sizes[1] if len(sizes) > 1 else 0)
    for li in range(1, len(sizes)):
        b = sizes[li]
        stop_at = sizes[li + 1] if li + 1 < len(sizes) else 0
        o = open_(s)
        idx = jnp.nonzero(o, size=b, fill_value=0)[0]
        valid = jnp.arange(b) < jnp.sum(o)
        sub = _cols(s, idx, axis)
        sub = sub._replace(status=jnp.where(valid, sub.status, jnp.int32(Status.SOLVED)))
        sub = run_level(_cols(data, idx, axis), sub, stop_at)
        put = jnp.where(valid, idx, B)  # invalid slots write out of range: dropped
        s = _put(s, put, sub, axis)
    return s
