"""Cholesky factor and its inverse of a medium SPD matrix by small blocks, in plain array
operations (matrix products and unrolled scalar arithmetic on 8 x 8 blocks).

For a batch of matrices on an accelerator (the interior point's normal matrices, n ~ 80,
B ~ 1000), a library Cholesky followed by triangular solves is a chain of library calls per
iteration; here the right-looking block algorithm is ceil(n / 8) steps of batched products,
which XLA fuses and maps to batched GEMMs, and the inverse factor comes out of the same
blocks, so the solves become two products (`IPMSettings(blocked_factor=True)`). O(n^3 / 3)
work, as the library's factor plus inverse.
"""

from __future__ import annotations

import jax.numpy as jnp

from jlmpc.solvers._linalg import small_chol

BLOCK = small_chol.MAX_N


def _tri_inverse(L):
    """X [b, b] = L^{-1} of a small lower-triangular L [b, b], unrolled (forward
    substitution on the columns of the identity)."""
    b = L.shape[0]
    zero = jnp.zeros((), L.dtype)
    X = [[zero] * b for _ in range(b)]
    for i in range(b):
        X[i][i] = 1.0 / L[i, i]
        for j in range(i):
            s = sum((L[i, k] * X[k][j] for k in range(j, i)), zero)
            X[i][j] = -s * X[i][i]
    return jnp.stack([jnp.stack(row) for row in X])


def factor_inverse(M):
    """(L, L^{-1}), both [n, n] lower triangular, with L L' = M [n, n] SPD (NaN where M is not
    positive definite). Right-looking blocked Cholesky with BLOCK x BLOCK diagonal blocks
    (M is padded with an identity to a multiple of BLOCK), then the inverse by block forward
    substitution, row block by row block: (L^{-1})_i = L_ii^{-1} (I_i - L_{i,<i} (L^{-1})_{<i})."""
    n = M.shape[0]
    b = BLOCK
    N = -(-n // b) * b
    dt = M.dtype
    if N > n:
        pad = N - n
        M = jnp.block([[M, jnp.zeros((n, pad), dt)],
                       [jnp.zeros((pad, n), dt), jnp.eye(pad, dtype=dt)]])
    T = M
    diag_inv, cols = [], []
    for k in range(0, N, b):
        L11 = small_chol.factor(T[:b, :b])
        L11i = _tri_inverse(L11)
        L21 = T[b:, :b] @ L11i.T
        T = T[b:, b:] - L21 @ L21.T
        diag_inv.append(L11i)
        cols.append(jnp.concatenate([jnp.zeros((k, b), dt), L11, L21], axis=0))
    L = jnp.concatenate(cols, axis=1)
    rows = []
    for i, k in enumerate(range(0, N, b)):
        E = jnp.zeros((b, N), dt).at[:, k:k + b].set(jnp.eye(b, dtype=dt))
        if k:
            Xprev = jnp.concatenate(rows, axis=0)          # [(L^{-1})_{<i}] [k, N]
            E = E - L[k:k + b, :k] @ Xprev
        rows.append(diag_inv[i] @ E)
    Li = jnp.concatenate(rows, axis=0)
    return L[:n, :n], Li[:n, :n]
