"""The FTOCP of `ocp.OCP` as a generic NLP in z: objective F(z), equalities c(z) = 0,
inequalities g(z) <= 0 and the box lb <= z <= ub. Pure JAX; used by the QP builder."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jlmpc.nlp.ocp import OCP, Bounds


def objective(ocp: OCP, z, p):
    """F(z) = sum_k l(x_k, u_k, p) + V(x_N, w, p)."""
    x, u, w = ocp.split(z)
    F = jnp.zeros((), z.dtype)
    if ocp.stage_cost is not None:
        F = F + jnp.sum(jax.vmap(lambda xk, uk: ocp.stage_cost(xk, uk, p))(x[:-1], u))
    if ocp.terminal_cost is not None:
        F = F + ocp.terminal_cost(x[-1], w, p)
    return F


def equalities(ocp: OCP, z, x0, p):
    """c(z) = [x_0 - x0, x_{k+1} - f(x_k, u_k, p) (k = 0..N-1), e(x_N, w, p)]."""
    x, u, w = ocp.split(z)
    pred = jax.vmap(lambda xk, uk: ocp.dynamics(xk, uk, p))(x[:-1], u)
    parts = [x[0] - x0, (x[1:] - pred).reshape(-1)]
    if ocp.terminal_eq is not None:
        parts.append(jnp.atleast_1d(ocp.terminal_eq(x[-1], w, p)))
    return jnp.concatenate(parts)


def inequalities(ocp: OCP, z, p):
    """g(z) = [g(x_k, u_k) (k = 0..N-1), h(x_k) (k = 1..N, or 1..N-1 when not
    `ocp.state_ineq_at_N`), c(x_N, w)] (all <= 0)."""
    x, u, w = ocp.split(z)
    parts = [jnp.zeros((0,), z.dtype)]
    if ocp.stage_ineq is not None:
        parts.append(jax.vmap(lambda xk, uk: jnp.atleast_1d(ocp.stage_ineq(xk, uk, p)))(
            x[:-1], u).reshape(-1))
    xs = x[1:] if ocp.state_ineq_at_N else x[1:-1]
    if ocp.state_ineq is not None and xs.shape[0] > 0:
        parts.append(jax.vmap(lambda xk: jnp.atleast_1d(ocp.state_ineq(xk, p)))(
            xs).reshape(-1))
    if ocp.terminal_ineq is not None:
        parts.append(jnp.atleast_1d(ocp.terminal_ineq(x[-1], w, p)))
    return jnp.concatenate(parts)


def box(ocp: OCP, bounds: Bounds):
    """(lb [nz], ub [nz]); x_0's box is dropped (x_0 is fixed by the first equalities)."""
    n = ocp.n
    x_lb = bounds.x_lb.at[0].set(-jnp.inf)
    x_ub = bounds.x_ub.at[0].set(jnp.inf)
    lb = jnp.concatenate([x_lb.reshape(-1), bounds.u_lb.reshape(-1), bounds.w_lb])
    ub = jnp.concatenate([x_ub.reshape(-1), bounds.u_ub.reshape(-1), bounds.w_ub])
    del n
    return lb, ub


def l1_violation(c, g):
    """||c||_1 + ||max(g, 0)||_1 of given constraint values: the merit function's measure
    (the box is not in it: the iterates keep it)."""
    return jnp.sum(jnp.abs(c)) + jnp.sum(jnp.maximum(g, 0.0))


def max_abs_violation(c, g):
    """max(|c|_inf, max(g, 0)) of given constraint values: the feasibility measure of the
    convergence test."""
    return jnp.maximum(jnp.max(jnp.abs(c), initial=0.0),
                       jnp.max(jnp.maximum(g, 0.0), initial=0.0))


def violation(ocp: OCP, z, x0, p):
    """||c(z)||_1 + ||max(g(z), 0)||_1 at z (`l1_violation` of the FTOCP's values)."""
    return l1_violation(equalities(ocp, z, x0, p), inequalities(ocp, z, p))


def max_violation(ocp: OCP, z, x0, p):
    """max(|c(z)|_inf, max(g(z), 0)) at z (`max_abs_violation` of the FTOCP's values)."""
    return max_abs_violation(equalities(ocp, z, x0, p), inequalities(ocp, z, p))
