"""The goal of a minimum-time problem: a point x_F (5.3) or a box X_F (Remark 7, (5.27)).

A `Goal(lo, hi)` is a box; a point is the box with lo == hi. Its vertices stand for X_F in
the convex safe set (5.7) and convex Q-function (5.11), as Section 5.6.3 does ("we replaced
x_{T^i} = x_F with the vertices of X_F"); membership and the distance residual are used by
the indicator stage cost (5.8) and by the arrival problems of the policies.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np


class Goal(NamedTuple):
    """lo [n], hi [n]: the box {x : lo <= x <= hi}; a point goal has lo == hi."""

    lo: jnp.ndarray
    hi: jnp.ndarray


def point_goal(x_f) -> Goal:
    """The goal state x_F of (5.3) (an unforced equilibrium, f(x_F, 0) = x_F)."""
    x_f = jnp.asarray(x_f)
    return Goal(x_f, x_f)


def box_goal(lo, hi) -> Goal:
    """The goal set X_F = {lo <= x <= hi} of Remark 7 (assumed control invariant)."""
    lo, hi = jnp.asarray(lo), jnp.asarray(hi)
    if lo.shape != hi.shape or lo.ndim != 1:
        raise ValueError(f"box_goal: 'lo' and 'hi' must be vectors of one shape, got "
                         f"{lo.shape} and {hi.shape}")
    if bool(jnp.any(lo > hi)):
        raise ValueError("box_goal: need lo <= hi elementwise")
    return Goal(lo, hi)


def is_point(goal: Goal) -> bool:
    return bool(np.all(np.asarray(goal.lo) == np.asarray(goal.hi)))


def goal_vertices(goal: Goal) -> np.ndarray:
    """[V, n] distinct vertices of the box (host-side; V = 1 for a point goal)."""
    lo, hi = np.asarray(goal.lo, np.float64), np.asarray(goal.hi, np.float64)
    free = np.flatnonzero(lo < hi)
    verts = []
    for corner in itertools.product((0, 1), repeat=len(free)):
        v = lo.copy()
        v[free] = np.where(np.array(corner, bool), hi[free], lo[free])
        verts.append(v)
    return np.array(verts)


def goal_residual(goal: Goal, x):
    """x - proj_goal(x): zero exactly when x is in the goal."""
    return x - jnp.clip(x, goal.lo, goal.hi)


def in_goal(goal: Goal, x, tol: float = 1e-6):
    """True if max-norm distance from x to the goal box is <= tol."""
    return jnp.max(jnp.abs(goal_residual(goal, x)), axis=-1) <= tol


def in_goal_host(goal: Goal, x, tol: float = 1e-6) -> bool:
    """`in_goal` of one state x [n] in NumPy, for host loops (no dispatched JAX operations)."""
    x = np.asarray(x, float)
    return bool(np.max(np.abs(x - np.clip(x, goal.lo, goal.hi))) <= tol)


def indicator_cost(goal: Goal, tol: float = 1e-6):
    """The stage cost of (5.3)/(5.8): h(x, u) = 1_{x_F}(x) = 0 in the goal, 1 elsewhere."""

    def h(x, u):
        del u
        return jnp.where(in_goal(goal, x, tol), 0.0, 1.0)

    return h
