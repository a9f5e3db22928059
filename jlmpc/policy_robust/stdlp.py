"""A batched primal-dual interior point for small standard-form LPs (the LPs of Chapter 7):

    min c'x  s.t.  A x = b,  x >= 0,       A [m, K] with few rows m (here n + 1 = 3),

batched over (c, A, b) with `vmap` (A may be shared). Each iteration forms the m x m normal
matrix A diag(x/s) A' and solves it by Cholesky, so one LP costs O(m^2 K) per iteration: the
barycentric LPs (7.15), (7.17) and the safe policy (7.21) are of this form with m = n + 1.
Mehrotra predictor-corrector, the Mehrotra starting point, rows and cost scaled to unit norm.

Statuses (`jlmpc.solvers.Status`): SOLVED when the relative primal residual, dual residual and
gap are <= eps; MAX_ITER otherwise (an infeasible LP ends MAX_ITER: the callers that can meet
one, the Q-function at states outside CS^j, test membership by the hull's facets first).
Pure JAX: jit, vmap, CPU or GPU.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jlmpc.shapes import Arr, Float, Int
from jlmpc.solvers import Status


class StdLPSolution(NamedTuple):
    """x [*, K] the minimiser, y [*, m] the equality multipliers (A'y + s = c), obj [*],
    status [*] (`Status`), iterations [*]."""

    x: Float[Arr, "*batch K"]
    y: Float[Arr, "*batch m"]
    obj: Float[Arr, " *batch"]
    status: Int[Arr, " *batch"]
    iterations: Int[Arr, " *batch"]


def _step_to_boundary(v, dv):
    ratio = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio))


def _solve_one(c, A, b, eps, max_iter):
    m, K = A.shape
    dt = A.dtype
    rs = jnp.maximum(jnp.linalg.norm(A, axis=1), 1e-300)          # row scaling
    A = A / rs[:, None]
    b = b / rs
    cs = jnp.maximum(jnp.max(jnp.abs(c)), 1.0)                    # cost scaling
    c = c / cs
    reg = jnp.asarray(1e-13, dt)
    eye = jnp.eye(m, dtype=dt)

    def normal_solve(d, r):
        M = (A * d[None, :]) @ A.T
        L = jnp.linalg.cholesky(M + reg * (jnp.trace(M) / m) * eye)
        v = jax.scipy.linalg.cho_solve((L, True), r)
        return v + jax.scipy.linalg.cho_solve((L, True), r - M @ v)   # one refinement

    # Mehrotra's starting point
    x = A.T @ normal_solve(jnp.ones(K, dt), b)
    y = normal_solve(jnp.ones(K, dt), A @ c)
    s = c - A.T @ y
    dx = jnp.maximum(-1.5 * jnp.min(x), 0.0) + 1e-2     # (+1e-2: c = 0 gives s = 0)
    ds = jnp.maximum(-1.5 * jnp.min(s), 0.0) + 1e-2
    x, s = x + dx, s + ds
    xs = x @ s
    x = x + 0.5 * xs / jnp.maximum(jnp.sum(s), 1e-300)
    s = s + 0.5 * xs / jnp.maximum(jnp.sum(x), 1e-300)
    x = jnp.maximum(x, 1e-12)
    s = jnp.maximum(s, 1e-12)
    nb, nc = 1.0 + jnp.linalg.norm(b), 1.0 + jnp.linalg.norm(c)

    def measures(x, y, s):
        rp = b - A @ x
        rd = c - A.T @ y - s
        pobj, dobj = c @ x, b @ y
        gap = jnp.abs(pobj - dobj) / (1.0 + jnp.abs(pobj))
        return rp, rd, jnp.maximum(jnp.maximum(jnp.linalg.norm(rp) / nb,
                                               jnp.linalg.norm(rd) / nc), gap)

    def cond(state):
        x, y, s, k, err = state
        return (err > eps) & (k < max_iter) & jnp.isfinite(err)

    def body(state):
        x, y, s, k, _ = state
        rp, rd, _ = measures(x, y, s)
        d = x / s
        mu = (x @ s) / K

        def direction(rc):
            dy = normal_solve(d, rp - A @ (rc / s) + A @ (d * rd))
            ds_ = rd - A.T @ dy
            dx_ = (rc - x * ds_) / s
            return dx_, dy, ds_

        dxa, dya, dsa = direction(-x * s)                         # predictor (affine)
        ap, ad = _step_to_boundary(x, dxa), _step_to_boundary(s, dsa)
        mu_aff = ((x + ap * dxa) @ (s + ad * dsa)) / K
        sigma = (mu_aff / mu) ** 3
        dx_, dy, ds_ = direction(-x * s - dxa * dsa + sigma * mu)  # corrector
        ap = 0.995 * _step_to_boundary(x, dx_)
        ad = 0.995 * _step_to_boundary(s, ds_)
        x = jnp.maximum(x + ap * dx_, 1e-300)
        y = y + ad * dy
        s = jnp.maximum(s + ad * ds_, 1e-300)
        return x, y, s, k + 1, measures(x, y, s)[2]

    err0 = measures(x, y, s)[2]
    x, y, s, k, err = jax.lax.while_loop(cond, body, (x, y, s, jnp.asarray(0), err0))
    status = jnp.where(err <= eps, Status.SOLVED.value, Status.MAX_ITER.value)
    status = jnp.where(jnp.isfinite(err), status, Status.NUMERICAL_ERROR.value)
    ok = status == Status.SOLVED.value
    nan = jnp.asarray(jnp.nan, dt)
    x = jnp.where(ok, x, nan)
    y = jnp.where(ok, y * cs / rs, nan)
    return StdLPSolution(x, y, jnp.where(ok, cs * (c @ x), nan), status, k)


def solve_std_lp(c: Float[Arr, "*batch K"], A: Float[Arr, "*batch m K"],
                 b: Float[Arr, "*batch m"], eps: float = 1e-9,
                 max_iter: int = 60) -> StdLPSolution:
    """min c'x s.t. A x = b, x >= 0 for a batch (leading axes of c, A, b broadcast; A may be
    shared [m, K]). One vmapped call; jit it at the caller (eps, max_iter static)."""
    c, A, b = jnp.asarray(c), jnp.asarray(A), jnp.asarray(b)
    if A.ndim < 2 or c.shape[-1] != A.shape[-1] or b.shape[-1] != A.shape[-2]:
        raise ValueError(f"solve_std_lp: arguments 'c' [*, K], 'A' [*, m, K], 'b' [*, m] "
                         f"disagree: got {c.shape}, {A.shape}, {b.shape}")
    batch = jnp.broadcast_shapes(c.shape[:-1], A.shape[:-2], b.shape[:-1])
    m, K = A.shape[-2:]
    c = jnp.broadcast_to(c, batch + (K,)).reshape(-1, K)
    b = jnp.broadcast_to(b, batch + (m,)).reshape(-1, m)
    if A.ndim == 2:
        sol = jax.vmap(lambda c_, b_: _solve_one(c_, A, b_, eps, max_iter))(c, b)
    else:
        A = jnp.broadcast_to(A, batch + (m, K)).reshape(-1, m, K)
        sol = jax.vmap(lambda c_, A_, b_: _solve_one(c_, A_, b_, eps, max_iter))(c, A, b)
    return StdLPSolution(*(f.reshape(batch + f.shape[1:]) for f in sol))


solve_std_lp_jit = jax.jit(solve_std_lp, static_argnames=("eps", "max_iter"))
