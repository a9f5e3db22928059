"""Dynamical systems: linear `x+ = A x + B u (+ w)` and nonlinear `x+ = f(x, u)` (4.1)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jlmpc._checks import check_finite, check_float, check_shape


class LinearSystem(NamedTuple):
    """`x+ = A x + B u + w` with A [n, n], B [n, m]; `w` (default 0) is an additive
    disturbance, kept as an argument of `step` so Chapter 6's systems use the same type."""

    A: jax.Array
    B: jax.Array

    @property
    def n(self) -> int:
        return self.A.shape[-1]

    @property
    def m(self) -> int:
        return self.B.shape[-1]

    def step(self, x, u, w=None):
        """x [n], u [m] -> x+ [n]."""
        x_next = self.A @ x + self.B @ u
        return x_next if w is None else x_next + w

    def linearize(self, x, u):
        """(A, B, c) with x+ ~= A x + B u + c; exact for a linear system (c = 0)."""
        return self.A, self.B, jnp.zeros_like(x)


def linear_system(A, B) -> LinearSystem:
    """Validated constructor: A [n, n], B [n, m], floating and finite."""
    A, B = jnp.asarray(A), jnp.asarray(B)
    if A.ndim != 2:
        raise ValueError(f"linear_system: argument 'A' must be a matrix (n, n), got shape "
                         f"{A.shape}")
    n = A.shape[0]
    check_shape("A", A, (n, n), "linear_system")
    if B.ndim == 1:
        raise ValueError(f"linear_system: argument 'B' must be a matrix ({n}, m), got shape "
                         f"{B.shape}; use B[:, None] for one input")
    check_shape("B", B, (n, None), "linear_system")
    for name, M in (("A", A), ("B", B)):
        check_float(name, M, "linear_system")
        check_finite(name, M, "linear_system")
    return LinearSystem(A, B)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class NonlinearSystem:
    """`x+ = f(x, u)` with f a pure JAX function [n], [m] -> [n]; `f`, `n`, `m` are static."""

    f: Callable = field(metadata=dict(static=True))
    n: int = field(metadata=dict(static=True))
    m: int = field(metadata=dict(static=True))

    def step(self, x, u, w=None):
        x_next = self.f(x, u)
        return x_next if w is None else x_next + w

    def linearize(self, x, u):
        """(A, B, c) with f(x', u') ~= A x' + B u' + c around (x, u), by `jax.jacfwd`."""
        A, B = jax.jacfwd(self.f, argnums=(0, 1))(x, u)
        c = self.f(x, u) - A @ x - B @ u
        return A, B, c
