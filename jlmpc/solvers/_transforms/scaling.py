"""Ruiz equilibration of the canonical QP (OSQP's scheme), done once per factorisation.

The scaled problem is  P~ = c D P D,  q~ = c D q,  A~ = E A D,  l~ = E l,  u~ = E u,
with D [nz] and E [nc] positive diagonals and c > 0 a cost scale. Scaling multiplies
entries, so exact zeros (the sparsity structure) are preserved. The cost scale uses P only
(not q), so one scaling serves every q of a batch that shares P and A.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import lax

_MIN_SCALING = 1e-4
_MAX_SCALING = 1e4


class Scaling(NamedTuple):
    """D [nz], E [nc], c []: x = D x~, y = E y~ / c (unscaled from scaled)."""

    D: object
    E: object
    c: object


def _limit(v):
    """Norms below MIN_SCALING (empty rows/columns) are left unscaled; large ones clipped."""
    return jnp.where(v < _MIN_SCALING, 1.0, jnp.minimum(v, _MAX_SCALING))


def ruiz(P, A, iters: int) -> tuple[object, object, Scaling]:
    """Equilibrates the KKT matrix [[P, A'], [A, 0]] in the infinity norm.

    Args: P [nz, nz], A [nc, nz]; iters: number of Ruiz passes (0 = no scaling).
    Returns: (P~ [nz, nz], A~ [nc, nz], Scaling).
    """
    nz, nc = P.shape[0], A.shape[0]
    dt = P.dtype
    D = jnp.ones((nz,), dt)
    E = jnp.ones((nc,), dt)
    c = jnp.ones((), dt)
    def one_pass(_, carry):
        P, A, D, E = carry
        col = jnp.max(jnp.abs(P), axis=0, initial=0.0)
        col = jnp.maximum(col, jnp.max(jnp.abs(A), axis=0, initial=0.0))
        row = jnp.max(jnp.abs(A), axis=1, initial=0.0)
        dD = 1.0 / jnp.sqrt(_limit(col))
        dE = 1.0 / jnp.sqrt(_limit(row))
        P = dD[:, None] * P * dD[None, :]
        A = dE[:, None] * A * dD[None, :]
        return P, A, D * dD, E * dE

    if iters:
        P, A, D, E = lax.fori_loop(0, iters, one_pass, (P, A, D, E))
        # cost scale from P alone (q differs across a batch): the mean infinity norm of the
        # nonzero columns of P~ becomes 1 (columns of LP variables, zero, are ignored)
        col = jnp.max(jnp.abs(P), axis=0, initial=0.0)
        cnt = jnp.maximum(jnp.sum(col > 0), 1)
        c = 1.0 / _limit(jnp.sum(col) / cnt.astype(col.dtype))
        P = c * P
    return P, A, Scaling(D.astype(dt), E.astype(dt), c.astype(dt))
