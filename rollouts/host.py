"""The host twin of `rollouts.rollout`: one closed loop on the CPU, written into preallocated
buffers (no growing lists), for policies that cannot be traced (host QP/NLP solvers with a
persistent set-up, searches over candidates).

    r = host_rollout(dynamics, policy, x0, max_steps, goal, state)
    x, u = r.trajectory()                   # x_0 .. x_L, u_0 .. u_{L-1}

The policy is `policy(state, x, t) -> (u | None, state, info)`: the controller state is an
explicit value that the driver threads through (frozen controllers: `init` -> state, `step`);
`u = None` means "no input" (a failed solve) and stops the loop. `info` is any pytree of
per-step values (solver status, iterations, ...), recorded into [max_steps, ...] buffers
allocated at the first step. `dynamics(x, u, t) -> x_next`; `goal(x) -> bool` is checked
before every step (and at the end), as in Section 4.6.1's task completion.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np
from jaxtyping import Float


class HostRollout(NamedTuple):
    """x [max_steps+1, n], u [max_steps, m], info (pytree, leaves [max_steps, ...]) and
    step_time [max_steps] (seconds of each policy call): buffers whose first `length` steps
    are valid. stop: "goal" (goal(x_length) holds), "policy" (the policy returned no input at
    step `length`; its info is `last_info`) or "max_steps". state: the policy state at the
    end."""

    x: Float[np.ndarray, "S1 n"]
    u: Float[np.ndarray, "S m"]
    info: Any
    step_time: Float[np.ndarray, " S"]
    length: int
    stop: str
    state: Any
    last_info: Any

    @property
    def reached(self) -> bool:
        return self.stop == "goal"

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """(x [L+1, n], u [L, m]): the valid part."""
        return self.x[: self.length + 1], self.u[: self.length]

    def infos(self):
        """The valid part of `info` (leaves [L, ...])."""
        return jax.tree_util.tree_map(lambda a: a[: self.length], self.info)


def _buffer(a, steps):
    a = np.asarray(a)
    if a.dtype.kind in "OSU":          # strings and objects: one object per step
        return np.empty((steps,) + a.shape, object)
    return np.zeros((steps,) + a.shape, a.dtype)


def _buffers(info, steps):
    return jax.tree_util.tree_map(lambda a: _buffer(a, steps), info)


def host_rollout(dynamics: Callable, policy: Callable, x0, max_steps: int,
                 goal: Callable | None = None, state=None, m: int | None = None) -> HostRollout:
    """Runs the closed loop x_{t+1} = dynamics(x_t, u_t, t), u_t from `policy` (module
    docstring), for at most `max_steps` steps. m: the input dimension (default: from the
    first input)."""
    if not isinstance(max_steps, int) or max_steps < 0:
        raise ValueError(f"host_rollout: argument 'max_steps' must be an int >= 0, "
                         f"got {max_steps!r}")
    x = np.asarray(x0, dtype=float)
    X = np.full((max_steps + 1,) + x.shape, np.nan)
    X[0] = x
    U = None if m is None else np.full((max_steps, m), np.nan)
    info_buf, last_info = None, None
    times = np.zeros(max_steps)
    reached = goal or (lambda x: False)
    for t in range(max_steps):
        if reached(x):
            return HostRollout(X, U if U is not None else np.zeros((max_steps, 0)), info_buf,
                               times, t, "goal", state, last_info)
        t0 = time.perf_counter()
        u, state, last_info = policy(state, x, t)
        times[t] = time.perf_counter() - t0
        if u is None:
            return HostRollout(X, U if U is not None else np.zeros((max_steps, 0)), info_buf,
                               times, t, "policy", state, last_info)
        u = np.asarray(u, dtype=float)
        if U is None:
            U = np.full((max_steps,) + u.shape, np.nan)
        if info_buf is None:
            info_buf = _buffers(last_info, max_steps)
        U[t] = u
        jax.tree_util.tree_map(lambda buf, v, t=t: buf.__setitem__(t, v), info_buf, last_info)
        x = np.asarray(dynamics(x, u, t), dtype=float)
        X[t + 1] = x
    stop = "goal" if reached(x) else "max_steps"
    return HostRollout(X, U if U is not None else np.zeros((max_steps, 0)), info_buf, times,
                       max_steps, stop, state, last_info)
