"""Multi-step predictions of the racing models (Section 9.3): the identified dynamic bicycle
and the kernel local linear regression (9.13)-(9.14), with the same pose kinematics.

Both models predict the velocities v = (v_x, v_y, w_z) autonomously (neither depends on the
track-frame pose); the pose (e_psi, s, e_y) follows from the predicted velocities by the
sub-stepped kinematics (9.12) (`kinematics_substepped`) with the velocities held over each
step at the mean (v_k + v_{k+1}) / 2 of the step's predicted ends (trapezoidal; the racing
LMPC's ATV rows hold v_k, the thesis' Euler step: on the MJX car, whose yaw rate follows a
steering step within the period, holding v_k costs ~0.1 rad of e_psi per step under the
identification data's steering dither). The regression is re-fitted at every predicted
state, i.e. it is used as a nonlinear model (its local linear models, not one linearisation).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jlmpc.racing.config import RacingConfig
from jlmpc.racing.identify import velocity_step
from jlmpc.racing.sysid import kinematics_substepped, velocity_models
from rollouts.envs import bicycle as bic
from rollouts.envs import track as trk


def regression_velocity(gamma, v, u):
    """v_{k+1} of the local linear models gamma [..., 3, 5] (9.13) at v [..., 3], u [..., 2]
    (input a for v_x, delta for v_y and w_z) -> [..., 3]."""
    one = jnp.ones_like(v[..., :1])
    phi_a = jnp.concatenate([v, u[..., 1:2], one], axis=-1)
    phi_d = jnp.concatenate([v, u[..., 0:1], one], axis=-1)
    return jnp.stack([jnp.sum(gamma[..., 0, :] * phi_a, -1),
                      jnp.sum(gamma[..., 1, :] * phi_d, -1),
                      jnp.sum(gamma[..., 2, :] * phi_d, -1)], axis=-1)


def _pose(x, v_next, track, dt, kin_substeps):
    mid = jnp.concatenate([0.5 * (x[:, :3] + v_next), x[:, 3:]], axis=-1)
    pose = jax.vmap(kinematics_substepped, in_axes=(0, None, None, None))(
        mid, track, dt, kin_substeps)
    return jnp.concatenate([v_next, pose], axis=-1)


def bicycle_predict(p: bic.BicycleParams, track: trk.Track, x0, u, dt: float = 0.1,
                    n_sub: int = 100, kin_substeps: int = 10):
    """x_hat_1..x_hat_H [W, H, n] of the bicycle velocity model from x0 [W, n] under inputs
    u [W, H, 2]."""
    def body(x, uk):
        v = jax.vmap(velocity_step, in_axes=(None, 0, 0, None, None))(p, x[:, :3], uk, dt,
                                                                       n_sub)
        x = _pose(x, v, track, dt, kin_substeps)
        return x, x

    return jnp.swapaxes(jax.lax.scan(body, x0, jnp.swapaxes(u, 0, 1))[1], 0, 1)


def regression_predict(config: RacingConfig, track: trk.Track, x0, u, data_x, data_u,
                       data_xn, data_mask):
    """x_hat_1..x_hat_H [W, H, n] of the kernel regression (9.13)-(9.14) with the transitions
    data_x [D, n], data_u [D, 2], data_xn [D, n], data_mask [D] (config's P, h, Q, ridge),
    from x0 [W, n] under u [W, H, 2]; the local models are fitted at each predicted state."""
    def body(x, uk):
        m = velocity_models(x, data_x, data_u, data_xn, data_mask, config.num_neighbours,
                            config.bandwidth, config.sysid_weight, config.ridge)
        v = regression_velocity(m.gamma, x[:, :3], uk)
        x = _pose(x, v, track, config.dt, config.kinematic_substeps)
        return x, x

    return jnp.swapaxes(jax.lax.scan(body, x0, jnp.swapaxes(u, 0, 1))[1], 0, 1)
