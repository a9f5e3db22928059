"""Sample-based convex safe set and Q-function from R closed-loop roll-outs (Section 6.5).

- realised cost-to-go of every stored state (6.21);
- per time step, the least-squares hyperplane a_t'x + b_t that upper-bounds the realised
  costs of the R states at t (6.22): one small QP per t, all t solved as one batch;
- the approximated reachable sets R~_t = conv{x_t(w_i)} (6.18), safe set S~ (with O) and
  convex safe set CS~ (6.19);
- L~ (6.23) and Q~ (6.24): Q~ is the lower convex envelope of the lifted points
  (x_t(w_i), a_t'x_t(w_i) + b_t) and (vertices of O, 0) -- conv(epi L~) over each R~_t is the
  hull of its lifted vertices because L~ is affine there -- represented, like Chapter 4's
  convex Q-function, by the barycentric LP over those points, pruned to the vertices of the
  lower envelope.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.ftocp import TerminalHull
from jlmpc.safe_sets import lower_hull_indices
from jlmpc.shapes import Arr, Bool, Float
from jlmpc.solvers import INF, Status, solve_qp
from jlmpc.terminals import padded_hull


class RolloutData(NamedTuple):
    """R roll-outs of one iteration: x [R, T+1, n], u [R, T, m], and `valid` [R, T+1]: the
    states up to and including the arrival in O (t <= T^j(w_i)), as in (6.17)."""

    x: Float[Arr, "R T1 n"]
    u: Float[Arr, "R T m"]
    valid: Bool[Arr, "R T1"]


def realised_cost_to_go(stage_cost: Callable, data: RolloutData):
    """(6.21): J_t(x_t(w_i)) = sum_{k=t}^{T^j} h(x_k, u_k) over the valid steps; [R, T+1],
    +inf where invalid. The arrival state contributes h(x_T, 0)."""
    R, T1, _ = data.x.shape
    m = data.u.shape[-1]
    u_ext = jnp.concatenate([data.u, jnp.zeros((R, 1, m), data.u.dtype)], axis=1)
    last = data.valid & ~jnp.concatenate([data.valid[:, 1:], jnp.zeros((R, 1), bool)], axis=1)
    u_ext = jnp.where(last[..., None], 0.0, u_ext)
    h = jax.vmap(jax.vmap(stage_cost))(data.x, u_ext)
    h = jnp.where(data.valid, h, 0.0)
    ctg = jnp.cumsum(h[:, ::-1], axis=1)[:, ::-1]
    return jnp.where(data.valid, ctg, jnp.inf)


def hyperplane_qp(x_t, J_t, mask_t):
    """(6.22) at one time step as a canonical QP in z = [a (n), b]: minimise
    sum_i (a'x_i + b - J_i)^2 s.t. a'x_i + b >= J_i, over the valid states (mask)."""
    R, n = x_t.shape
    dtype = x_t.dtype
    X = jnp.concatenate([x_t, jnp.ones((R, 1), dtype)], axis=1)
    Xm = jnp.where(mask_t[:, None], X, 0.0)
    Jm = jnp.where(mask_t, J_t, 0.0)
    # a small ridge on a keeps the fit unique when the states at t are (nearly) collinear
    ridge = 1e-9 * (1.0 + jnp.max(jnp.abs(Jm))) * jnp.eye(n + 1, dtype=dtype).at[n, n].set(0.0)
    P = 2.0 * (Xm.T @ Xm) + ridge
    q = -2.0 * Xm.T @ Jm
    l = jnp.where(mask_t, J_t, -INF)
    u = jnp.full((R,), INF, dtype)
    return P, q, X, l, u


class Hyperplanes(NamedTuple):
    """a [T+1, n], b [T+1], status [T+1] (one fit per time step), `active` [T+1] (some state
    stored at t)."""

    a: jax.Array
    b: jax.Array
    status: jax.Array
    active: jax.Array


def fit_hyperplanes(data: RolloutData, ctg, backend: str = "clarabel") -> Hyperplanes:
    """(6.22) for every t at once (`vmap` over t: one host call for a CPU backend)."""
    n = data.x.shape[-1]
    xs = jnp.swapaxes(data.x, 0, 1)              # [T+1, R, n]
    Js = jnp.swapaxes(jnp.where(jnp.isfinite(ctg), ctg, 0.0), 0, 1)
    ms = jnp.swapaxes(data.valid, 0, 1)
    res = jax.vmap(lambda x, J, m: solve_qp(*hyperplane_qp(x, J, m), backend=backend))(
        xs, Js, ms)
    return Hyperplanes(res.x[:, :n], res.x[:, n], res.status, jnp.any(ms, axis=1))


@jax.jit
def _lifted(data: RolloutData, ctg, planes: Hyperplanes):
    vals = jnp.einsum("rtn,tn->rt", data.x, planes.a) + planes.b[None, :]
    return vals, data.valid


def sample_based_sets(stage_cost: Callable, data: RolloutData, O_vertices,
                      backend: str = "clarabel"):
    """Builds the lifted point set of (6.19)/(6.24) from one iteration's roll-outs.

    Returns (points [K, n], values [K], planes): every valid stored state with its value
    a_t'x + b_t (6.23), then the vertices of O with value 0. Raises ValueError if a
    hyperplane fit failed (a status, reported with the time step).
    """
    ctg = realised_cost_to_go(stage_cost, data)
    planes = fit_hyperplanes(data, ctg, backend)
    bad = np.nonzero(np.asarray(planes.active) &
                     (np.asarray(planes.status) != int(Status.SOLVED)))[0]
    if bad.size:
        raise ValueError(f"sample_based_sets: hyperplane fit (6.22) failed at t = {int(bad[0])}"
                         f" with status {Status(int(planes.status[bad[0]])).name}")
    vals, valid = _lifted(data, ctg, planes)
    pts = np.asarray(data.x)[np.asarray(valid)]
    v = np.asarray(vals)[np.asarray(valid)]
    O = np.asarray(O_vertices, dtype=float)
    return np.vstack([pts, O]), np.concatenate([v, np.zeros(len(O))]), planes


def convex_safe_set_q(points_values: list[tuple[np.ndarray, np.ndarray]],
                      prune: bool = True) -> TerminalHull:
    """CS~^j (6.19) and Q~^j (6.24) over iterations 0..j: the union of every iteration's
    lifted points, pruned to the lower convex envelope, as a terminal block for the LMPC
    (padded to a power of two with masked entries)."""
    P = np.vstack([p for p, _ in points_values])
    V = np.concatenate([v for _, v in points_values])
    keep = lower_hull_indices(P, V) if prune else np.arange(len(P))
    return padded_hull(P[keep], V[keep])
