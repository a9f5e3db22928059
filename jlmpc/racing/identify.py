"""Identification of the dynamic bicycle model's tyre and inertia parameters (Section 9.3's
alternative to the kernel regression) by gradient descent through the JAX bicycle model.

State parametrisation. In the Chapter 9 state x = [v_x, v_y, w_z, e_psi, s, e_y] the
velocity subsystem [v_x, v_y, w_z] of the dynamic bicycle (rollouts/envs/bicycle.py) does not
depend on the track-frame pose (e_psi, s, e_y): the pose follows from the velocities by the
kinematics (9.12), which hold no unknown parameter. So only the velocity map
v_{k+1} = F_theta(v_k, u_k) is identified, as the regression (9.13) identifies only the
velocity rows; the pose is predicted by the same sub-stepped kinematics for both models.

Parameters, all positive, optimised in log space (`BicycleTheta`): Pacejka B, C, the
friction coefficient mu of D = mu m g / 2 per axle, and the mass-normalised yaw inertia
I_z / m. The velocity rates depend on the mass only through D / m = mu g / 2 and
lf D / I_z = lf mu g / (2 I_z / m), so m itself is not identifiable and stays at the base
value; lf, lr (geometry) are fixed too.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.shapes import Arr, Float
from rollouts.envs import bicycle as bic


class BicycleTheta(NamedTuple):
    """The identified parameters (log space; scalars): log B, log C, log mu, log(I_z / m)."""

    log_b: Float[Arr, ""]
    log_c: Float[Arr, ""]
    log_mu: Float[Arr, ""]
    log_iz_per_m: Float[Arr, ""]


class Windows(NamedTuple):
    """H-step prediction windows of a recorded closed loop: x [W, H+1, n] the measured states
    x_t..x_{t+H}, u [W, H, 2] the applied inputs u_t..u_{t+H-1}."""

    x: Float[Arr, "windows h_plus_1 n"]
    u: Float[Arr, "windows h 2"]


def to_bicycle(theta: BicycleTheta, base: bic.BicycleParams = bic.BicycleParams()
               ) -> bic.BicycleParams:
    """The bicycle parameters of theta (m, lf, lr, g from `base`)."""
    return base._replace(b=jnp.exp(theta.log_b), c=jnp.exp(theta.log_c),
                         mu=jnp.exp(theta.log_mu), iz=base.m * jnp.exp(theta.log_iz_per_m))


def from_bicycle(p: bic.BicycleParams, dtype=None) -> BicycleTheta:
    """theta of bicycle parameters p (the inverse of `to_bicycle`)."""
    dt = dtype or jnp.result_type(float)
    return BicycleTheta(*(jnp.log(jnp.asarray(v, dt)) for v in
                          (p.b, p.c, p.mu, np.asarray(p.iz) / np.asarray(p.m))))


def velocity_step(p: bic.BicycleParams, v, u, dt: float = 0.1, n_sub: int = 100):
    """v_{k+1} = F(v_k, u_k) of the dynamic bicycle (n_sub forward-Euler sub-steps, as
    `bicycle.step`); v [3] = (v_x, v_y, w_z), u [2] = (delta, a) -> [3]."""
    h = dt / n_sub
    return jax.lax.fori_loop(0, n_sub, lambda _, v: v + h * bic.velocity_rates(p, v, u),
                             jnp.asarray(v))


def velocity_rollout(p: bic.BicycleParams, v0, u, dt: float = 0.1, n_sub: int = 100):
    """v_1..v_H from v0 [3] under inputs u [H, 2] -> [H, 3]."""
    def body(v, uk):
        v = velocity_step(p, v, uk, dt, n_sub)
        return v, v

    return jax.lax.scan(body, jnp.asarray(v0), u)[1]


def windows(states, inputs, horizon: int, starts) -> Windows:
    """Windows of `horizon` steps at the indices `starts` [W] of a closed loop: states [T, n],
    inputs [T-1, 2] (numpy). Every window must end inside the record."""
    states, inputs = np.asarray(states), np.asarray(inputs)
    starts = np.asarray(starts, int)
    if not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"windows: argument 'horizon' must be a positive int, got {horizon!r}")
    if states.ndim != 2 or inputs.shape != (states.shape[0] - 1, 2):
        raise ValueError(f"windows: arguments 'states' [T, n] and 'inputs' [T-1, 2] expected, "
                         f"got {states.shape} and {inputs.shape}")
    if starts.size == 0 or starts.min() < 0 or starts.max() + horizon >= states.shape[0]:
        raise ValueError(f"windows: argument 'starts' must be non-empty in "
                         f"[0, {states.shape[0] - 1 - horizon}], got range "
                         f"[{starts.min() if starts.size else None}, "
                         f"{starts.max() if starts.size else None}]")
    idx = starts[:, None] + np.arange(horizon + 1)[None]
    return Windows(jnp.asarray(states[idx]), jnp.asarray(inputs[idx[:, :-1]]))


def prediction_loss(theta: BicycleTheta, w: Windows, scale, base: bic.BicycleParams =
                    bic.BicycleParams(), dt: float = 0.1, n_sub: int = 100):
    """Mean squared H-step velocity prediction error, each component divided by scale [3]:
    1/(W H) sum_{windows, k=1..H} ||(v_hat_k - v_k) / scale||^2, v_hat rolled out from the
    window's measured v_0 under its inputs (H = 1: the one-step loss)."""
    p = to_bicycle(theta, base)
    pred = jax.vmap(velocity_rollout, in_axes=(None, 0, 0, None, None))(
        p, w.x[:, 0, :3], w.u, dt, n_sub)
    err = (pred - w.x[:, 1:, :3]) / jnp.asarray(scale, pred.dtype)[None, None]
    return jnp.mean(jnp.sum(err ** 2, axis=-1))


class FitResult(NamedTuple):
    """theta after the last step; losses [steps + 1] (the loss before each step and at the
    end); grad_norm [steps] (of the loss gradient at each step)."""

    theta: BicycleTheta
    losses: Float[Arr, " steps_plus_1"]
    grad_norm: Float[Arr, " steps"]


FIT_METHODS = ("lbfgs", "adam")


def fit_bicycle(theta0: BicycleTheta, w: Windows, scale, steps: int, learning_rate: float =
                0.05, base: bic.BicycleParams = bic.BicycleParams(), dt: float = 0.1,
                n_sub: int = 100, method: str = "lbfgs") -> FitResult:
    """Minimises `prediction_loss` from theta0 by `steps` steps of an optax gradient method,
    one jitted lax.scan: "lbfgs" (default; optax.lbfgs, memory 10, zoom line search;
    `learning_rate` unused) or "adam" (learning rate decayed from `learning_rate` to 0 by a
    cosine schedule). Adam crawls along the valley of (B, C, mu) with about the same
    cornering stiffness B C D (tests/racing/test_sysid_gradient.py); L-BFGS does not."""
    import optax

    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"fit_bicycle: argument 'steps' must be a positive int, got {steps!r}")
    if method not in FIT_METHODS:
        raise ValueError(f"fit_bicycle: argument 'method' must be one of {FIT_METHODS}, "
                         f"got {method!r}")
    f = lambda th: prediction_loss(th, w, scale, base, dt, n_sub)  # noqa: E731
    if method == "lbfgs":
        opt = optax.lbfgs()
        value_and_grad = optax.value_and_grad_from_state(f)
    else:
        opt = optax.adam(optax.cosine_decay_schedule(learning_rate, steps))
        value_and_grad = lambda th, state: jax.value_and_grad(f)(th)  # noqa: E731

    @jax.jit
    def run(theta):
        # optax mixes int32 counters with floats (bias correction, line search): standard
        # promotion inside its calls, whatever the caller's setting
        def body(c, _):
            theta, state = c
            val, g = value_and_grad(theta, state=state)
            with jax.numpy_dtype_promotion("standard"):
                upd, state = opt.update(g, state, theta, value=val, grad=g, value_fn=f) \
                    if method == "lbfgs" else opt.update(g, state, theta)
            gn = jnp.sqrt(sum(jnp.sum(x ** 2) for x in jax.tree_util.tree_leaves(g)))
            return (optax.apply_updates(theta, upd), state), (val, gn)

        with jax.numpy_dtype_promotion("standard"):
            state0 = opt.init(theta)
        (theta, _), (vals, gn) = jax.lax.scan(body, (theta, state0), None, steps)
        return theta, jnp.concatenate([vals, f(theta)[None]]), gn

    theta, losses, gn = run(theta0)
    return FitResult(theta, losses, gn)
