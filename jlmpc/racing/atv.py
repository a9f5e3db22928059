"""The affine time-varying model (9.15)-(9.17), Section 9.3.3."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jlmpc.racing.sysid import VelocityModels, kinematics_jacobian

# Structural nonzeros of A_k and B_k in (9.16): velocity rows depend on (v_x, v_y, w_z),
# kinematic rows on the whole state; a drives v_x, delta drives v_y and w_z.
A_PATTERN = tuple((i, c) for i in range(3) for c in range(3)) + \
    tuple((i, c) for i in range(3, 6) for c in range(6))
B_PATTERN = ((0, 1), (1, 0), (2, 0))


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
