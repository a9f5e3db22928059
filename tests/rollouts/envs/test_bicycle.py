"""The dynamic bicycle model with Pacejka tyres: limits, consistency of the two frames."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rollouts.envs import bicycle as bic
from rollouts.envs import track as trk

P = bic.BicycleParams()
step = jax.jit(bic.step, static_argnums=(4, 5))
step_global = jax.jit(bic.step_global, static_argnums=(3, 4))


def test_straight_line_acceleration_is_the_command():
    g = jnp.array([1.0, 0, 0, 0, 0, 0])
    g1 = step_global(P, g, jnp.array([0.0, 1.5]), 0.1, 100)
    assert float(g1[0]) == pytest.approx(1.15, abs=1e-12)
    assert float(g1[4]) == pytest.approx(0.1 * 1.0 + 0.5 * 1.5 * 0.1**2, abs=1e-3)


def test_lateral_acceleration_never_exceeds_mu_g():
    # a_y = (F_yf cos delta + F_yr) / m <= 2 D / m = mu g for any slip, so also in simulation
    rng = np.random.default_rng(0)
    g = jnp.array([3.0, 0, 0, 0, 0, 0])
    worst = 0.0
    for _ in range(60):
        u = jnp.array([rng.uniform(-0.25, 0.25), rng.uniform(-0.7, 2.0)])
        fyf, fyr = bic.tyre_forces(P, g[:3], u)
        worst = max(worst, abs(float((fyf * jnp.cos(u[0]) + fyr) / P.m)))
        g = step_global(P, g, u, 0.1, 100)
    assert worst <= P.mu * P.g
    assert bool(jnp.all(jnp.isfinite(g)))


def test_low_speed_turn_matches_kinematics():
    # at 0.5 m/s the tyres barely slip: steady yaw rate ~ v tan(delta) / (lf + lr)
    g = jnp.array([0.5, 0, 0, 0, 0, 0])
    for _ in range(30):
        g = step_global(P, g, jnp.array([0.1, 0.0]), 0.1, 100)
    assert float(g[2]) == pytest.approx(0.5 * np.tan(0.1) / 0.25, rel=0.05)


def test_curvilinear_and_global_frames_agree():
    # both frames integrate the same ODE with forward Euler: they differ by O(h) (more where a
    # step straddles a curvature jump), so the gap must shrink as the sub-step shrinks
    track = trk.oval()

    def gap(n_sub):
        x = jnp.array([1.5, 0.0, 0.0, 0.05, 0.2, 0.1])
        gx, gy, psi = trk.to_global(track, x[4], x[5], x[3])
        g = jnp.array([x[0], x[1], x[2], psi, gx, gy])
        for k in range(40):
            u = jnp.array([0.12 * np.sin(0.3 * k) + 0.1, 0.2])
            x, g = step(P, track, x, u, 0.1, n_sub), step_global(P, g, u, 0.1, n_sub)
        assert np.allclose(np.asarray(x[:3]), np.asarray(g[:3]), atol=1e-12)  # same velocities
        s, ey, epsi = trk.to_curvilinear(track, g[4], g[5], g[3])
        return np.abs([float(jnp.mod(x[4], track.length) - s), float(x[5] - ey),
                       float(x[3] - epsi)])

    coarse, fine = gap(100), gap(400)
    assert np.all(coarse < 0.02)
    assert np.all(fine < 0.5 * coarse)


def test_vmap_equals_unbatched():
    track = trk.oval()
    rng = np.random.default_rng(2)
    xs = jnp.asarray(np.c_[rng.uniform(0.5, 3, 8), rng.uniform(-0.1, 0.1, (8, 3)),
                           rng.uniform(0, 13, 8), rng.uniform(-0.3, 0.3, 8)])
    us = jnp.asarray(np.c_[rng.uniform(-0.25, 0.25, 8), rng.uniform(-0.7, 2, 8)])
    batched = jax.jit(jax.vmap(lambda x, u: bic.step(P, track, x, u)))(xs, us)
    for i in range(8):
        single = step(P, track, xs[i], us[i], 0.1, 100)
        assert np.allclose(np.asarray(batched[i]), np.asarray(single), rtol=1e-12, atol=1e-12)
