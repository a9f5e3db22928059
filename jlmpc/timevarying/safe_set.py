"""Time-varying safe set and Q-functions of Chapter 5, on a `Memory`.

* shift (5.6): delta_t^i = max(t + T^i - T^{j,*}, 0), T^{j,*} = min_k T^k over stored k;
* safe set (5.5) and its data-reduced version (5.21): the stored states x_k^i of the used
  iterations i with k in {delta_t^i, ..., delta_t^i + P - 1} (P points per iteration; (5.5)
  is P = infinity, i.e. all of k >= delta_t^i);
* sampled Q (5.9)/(5.23): the least stored cost-to-go (5.8) among those states equal to x;
* convex safe set (5.7)/(5.22) and convex Q (5.11)/(5.24): the barycentric LP over them.

Conventions (stated in docs/TIME_VARYING.md):
* iteration i is stored with T^i + 1 states x_0..x_{T^i} (the last one in the goal), so
  T^i = length[i] - 1; its cost-to-go is the stored `cost_to_go` (the indicator sums (5.8),
  J_k = T^i - k when only the last state is in the goal);
* a trajectory is extended by its last state (x_k^i = x_{T^i}^i for k > T^i, the thesis'
  "x_t = x_F for t > T"): when the window starts past T^i, it holds x_{T^i}^i only;
* "i iterations" are the last i stored ones (the authors' code: range(it - l, it));
* "P points" are k = delta .. delta + P - 1 (the authors' code; (5.21)'s index range
  delta..delta+P would be P + 1 points); the cost in (5.24) is J_{k -> T^i} as in (5.11)
  (the printed J_{k -> delta+P} is read as a typo: the authors' code uses T^i - k);
* a goal set X_F (Remark 7) adds its vertices with cost 0 whenever some window reaches the
  end of its trajectory (the authors' code does the same).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.memory import Memory
from jlmpc.qfunctions import barycentric_lp
from jlmpc.solvers import Status, solve_qp
from jlmpc.timevarying.goal import Goal, goal_vertices, is_point


class TVSafeSet(NamedTuple):
    """Flat list of K = I * P (+ V goal vertices) candidate terminal states.

    points [K, n], values [K] (cost-to-go), inputs [K, m] (the stored input applied at that
    state: its successor is the next stored state; 0 at goal vertices), mask [K] (valid,
    no duplicates), iteration [K] and time [K] (where stored; -1 for goal vertices).
    """

    points: jax.Array
    values: jax.Array
    inputs: jax.Array
    mask: jax.Array
    iteration: jax.Array
    time: jax.Array


def shift_delta(length, t, t_star):
    """(5.6): delta_t^i = max(t + T^i - T^*, 0) with T^i = length - 1 (elementwise)."""
    return jnp.maximum(t + (length - 1) - t_star, 0)


def best_time(memory: Memory):
    """T^{j,*} = min over stored iterations of T^i (steps to the goal)."""
    J = memory.capacity[0]
    stored = jnp.arange(J) < memory.count.astype(int)
    return jnp.min(jnp.where(stored, memory.length - 1, jnp.iinfo(jnp.int32).max))


def tv_safe_set(memory: Memory, t, P: int | None = None, num_iterations: int | None = None,
                goal: Goal | None = None) -> TVSafeSet:
    """SS_{t,P}^{j,l} (5.21) (P=None: all points, (5.5)) over the last `num_iterations`
    stored iterations (None: all, l = 0), at time index t (an int or a traced scalar).

    For a goal set (not a point) its vertices are appended with cost 0 (Remark 7)."""
    J, T = memory.capacity
    if not isinstance(memory.count, jax.core.Tracer) and int(memory.count) == 0:
        raise ValueError("tv_safe_set: argument 'memory' holds no iteration (store a first "
                         "feasible trajectory, Assumption 3)")
    P = T if P is None else P
    num_iterations = J if num_iterations is None else num_iterations
    if not isinstance(P, int) or P < 1:
        raise ValueError(f"tv_safe_set: argument 'P' must be a positive int, got {P!r}")
    if not isinstance(num_iterations, int) or not 1 <= num_iterations <= J:
        raise ValueError(f"tv_safe_set: argument 'num_iterations' must be an int in [1, {J}], "
                         f"got {num_iterations!r}")
    verts = None
    if goal is not None and not is_point(goal):
        verts = np.asarray(goal_vertices(goal), memory.x.dtype)    # host: no eager ops
    return _tv_safe_set(memory, np.asarray(t), min(P, T), num_iterations, verts)


@partial(jax.jit, static_argnames=("P", "num_iterations"))
def _tv_safe_set(memory, t, P, num_iterations, verts) -> TVSafeSet:
    J, T = memory.capacity
    n, m = memory.x.shape[-1], memory.u.shape[-1]
    its = memory.count.astype(int) - num_iterations + jnp.arange(num_iterations)   # [I], < 0 ok
    valid_it = its >= 0
    its_c = jnp.clip(its, 0, J - 1)
    length = memory.length[its_c].astype(int)                           # [I]
    last = length - 1                                                   # T^i
    delta = shift_delta(length, t.astype(int), best_time(memory).astype(int))   # [I]
    k = delta[:, None] + jnp.arange(P)[None, :]                         # [I, P]
    in_traj = k <= last[:, None]
    first_slot = jnp.arange(P)[None, :] == 0
    mask = (in_traj | first_slot) & valid_it[:, None]                   # past the end: x_T only
    kc = jnp.minimum(k, last[:, None])
    pts = memory.x[its_c[:, None], kc]                                  # [I, P, n]
    vals = memory.cost_to_go[its_c[:, None], kc]
    inp = memory.u[its_c[:, None], kc]
    out = TVSafeSet(pts.reshape(-1, n), vals.reshape(-1), inp.reshape(-1, m), mask.reshape(-1),
                    jnp.broadcast_to(its_c[:, None], (num_iterations, P)).reshape(-1),
                    kc.reshape(-1))
    if verts is None:
        return out
    reaches_end = jnp.any(mask & (kc == last[:, None]))
    V = verts.shape[0]
    return TVSafeSet(
        jnp.concatenate([out.points, verts]),
        jnp.concatenate([out.values, jnp.zeros((V,), out.values.dtype)]),
        jnp.concatenate([out.inputs, jnp.zeros((V, m), out.inputs.dtype)]),
        jnp.concatenate([out.mask, jnp.full((V,), reaches_end)]),
        jnp.concatenate([out.iteration, jnp.full((V,), -1, out.iteration.dtype)]),
        jnp.concatenate([out.time, jnp.full((V,), -1, out.time.dtype)]))


def tv_sampled_q(ss: TVSafeSet, x, tol: float = 1e-9):
    """(5.9)/(5.23): min cost-to-go over the safe-set states equal to x (max-norm <= tol);
    +inf if x is not in the (sampled) safe set."""
    close = (jnp.max(jnp.abs(ss.points - x[None]), axis=-1) <= tol) & ss.mask
    return jnp.min(jnp.where(close, ss.values, jnp.inf))


class TVConvexQ(NamedTuple):
    value: jax.Array     # Q-bar (5.11)/(5.24); +inf outside CS (5.7)/(5.22)
    lam: jax.Array       # [K] the multipliers
    status: jax.Array


def tv_convex_q(ss: TVSafeSet, x, backend: str = "clarabel") -> TVConvexQ:
    """(5.11)/(5.24): min sum lam_k J_k s.t. sum lam_k x_k = x, sum lam_k = 1, lam >= 0 over
    the time-varying safe set; the LP through the solver bridge (jit/vmap-able)."""
    res = solve_qp(*barycentric_lp(ss.points, ss.values, ss.mask, x), backend=backend)
    ok = (res.status == int(Status.SOLVED)) | (res.status == int(Status.SOLVED_INACCURATE))
    return TVConvexQ(jnp.where(ok, res.obj, jnp.inf), res.x, res.status)


def compact(ss: TVSafeSet) -> TVSafeSet:
    """Host-side: drops masked entries (numpy arrays)."""
    keep = np.asarray(ss.mask)
    return TVSafeSet(*(np.asarray(a)[keep] for a in ss))


__all__ = ["TVConvexQ", "TVSafeSet", "best_time", "compact", "shift_delta", "tv_convex_q",
           "tv_safe_set", "tv_sampled_q"]


@partial(jax.jit, static_argnames=("N",))
def segment_inputs(memory: Memory, ss: TVSafeSet, N: int):
    """[K, N, m]: for each candidate x_k^i, the stored inputs u_{k-N}^i .. u_{k-1}^i that led
    into it (indices clipped at 0; zeros for goal vertices): a warm start for reaching it."""
    it = jnp.clip(ss.iteration, 0, memory.capacity[0] - 1)
    idx = jnp.clip(ss.time[:, None] - N + jnp.arange(N)[None, :], 0, None)
    seg = memory.u[it[:, None], idx]
    return jnp.where((ss.iteration >= 0)[:, None, None], seg, 0.0)
