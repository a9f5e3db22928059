"""Stage costs h(x, u) (4.5a)."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from jlmpc._checks import check_finite, check_psd, check_shape


class QuadraticCost(NamedTuple):
    """h(x, u) = (x - x_ref)' Q (x - x_ref) + (u - u_ref)' R (u - u_ref), as in (4.25a).

    Q [n, n] PSD, R [m, m] PD, x_ref [n] (the goal x_F), u_ref [m]."""

    Q: object
    R: object
    x_ref: object
    u_ref: object

    def __call__(self, x, u):
        dx, du = x - self.x_ref, u - self.u_ref
        return dx @ self.Q @ dx + du @ self.R @ du

    def terminal(self, x):
        """h(x, u_ref): the cost of a state at rest, used for the last stored state (4.10)."""
        dx = x - self.x_ref
        return dx @ self.Q @ dx


def quadratic_cost(Q, R, x_ref=None, u_ref=None) -> QuadraticCost:
    """Validated quadratic cost; Q must be PSD and R positive definite."""
    Q, R = jnp.atleast_2d(jnp.asarray(Q, dtype=float)), jnp.atleast_2d(jnp.asarray(R, dtype=float))
    n, m = Q.shape[0], R.shape[0]
    check_shape("Q", Q, (n, n), "quadratic_cost")
    check_shape("R", R, (m, m), "quadratic_cost")
    for name, M in (("Q", Q), ("R", R)):
        check_finite(name, M, "quadratic_cost")
    check_psd("Q", Q, "quadratic_cost")
    check_psd("R", R, "quadratic_cost", definite=True)
    x_ref = jnp.zeros(n) if x_ref is None else jnp.asarray(x_ref, dtype=float)
    u_ref = jnp.zeros(m) if u_ref is None else jnp.asarray(u_ref, dtype=float)
    check_shape("x_ref", x_ref, (n,), "quadratic_cost")
    check_shape("u_ref", u_ref, (m,), "quadratic_cost")
    return QuadraticCost(Q, R, x_ref, u_ref)
