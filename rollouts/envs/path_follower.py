"""Path following at low constant speed: the LMPC's iteration 0 (Section 9.4).

The thesis initialises the LMPC with laps of path following at about 1.2 m/s. Here a
proportional law in the curvilinear state, as the public racing code's PID
(delta = -0.6 e_y - 0.9 e_psi, a = 1.5 (v_ref - v_x)), plus a curvature feed-forward
delta_ff = arctan((l_f + l_r) kappa(s + preview)) so that the car holds the centreline on
arcs instead of settling at an offset.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from rollouts.envs import track as trk


class PathFollowerParams(NamedTuple):
    """Gains and targets (floats; a pytree, so they can be batched)."""

    v_ref: float = 1.2  # target speed [m/s]
    k_ey: float = 0.6  # [rad/m]
    k_epsi: float = 0.9  # [rad/rad]
    k_v: float = 1.5  # [1/s]
    wheelbase: float = 0.25  # l_f + l_r [m], for the feed-forward
    preview: float = 0.1  # look-ahead of the feed-forward [m]
    steer_max: float = 0.25  # |delta| bound [rad] (Section 10.4.2)
    a_min: float = -0.7  # [m/s^2]
    a_max: float = 2.0  # [m/s^2]


def path_follower(params: PathFollowerParams, track: trk.Track, x):
    """u = [delta, a] (2,) for state x = [v_x, v_y, w_z, e_psi, s, e_y] (6,)."""
    vx, epsi, s, ey = x[0], x[3], x[4], x[5]
    kappa = trk.curvature(track, s + params.preview)
    delta = jnp.arctan(params.wheelbase * kappa) - params.k_ey * ey - params.k_epsi * epsi
    a = params.k_v * (params.v_ref - vx)
    return jnp.stack([jnp.clip(delta, -params.steer_max, params.steer_max),
                      jnp.clip(a, params.a_min, params.a_max)])
