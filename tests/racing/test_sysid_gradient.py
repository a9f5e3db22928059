"""Identification of the bicycle model (jlmpc/racing/identify.py): loss gradients against
central finite differences, recovery of known parameters, the identified model's ATV rows
(9.15)-(9.16) and multi-step predictions (jlmpc/racing/prediction.py)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.racing import (
    RacingConfig,
    RacingLMPC,
    atv_model,
    atv_model_bicycle,
    bicycle_predict,
    fit_bicycle,
    from_bicycle,
    prediction_loss,
    regression_predict,
    to_bicycle,
    velocity_models,
    velocity_step,
    windows,
)
from jlmpc.racing.atv import B_PATTERN_FULL
from jlmpc.racing.lmpc import StepData
from rollouts.envs import bicycle as bic
from rollouts.envs import track as trk

TRUE = bic.BicycleParams(b=6.0, c=1.4, mu=0.9, iz=0.03)
N_SUB = 10          # fewer Euler sub-steps than the plant's 100: the tests' own model


def _record(p, T, seed, n_sub=N_SUB):
    """A closed loop of the velocity model under random inputs (large steering: the tyres
    reach saturation), poses zero: states [T, 6], inputs [T-1, 2]."""
    rng = np.random.default_rng(seed)
    u = np.c_[rng.uniform(-0.25, 0.25, T - 1), rng.uniform(-0.7, 2.0, T - 1)]
    v = np.array([2.0, 0.0, 0.0])
    xs = [np.r_[v, 0, 0, 0]]
    step = jax.jit(lambda v, u: velocity_step(p, v, u, 0.1, n_sub))
    for t in range(T - 1):
        if v[0] < 1.5 or v[0] > 2.5:            # keep v_x in [1, 3] by the input
            u[t, 1] = 2.0 if v[0] < 1.5 else -0.7
        v = np.asarray(step(jnp.asarray(v), jnp.asarray(u[t])))
        xs.append(np.r_[v, 0, 0, 0])
    return np.asarray(xs), u


def _theta(p):
    return from_bicycle(p, jnp.float64)


def _fd_grad(f, theta, h=1e-6):
    out = []
    for i in range(len(theta)):
        e = [jnp.zeros(()) for _ in theta]
        e[i] = jnp.asarray(h)
        tp = type(theta)(*(a + b for a, b in zip(theta, e)))
        tm = type(theta)(*(a - b for a, b in zip(theta, e)))
        out.append((f(tp) - f(tm)) / (2 * h))
    return np.asarray(out)


@pytest.mark.parametrize("horizon", [1, 3])
def test_loss_gradient_matches_central_differences(horizon):
    """jax.grad of the one-step and H-step prediction losses (reverse mode through the
    fori_loop of Euler sub-steps and the scan over the horizon) = central differences (f64,
    relative 1e-6), at a point away from the truth (noisy data, non-zero residuals)."""
    xs, us = _record(TRUE, 24, 0)
    xs = xs + np.random.default_rng(1).normal(0, 0.01, xs.shape)
    w = windows(xs, us, horizon, np.arange(0, 23 - horizon))
    scale = jnp.asarray([0.05, 0.05, 0.5])
    theta = _theta(bic.BicycleParams(b=1.5, c=1.2, mu=1.1, iz=0.02))
    f = jax.jit(lambda th: prediction_loss(th, w, scale, bic.BicycleParams(), 0.1, N_SUB))
    g = np.asarray(jax.grad(f)(theta))
    fd = _fd_grad(f, theta)
    assert np.all(np.abs(g) > 1e-3)          # every parameter matters
    np.testing.assert_allclose(g, fd, rtol=1e-6)
    # forward mode = reverse mode
    jf = np.asarray(jax.jacfwd(f)(theta))
    np.testing.assert_allclose(jf, g, rtol=1e-10)


def test_velocity_step_is_the_bicycle_plants_velocity_update():
    """The identified map F(v, u) is exactly the velocity part of `bicycle.step` (the pose
    does not enter the velocity rates)."""
    rng = np.random.default_rng(2)
    track = trk.l_shape()
    for _ in range(3):
        x = np.r_[rng.uniform(1, 3), rng.normal(0, .2), rng.normal(0, 1), rng.normal(0, .1),
                  rng.uniform(0, 19), rng.normal(0, .1)]
        u = np.r_[rng.uniform(-.25, .25), rng.uniform(-.7, 2)]
        np.testing.assert_allclose(velocity_step(TRUE, x[:3], u),
                                   bic.step(TRUE, track, x, u)[:3], rtol=0, atol=1e-12)


def test_fit_recovers_known_parameters():
    """Noise-free data of a known bicycle (random steering: the front tyres saturate):
    L-BFGS on the one-step loss from the public code's tyres recovers B, C, mu, I_z (rel.
    1e-6) in 60 steps; Adam in as many steps does not get there (the (B, C, mu) valley)."""
    xs, us = _record(TRUE, 80, 3)
    w = windows(xs, us, 1, np.arange(79))
    scale = jnp.asarray(np.diff(xs[:, :3], axis=0).std(axis=0))
    base = bic.BicycleParams()
    truth = [TRUE.b, TRUE.c, TRUE.mu, TRUE.iz]
    res = fit_bicycle(_theta(base), w, scale, 60, base=base, n_sub=N_SUB)
    p = to_bicycle(res.theta, base)
    np.testing.assert_allclose([p.b, p.c, p.mu, p.iz], truth, rtol=1e-6)
    assert float(res.losses[-1]) < 1e-12 * float(res.losses[0])
    adam = fit_bicycle(_theta(base), w, scale, 60, 0.05, base, n_sub=N_SUB, method="adam")
    assert float(adam.losses[-1]) < float(adam.losses[0])
    pa = to_bicycle(adam.theta, base)
    assert np.max(np.abs(np.array([pa.b, pa.c, pa.mu, pa.iz]) / truth - 1)) > 1e-2


def test_bicycle_atv_rows_are_the_models_linearisation():
    """atv_model_bicycle: velocity rows A, B = the Jacobians of F (central differences),
    exact at the linearisation point (A x_bar + B u_bar + C = F); kinematic rows as the
    regression's ATV model (same kinematics)."""
    rng = np.random.default_rng(4)
    N = 5
    x_bar = np.c_[rng.uniform(1, 3, N), rng.normal(0, .1, N), rng.normal(0, 1, N),
                  rng.normal(0, .1, N), np.linspace(1, 4, N), rng.normal(0, .1, N)]
    u_bar = np.c_[rng.uniform(-.2, .2, N), rng.uniform(-.5, 1.5, N)]
    kappa = rng.uniform(-.5, .5, N)
    atv = jax.jit(atv_model_bicycle, static_argnums=(5,))(
        jnp.asarray(x_bar), jnp.asarray(u_bar), jnp.asarray(kappa), TRUE, 0.1, N_SUB)
    A, B, C = (np.asarray(a) for a in atv)
    F = jax.jit(jax.vmap(lambda v, u: velocity_step(TRUE, v, u, 0.1, N_SUB)))
    h = 1e-6
    v, u = x_bar[:, :3], u_bar
    np.testing.assert_allclose(np.einsum("kij,kj->ki", A[:, :3, :3], v)
                               + np.einsum("kij,kj->ki", B[:, :3], u) + C[:, :3],
                               F(v, u), atol=1e-12)
    fdv = np.stack([(F(v + h * e, u) - F(v - h * e, u)) / (2 * h) for e in np.eye(3)], -1)
    fdu = np.stack([(F(v, u + h * e) - F(v, u - h * e)) / (2 * h) for e in np.eye(2)], -1)
    np.testing.assert_allclose(A[:, :3, :3], fdv, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(B[:, :3], fdu, rtol=1e-6, atol=1e-8)
    assert np.all(A[:, :3, 3:] == 0) and np.all(B[:, 3:] == 0)
    ref = jax.jit(lambda x, k: atv_model(x, k, velocity_models(
        x, x, jnp.asarray(u_bar), x, jnp.ones(N, bool), 3, 10.0, (0.1, 1, 1, 0, 0, 0), 1e-6),
        0.1))(jnp.asarray(x_bar), jnp.asarray(kappa))
    np.testing.assert_allclose(A[:, 3:], np.asarray(ref.A)[:, 3:], atol=1e-14)
    np.testing.assert_allclose(C[:, 3:], np.asarray(ref.C)[:, 3:], atol=1e-14)


def test_regression_prediction_is_the_atv_velocity_rows():
    """One step of regression_predict = the velocity rows of the regression's ATV model
    (9.15) at x_bar = x0, u (the same local models (9.13)); the pose uses the trapezoidal
    velocity, so it is compared with kinematics of the mean velocity."""
    from jlmpc.racing.sysid import kinematics_substepped
    rng = np.random.default_rng(5)
    cfg = RacingConfig()
    track = trk.oval()
    D, W = 300, 4
    dx = np.c_[rng.uniform(1, 3, D), rng.normal(0, .1, D), rng.normal(0, 1, D),
               np.zeros((D, 3))]
    du = np.c_[rng.uniform(-.2, .2, D), rng.uniform(-.5, 1.5, D)]
    dxn = dx + rng.normal(0, 0.05, dx.shape)
    x0 = dx[:W] + np.r_[0, 0, 0, 0.05, 2.0, 0.1]
    u = du[:W, None]
    pred = np.asarray(jax.jit(regression_predict, static_argnums=0)(
        cfg, track, jnp.asarray(x0), jnp.asarray(u), jnp.asarray(dx), jnp.asarray(du),
        jnp.asarray(dxn), jnp.ones(D, bool)))[:, 0]
    atv = jax.jit(lambda x0, dx, du, dxn: atv_model(x0, jnp.zeros(W), velocity_models(
        x0, dx, du, dxn, jnp.ones(D, bool), cfg.num_neighbours, cfg.bandwidth,
        cfg.sysid_weight, cfg.ridge), cfg.dt))
    A, B, C = (np.asarray(a) for a in atv(jnp.asarray(x0), jnp.asarray(dx), jnp.asarray(du),
                                          jnp.asarray(dxn)))
    v1 = np.einsum("kij,kj->ki", A[:, :3], x0) + np.einsum("kij,kj->ki", B[:, :3], u[:, 0]) \
        + C[:, :3]
    np.testing.assert_allclose(pred[:, :3], v1, atol=1e-10)
    mid = np.c_[0.5 * (x0[:, :3] + v1), x0[:, 3:]]
    pose = np.asarray(jax.vmap(kinematics_substepped, in_axes=(0, None, None, None))(
        jnp.asarray(mid), track, cfg.dt, cfg.kinematic_substeps))
    np.testing.assert_allclose(pred[:, 3:], pose, atol=1e-12)


def test_bicycle_predict_batched_equals_loop():
    """bicycle_predict over W windows = W single-window calls (vmap = loop), and its
    velocities = velocity_step iterated."""
    rng = np.random.default_rng(6)
    track = trk.l_shape()
    W, H = 3, 4
    x0 = np.c_[rng.uniform(1, 3, W), rng.normal(0, .1, W), rng.normal(0, 1, W),
               rng.normal(0, .05, W), rng.uniform(0, 19, W), rng.normal(0, .1, W)]
    u = np.stack([np.c_[rng.uniform(-.2, .2, H), rng.uniform(-.5, 1.5, H)] for _ in range(W)])
    f = jax.jit(functools.partial(bicycle_predict, n_sub=N_SUB))
    batch = np.asarray(f(TRUE, track, jnp.asarray(x0), jnp.asarray(u)))
    for i in range(W):
        one = np.asarray(f(TRUE, track, jnp.asarray(x0[i:i + 1]), jnp.asarray(u[i:i + 1])))
        np.testing.assert_allclose(batch[i], one[0], rtol=0, atol=1e-13)
    step = jax.jit(lambda v, u: velocity_step(TRUE, v, u, 0.1, N_SUB))
    v = x0[:, :3]
    for k in range(H):
        v = np.asarray(jax.vmap(step)(v, u[:, k]))
        np.testing.assert_allclose(batch[:, k, :3], v, atol=1e-12)


def _step_data(cfg, seed):
    rng = np.random.default_rng(seed)
    N, W = cfg.horizon, 50
    x_lin = np.c_[rng.uniform(1, 3, (N, 1)), rng.normal(0, .1, (N, 1)),
                  rng.uniform(-2, 2, (N, 1)), rng.normal(0, .1, (N, 1)),
                  np.linspace(1, 4, N)[:, None], rng.normal(0, .1, (N, 1))]
    ss = rng.normal(0, 0.1, (2, 64, 6))
    ss[:, :, 4] = np.linspace(0, 8, 64)
    sx = np.zeros((W, 6))
    return StepData(x=jnp.asarray(x_lin[0]), x_lin=jnp.asarray(x_lin),
                    z=jnp.asarray(x_lin[-1] + 0.1), u_prev=jnp.asarray(rng.normal(size=2)),
                    ss_states=jnp.asarray(ss), ss_ctg=jnp.asarray(rng.uniform(1, 9, (2, 64))),
                    ss_len=jnp.asarray([64, 50], jnp.int32), sid_x=jnp.asarray(sx),
                    sid_u=jnp.zeros((W, 2)), sid_xn=jnp.asarray(sx),
                    sid_mask=jnp.zeros(W, bool),
                    u_lin=jnp.asarray(np.c_[rng.uniform(-.2, .2, N), rng.uniform(0, 1, N)]))


def test_identified_model_in_the_racing_qp():
    """With model=BicycleParams the fixed CSC pattern carries B_k's full velocity rows: the
    assembled dynamics rows reproduce the bicycle ATV model at a random z; one OSQP step on
    that QP is usable."""
    import scipy.sparse as sp

    cfg = RacingConfig()
    ctrl = RacingLMPC(cfg, trk.oval(), model=TRUE)
    lay = ctrl.layout
    assert lay.b_pattern == B_PATTERN_FULL
    d = _step_data(cfg, 1)
    nums, model = ctrl._build(trk.oval(), d, TRUE)      # the controller's own jitted build
    assert model.models is None
    A = sp.csc_matrix((np.asarray(nums.Ax), lay.A_indices, lay.A_indptr),
                      shape=(lay.nc, lay.nz))
    Ak, Bk, Ck = (np.asarray(a) for a in model.atv)
    F = jax.vmap(jax.jacfwd(lambda v, u: velocity_step(TRUE, v, u, cfg.dt), argnums=1))
    np.testing.assert_allclose(Bk[:, :3], np.asarray(jax.jit(F)(d.x_lin[:, :3], d.u_lin)),
                               atol=1e-12)
    assert np.all(np.abs(Bk[:, 0, 0]) > 0) and np.all(np.abs(Bk[:, 1, 1]) > 0)
    z = np.random.default_rng(2).normal(size=lay.nz)
    X, U = z[lay.x_slice].reshape(-1, 6), z[lay.u_slice].reshape(-1, 2)
    r = (A @ z)[6:6 + 6 * cfg.horizon].reshape(cfg.horizon, 6)
    np.testing.assert_allclose(r, X[1:] - np.einsum("kij,kj->ki", Ak, X[:-1])
                               - np.einsum("kij,kj->ki", Bk, U), atol=1e-10)
    sol, _ = ctrl.solve(d)
    from jlmpc.solvers import usable
    assert usable(sol.status)


def test_annotations_of_the_identification_types():
    """Windows, BicycleTheta, FitResult as the library builds them match their jaxtyping
    annotations (as tests/test_annotations.py checks the other public types)."""
    import typing

    from beartype import beartype
    from jaxtyping import TypeCheckError, jaxtyped

    def check(value):     # as tests/test_annotations.py: one shape memo for all fields
        hints = typing.get_type_hints(type(value))
        fields = [f for f in value._fields if f in hints and f != "theta"]
        ns = {}
        exec(f"def _check({', '.join(fields)}):\n    return None\n", ns)  # noqa: S102
        ns["_check"].__annotations__ = {f: hints[f] for f in fields}
        jaxtyped(typechecker=beartype)(ns["_check"])(**{f: getattr(value, f) for f in fields})

    xs, us = _record(TRUE, 12, 0)
    w = windows(xs, us, 3, np.arange(5))
    check(w)
    res = fit_bicycle(_theta(TRUE), w, jnp.ones(3), 2, n_sub=2, method="adam")
    check(res)
    check(res.theta)
    with pytest.raises(TypeCheckError):
        check(w._replace(u=w.u[..., :1]))


def test_bad_input():
    xs, us = np.zeros((10, 6)), np.zeros((9, 2))
    with pytest.raises(ValueError, match="'inputs'"):
        windows(xs, us[:5], 1, [0])
    with pytest.raises(ValueError, match="'starts'"):
        windows(xs, us, 3, [7])
    with pytest.raises(ValueError, match="'horizon'"):
        windows(xs, us, 0, [0])
    with pytest.raises(ValueError, match="'steps'"):
        fit_bicycle(_theta(TRUE), windows(xs, us, 1, [0]), jnp.ones(3), 0)
    with pytest.raises(ValueError, match="'method'"):
        fit_bicycle(_theta(TRUE), windows(xs, us, 1, [0]), jnp.ones(3), 1, method="sgd")
    with pytest.raises(TypeError, match="'model'"):
        RacingLMPC(RacingConfig(), trk.oval(), model={"b": 1.0})
    from jlmpc.racing.lmpc import step_model
    cfg = RacingConfig()
    with pytest.raises(ValueError, match="u_lin"):
        step_model(cfg, trk.oval(), _step_data(cfg, 0)._replace(u_lin=None), TRUE)
