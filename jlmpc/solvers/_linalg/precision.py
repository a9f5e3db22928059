"""Full-precision matrix products inside the JAX solvers.

On GPUs with tensor cores JAX's default float32 matmul precision is TF32 (about 1e-3
relative): an ADMM or interior point whose tolerance is 1e-4 then stalls (measured on an
H100: mean 1,700 ADMM iterations instead of 24). The solvers trace their bodies under
`jax.default_matmul_precision("highest")`, whatever the caller's setting; float64 is not
affected.
"""

from __future__ import annotations

import functools

import jax


def highest(fn):
    """Decorator: trace `fn` with full-precision matmuls."""
    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.default_matmul_precision("highest"):
            return fn(*args, **kwargs)

    return wrapped
