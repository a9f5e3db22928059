"""The minimum-time problem (5.3) with its constraints (5.2), and open-loop rollouts."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.timevarying.goal import Goal, indicator_cost


@dataclass(frozen=True, eq=False)
class MinTimeProblem:
    """x_{t+1} = f(x_t, u_t) (5.1); U = {u_lo <= u <= u_hi}; X = {x_lo <= x <= x_hi and
    ineq(x) >= 0} (ineq: optional [n] -> [n_g], e.g. an ellipse obstacle); goal (5.3)/Remark 7.
    reachable: optional necessary condition (x [n], points [K, n], steps [K]) -> bool [K] for
    reaching each point from x in its number of steps (False: certainly unreachable, e.g.
    `jlmpc.nlp.dubins.dubins_reachable_many`): the mixed-integer LMPC leaves those candidates
    unsolved.

    Frozen and hashed by identity, so it can be a static argument of jitted functions."""

    f: Callable
    n: int
    m: int
    u_lo: tuple
    u_hi: tuple
    x_lo: tuple
    x_hi: tuple
    goal: Goal
    x_start: tuple
    ineq: Callable | None = None
    name: str = field(default="problem")
    reachable: Callable | None = None

    def arrays(self, dtype=None):
        dt = dtype or jnp.result_type(float)
        return (jnp.asarray(self.u_lo, dt), jnp.asarray(self.u_hi, dt),
                jnp.asarray(self.x_lo, dt), jnp.asarray(self.x_hi, dt))

    @functools.cached_property
    def stage_cost(self) -> Callable:
        """h(x, u) = 1_{x_F}(x) (5.3) of this problem's goal (`goal.indicator_cost`): one
        callable per problem, so that the stored iterations' cost-to-go compiles once for all
        the policies learnt on it."""
        return indicator_cost(self.goal)

    @functools.cached_property
    def _f_compiled(self):
        return jax.jit(self.f)    # f called eagerly dispatches each of its operations

    @functools.cached_property
    def _violations_compiled(self):
        return jax.jit(jax.vmap(lambda z: state_violation(self, z)))

    def step_np(self, x, u) -> np.ndarray:
        """f(x [n], u [m]) -> [n] as NumPy, for host loops (compiled once per problem)."""
        return np.asarray(self._f_compiled(np.asarray(x, float), np.asarray(u, float)))


def open_loop(f: Callable, x0, u):
    """States [N+1, n] of x_{k+1} = f(x_k, u_k) from x0 under inputs u [N, m]."""

    def step(x, uk):
        xn = f(x, uk)
        return xn, xn

    _, xs = jax.lax.scan(step, x0, u)
    return jnp.concatenate([x0[None], xs], axis=0)


def state_violation(problem: MinTimeProblem, x):
    """[n + n_g] nonnegative violations of X at x (0 inside)."""
    _, _, x_lo, x_hi = problem.arrays(x.dtype)
    v = jnp.maximum(x_lo - x, 0.0) + jnp.maximum(x - x_hi, 0.0)
    if problem.ineq is not None:
        v = jnp.concatenate([v, jnp.maximum(-problem.ineq(x), 0.0)])
    return v


def trajectory_violation(problem: MinTimeProblem, x, u, tol: float = 1e-8) -> str | None:
    """Assumption 3 for a stored trajectory: starts at x_S, obeys (5.1) and (5.2), ends in
    the goal. Returns None if it holds, else the reason."""
    x, u = np.asarray(x, np.float64), np.asarray(u, np.float64)
    if np.max(np.abs(x[0] - np.asarray(problem.x_start))) > tol:
        return f"x_0 = {x[0]} is not x_S = {problem.x_start}"
    for k in range(len(u)):
        e = np.max(np.abs(problem.step_np(x[k], u[k]) - x[k + 1]))
        if e > tol:
            return f"step {k} violates the dynamics by {e:.3g}"
        lo, hi = np.asarray(problem.u_lo), np.asarray(problem.u_hi)
        if np.any(u[k] < lo - tol) or np.any(u[k] > hi + tol):
            return f"input {k} = {u[k]} leaves U"
    viol = np.asarray(problem._violations_compiled(x))
    if np.max(viol) > tol:
        k = int(np.argmax(np.max(viol, axis=1)))
        return f"state {k} = {x[k]} leaves X by {np.max(viol):.3g}"
    lo, hi = np.asarray(problem.goal.lo), np.asarray(problem.goal.hi)
    if np.any(x[-1] < lo - 1e-6) or np.any(x[-1] > hi + 1e-6):
        return f"the last state {x[-1]} is not in the goal"
    return None
