"""The affine time-varying model (9.15)-(9.17), Section 9.3.3."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jlmpc.racing.identify import velocity_step
from jlmpc.racing.sysid import VelocityModels, kinematics_jacobian
from rollouts.envs import bicycle as bic

# Structural nonzeros of A_k and B_k in (9.16): velocity rows depend on (v_x, v_y, w_z),
# kinematic rows on the whole state; a drives v_x, delta drives v_y and w_z.
A_PATTERN = tuple((i, c) for i in range(3) for c in range(3)) + \
    tuple((i, c) for i in range(3, 6) for c in range(6))
B_PATTERN = ((0, 1), (1, 0), (2, 0))
# The identified bicycle's velocity rows depend on both inputs (delta enters dv_x through the
# front tyre force, a enters dv_y, dw_z within the step through v_x).
B_PATTERN_FULL = tuple((i, j) for i in range(3) for j in range(2))


class ATVModel(NamedTuple):
    """x_{k+1} = A[k] x_k + B[k] u_k + C[k] (9.15): A [N, n, n], B [N, n, 2], C [N, n]."""

    A: jax.Array
    B: jax.Array
    C: jax.Array


def atv_model(x_bar, curvature_bar, models: VelocityModels, dt, kin=None) -> ATVModel:
    """(9.16)-(9.17) from linearisation points x_bar [N, n], their curvatures kappa(s_bar)
    [N] and the velocity regressions `models` (gamma [N, 3, 5]) at the same points.

    Velocity rows: A = Gamma_{1:3}, B = Gamma_4 (a -> v_x; delta -> v_y, w_z), C = Gamma_5.
    Kinematic rows (e_psi, s, e_y): the exact Jacobian of (9.12) and C = f(x_bar) - J x_bar;
    `kin` = (f [N, 3], J [N, 3, 6]) replaces them (e.g. the sub-stepped kinematics; then
    curvature_bar is unused).
    """
    if kin is None:
        f, jac = jax.vmap(kinematics_jacobian, in_axes=(0, 0, None))(x_bar, curvature_bar, dt)
    else:
        f, jac = kin
    g = models.gamma
    N, n = x_bar.shape
    A = jnp.zeros((N, n, n), x_bar.dtype)
    A = A.at[:, 0:3, 0:3].set(g[:, :, 0:3]).at[:, 3:6, :].set(jac)
    B = jnp.zeros((N, n, 2), x_bar.dtype)
    B = B.at[:, 0, 1].set(g[:, 0, 3]).at[:, 1, 0].set(g[:, 1, 3]).at[:, 2, 0].set(g[:, 2, 3])
    C = jnp.concatenate([g[:, :, 4], f - jnp.einsum("kij,kj->ki", jac, x_bar)], axis=1)
    return ATVModel(A, B, C)


def atv_model_bicycle(x_bar, u_bar, curvature_bar, params: bic.BicycleParams, dt,
                      n_sub: int = 100, kin=None) -> ATVModel:
    """(9.15)-(9.16) with the velocity rows of an identified bicycle model instead of the
    regression (9.13): at the linearisation points x_bar [N, n], u_bar [N, 2], the exact
    Jacobians (jax.jacfwd) of v_{k+1} = F(v_k, u_k) (`identify.velocity_step`):
    A = dF/dv, B = dF/du (both inputs: `B_PATTERN_FULL`), C = F(v_bar, u_bar) - A v_bar
    - B u_bar. Kinematic rows as in `atv_model` (curvature_bar [N], or `kin`)."""
    if kin is None:
        f, jac = jax.vmap(kinematics_jacobian, in_axes=(0, 0, None))(x_bar, curvature_bar, dt)
    else:
        f, jac = kin
    F = lambda v, u: velocity_step(params, v, u, dt, n_sub)  # noqa: E731
    v_bar = x_bar[:, :3]
    fv = jax.vmap(F)(v_bar, u_bar)
    Jv, Ju = jax.vmap(jax.jacfwd(F, argnums=(0, 1)))(v_bar, u_bar)
    N, n = x_bar.shape
    A = jnp.zeros((N, n, n), x_bar.dtype).at[:, 0:3, 0:3].set(Jv).at[:, 3:6, :].set(jac)
    B = jnp.zeros((N, n, 2), x_bar.dtype).at[:, 0:3, :].set(Ju)
    Cv = fv - jnp.einsum("kij,kj->ki", Jv, v_bar) - jnp.einsum("kij,kj->ki", Ju, u_bar)
    C = jnp.concatenate([Cv, f - jnp.einsum("kij,kj->ki", jac, x_bar)], axis=1)
    return ATVModel(A, B, C)
