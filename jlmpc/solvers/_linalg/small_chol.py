"""Cholesky factorisation and solves of small SPD matrices as unrolled scalar arithmetic.

Under `vmap`, `jnp.linalg.cholesky` / `cho_solve` on a batch of small matrices become one
LAPACK call per matrix on the CPU (microseconds each: the whole cost of an interior-point
iteration on an MPC QP with a handful of free variables after `_eq_elim`). Written out
entry by entry, the factorisation and the two triangular solves are elementwise operations
on the batch axis, which XLA fuses. O(n^3 / 6) scalar operations: for n <= `MAX_N` only.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax.scipy.linalg import cho_solve

MAX_N = 8


def factor(M):
    """L [n, n] lower with L L' = M [n, n] (NaN where M is not positive definite)."""
    n = M.shape[0]
    if n > MAX_N:
        return jnp.linalg.cholesky(M)
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = jnp.sqrt(M[j, j] - sum((L[j][k] ** 2 for k in range(j)), jnp.zeros((), M.dtype)))
        L[j][j] = d
        for i in range(j + 1, n):
            s = sum((L[i][k] * L[j][k] for k in range(j)), jnp.zeros((), M.dtype))
            L[i][j] = (M[i, j] - s) / d
    zero = jnp.zeros((), M.dtype)
    return jnp.stack([jnp.stack([L[i][j] if j <= i else zero for j in range(n)])
                      for i in range(n)])


def solve(L, b):
    """x [n] with L L' x = b [n]."""
    n = L.shape[0]
    if n > MAX_N:
        return cho_solve((L, True), b)
    y = []
    for i in range(n):  # L y = b
        y.append((b[i] - sum((L[i, k] * y[k] for k in range(i)), jnp.zeros((), b.dtype)))
                 / L[i, i])
    x = [None] * n
    for i in reversed(range(n)):  # L' x = y
        x[i] = (y[i] - sum((L[k, i] * x[k] for k in range(i + 1, n)), jnp.zeros((), b.dtype))
                ) / L[i, i]
    return jnp.stack(x)
