"""The dynamic bicycle model with Pacejka-style lateral tyre forces (the model behind (9.1)).

As in the public racing code the thesis points to (Section 9.4): forward-Euler integration
with a fine step inside each control period, lateral forces
F_y = D sin(C arctan(B alpha)) with D = mu m g / 2 per axle, no longitudinal tyre model (the
command `a` is applied directly as longitudinal acceleration) and no drag.

State conventions: x = [v_x, v_y, w_z, e_psi, s, e_y] (9.1) on a track, or
g = [v_x, v_y, w_z, psi, X, Y] in the global frame; u = [delta, a].
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from rollouts.envs import track as trk


class BicycleParams(NamedTuple):
    """Vehicle and tyre parameters (BARC figures of the public racing code)."""

    m: float = 1.98  # mass [kg]
    lf: float = 0.125  # CoG to front axle [m]
    lr: float = 0.125  # CoG to rear axle [m]
    iz: float = 0.024  # yaw inertia [kg m^2]
    mu: float = 0.8  # friction coefficient in D = mu m g / 2
    b: float = 1.0  # Pacejka stiffness factor B (front = rear)
    c: float = 1.25  # Pacejka shape factor C
    g: float = 9.81


def tyre_forces(p: BicycleParams, v, u):
    """Front and rear lateral forces (F_yf, F_yr) [N] for v = [v_x, v_y, w_z], u = [delta, a]."""
    vx, vy, wz = v[0], v[1], v[2]
    delta = u[0]
    d = p.mu * p.m * p.g / 2.0
    alpha_f = delta - jnp.arctan2(vy + p.lf * wz, vx)
    alpha_r = -jnp.arctan2(vy - p.lr * wz, vx)
    fyf = d * jnp.sin(p.c * jnp.arctan(p.b * alpha_f))
    fyr = d * jnp.sin(p.c * jnp.arctan(p.b * alpha_r))
    return fyf, fyr


def velocity_rates(p: BicycleParams, v, u):
    """d/dt [v_x, v_y, w_z] of the dynamic bicycle model; v: (3,), u: (2,) -> (3,)."""
    vx, vy, wz = v[0], v[1], v[2]
    delta, a = u[0], u[1]
    fyf, fyr = tyre_forces(p, v, u)
    return jnp.stack([
        a - fyf * jnp.sin(delta) / p.m + wz * vy,
        (fyf * jnp.cos(delta) + fyr) / p.m - wz * vx,
        (p.lf * fyf * jnp.cos(delta) - p.lr * fyr) / p.iz,
    ])


def curvilinear_rates(kappa, x):
    """d/dt [e_psi, s, e_y]: the continuous kinematics behind (9.12); x: (6,) -> (3,)."""
    vx, vy, wz, epsi, _, ey = x[0], x[1], x[2], x[3], x[4], x[5]
    sdot = (vx * jnp.cos(epsi) - vy * jnp.sin(epsi)) / (1.0 - kappa * ey)
    return jnp.stack([wz - sdot * kappa, sdot, vx * jnp.sin(epsi) + vy * jnp.cos(epsi)])


def step(p: BicycleParams, track: trk.Track, x, u, dt: float = 0.1, n_sub: int = 100):
    """x_{t+1} = f(x_t, u_t) of (9.1) on `track`; x: (6,), u: (2,) -> (6,).

    n_sub forward-Euler steps of dt / n_sub (the public code: 1 ms inside 0.1 s).
    """
    h = dt / n_sub

    def body(_, x):
        dv = velocity_rates(p, x[:3], u)
        dk = curvilinear_rates(trk.curvature(track, x[4]), x)
        return x + h * jnp.concatenate([dv, dk])

    return jax.lax.fori_loop(0, n_sub, body, jnp.asarray(x))


def step_global(p: BicycleParams, g, u, dt: float = 0.1, n_sub: int = 100):
    """The same model in the global frame; g = [v_x, v_y, w_z, psi, X, Y]: (6,) -> (6,)."""
    h = dt / n_sub

    def body(_, g):
        vx, vy, psi = g[0], g[1], g[3]
        dv = velocity_rates(p, g[:3], u)
        dpos = jnp.stack([g[2], vx * jnp.cos(psi) - vy * jnp.sin(psi),
                          vx * jnp.sin(psi) + vy * jnp.cos(psi)])
        return g + h * jnp.concatenate([dv, dpos])

    return jax.lax.fori_loop(0, n_sub, body, jnp.asarray(g))
