"""Implicit differentiation of the QP's KKT conditions on the active set (fixed shapes,
masks), for a custom VJP of (x, y, obj) with respect to (P, q, A, l, u).

At a solution with active-set mask m (lower rows `lo`, upper rows `up`, m = lo | up):

    P x + q + A' y = 0,     m_i (A_i x - b_i) = 0,     (1 - m_i) y_i = 0,

b_i = u_i on upper-active rows and l_i on lower-active ones. Differentiating,

    K [dx; dy] = -[dP x + dq + dA' y;  m o (dA x - db)],   K = [[P, A' M], [M A, -(I - M)]],

K symmetric, so a VJP is one solve with K. Where K is singular (degenerate points: linearly
dependent active rows, P singular on the active null space) the solve is regularised by
delta ~ eps^(3/4) with two refinement steps, which returns a minimum-norm-like answer rather
than NaN; at weakly active rows (y_i = 0 and slack 0) the mask picks one one-sided derivative.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.scipy.linalg import lu_factor, lu_solve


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


def factor_cotangent(f, gP, gA):
    """The cotangent of a factor pytree with raw fields P, A (every other leaf zero: the
    scaled and factored parts are stop_gradient-ed set-up data)."""
    zeros = jax.tree_util.tree_map(jnp.zeros_like, f)
    return dataclasses.replace(zeros, P=gP.astype(f.P.dtype), A=gA.astype(f.A.dtype))


def cotangent_like(gv, v):
    """gv cast and shaped like the primal input v (a cotangent must match it)."""
    return jnp.asarray(gv).astype(jnp.result_type(v)).reshape(jnp.shape(v))
