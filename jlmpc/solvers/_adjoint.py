"""The one adjoint of the JAX solvers: implicit differentiation of the KKT conditions at the
returned solution (`ImplicitKKT`), a custom VJP around ANY JAX solver object's `solve` or
`solve_batch`, so every JAX solver (the ADMM, the interior point, either with the equality
rows eliminated) is differentiable with respect to P, q, A, l, u, whatever its iterations.

At a solution with active-set mask m (lower rows `lo`, upper rows `up`, m = lo | up):

    P x + q + A' y = 0,     m_i (A_i x - b_i) = 0,     (1 - m_i) y_i = 0,

b_i = u_i on upper-active rows and l_i on lower-active ones. Differentiating,

    K [dx; dy] = -[dP x + dq + dA' y;  m o (dA x - db)],   K = [[P, A' M], [M A, -(I - M)]],

K symmetric, so a VJP is one solve with K. Where K is singular (degenerate points: linearly
dependent active rows, P singular on the active null space) the solve is regularised by
delta ~ eps^(3/4) with two refinement steps, which returns a minimum-norm-like answer rather
than NaN; at weakly active rows (y_i = 0 and slack 0) the mask picks one one-sided derivative.
The solver supplies the masks (its own active-set rule); the state's raw `P` and `A` fields
receive the cotangents (every other leaf of the state is set-up data: zero). A batched solve
sharing one state sums the per-problem cotangents of P and A. Warm starts get zero cotangents;
the statistics are not differentiated.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import lu_factor, lu_solve

from jlmpc.solvers._linalg.precision import highest


def kkt_vjp(P, A, q, x, y, lo, up, gx, gy, gobj):
    """Cotangents (gP, gq, gA, gl, gu) of a QP solution.

    P [nz, nz], A [nc, nz], q [nz], x [nz], y [nc], lo/up [nc] bool; gx [nz], gy [nc],
    gobj [] the output cotangents. gP is symmetric (P is a symmetric parameter)."""
    dt = x.dtype
    nz = x.shape[0]
    m = (lo | up).astype(dt)
    gx_eff = gx + gobj * (P @ x + q)
    K = jnp.block([[P, A.T * m[None, :]], [m[:, None] * A, -jnp.diag(1.0 - m)]])
    scale = jnp.maximum(1.0, jnp.max(jnp.abs(K)))
    delta = scale * jnp.finfo(dt).eps ** 0.75
    reg = jnp.concatenate([jnp.full((nz,), delta, dt), -delta * m])
    lu = lu_factor(K + jnp.diag(reg))
    g = jnp.concatenate([gx_eff, m * gy])
    w = lu_solve(lu, g)
    for _ in range(2):
        w = w + lu_solve(lu, g - K @ w)
    wx, wy = w[:nz], m * w[nz:]
    gq = -wx + gobj * x
    gP = -0.5 * (jnp.outer(wx, x) + jnp.outer(x, wx)) + 0.5 * gobj * jnp.outer(x, x)
    gA = -(jnp.outer(y, wx) + jnp.outer(wy, x))
    gu = jnp.where(up, wy, 0.0)
    gl = jnp.where(lo, wy, 0.0)
    return gP, gq, gA, gl, gu


def _zero_cotangent(a):
    a = jnp.asarray(a)
    if jnp.issubdtype(a.dtype, jnp.inexact):
        return jnp.zeros_like(a)
    return np.zeros(a.shape, jax.dtypes.float0)


def state_cotangent(state, gP, gA):
    """The cotangent of a solver state pytree with raw fields P, A (every other leaf zero)."""
    zeros = jax.tree_util.tree_map(_zero_cotangent, state)
    return dataclasses.replace(zeros, P=gP.astype(state.P.dtype), A=gA.astype(state.A.dtype))


def _like(gv, v):
    """gv cast and shaped like the primal input v (a cotangent must match it)."""
    return jnp.asarray(gv).astype(jnp.result_type(v)).reshape(jnp.shape(v))


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def _solve(solver, batched: bool, state, q, l, u, x0, y0):
    fn = solver.solve_batch if batched else solver.solve
    return fn(state, q, l, u, x0, y0)[0]


def _fwd(solver, batched, state, q, l, u, x0, y0):
    fn = solver.solve_batch if batched else solver.solve
    sol, (lo, up) = fn(state, q, l, u, x0, y0)
    return sol, (state, q, sol.x, sol.y, lo, up, l, u, x0, y0)


@highest
def _bwd(solver, batched, res, g):
    state, q, x, y, lo, up, l, u, x0, y0 = res
    dt = x.dtype
    P, A = state.P, state.A

    def one(q, x, y, lo, up, gx, gy, gobj):
        return kkt_vjp(P, A, q, x, y, lo, up, gx, gy, gobj)

    args = (jnp.asarray(q, dt), x, y, lo, up, g.x.astype(dt), g.y.astype(dt),
            jnp.asarray(g.obj, dt))
    if batched:
        gP, gq, gA, gl, gu = jax.vmap(one)(*args)
        gP, gA = gP.sum(0), gA.sum(0)
    else:
        gP, gq, gA, gl, gu = one(*args)
    return (state_cotangent(state, gP, gA), _like(gq, q), _like(gl, l), _like(gu, u),
            jnp.zeros_like(x0), jnp.zeros_like(y0))


_solve.defvjp(_fwd, _bwd)


@dataclasses.dataclass(frozen=True)
class ImplicitKKT:
    """The implicit adjoint (module docstring): the default, and so far the only, adjoint."""

    def apply(self, solver, batched: bool, state, q, l, u, x0, y0):
        """solver.solve(_batch)(state, q, l, u, x0, y0) with the implicit VJP; a Solution."""
        return _solve(solver, batched, state, q, l, u, x0, y0)
