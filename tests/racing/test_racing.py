"""Racing LMPC (Chapter 9): safe set (9.5)-(9.7), sys-ID (9.12)-(9.14), ATV (9.15)-(9.17),
the local LMPC QP (9.8) and one short LMPC lap on the dynamic bicycle plant."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.racing import (
    RacingConfig,
    RacingLMPC,
    atv_model,
    kinematics,
    kinematics_jacobian,
    local_convex_safe_set,
    race,
    velocity_models,
)
from jlmpc.racing.lmpc import qp_layout
from jlmpc.racing.sysid import (
    epanechnikov,
    kth_smallest,
    kth_threshold,
    local_linear_regression,
)
from rollouts.envs import bicycle as bic
from rollouts.envs import track as trk

RNG = np.random.default_rng(0)


def test_epanechnikov():
    u = np.array([-1.5, -1.0, -0.5, 0.0, 0.5, 0.99, 1.0])
    np.testing.assert_allclose(epanechnikov(u), np.where(np.abs(u) < 1, 0.75 * (1 - u**2), 0))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_kth_smallest_matches_sort(dtype):
    d = RNG.random((7, 300))
    d[0, :5] = np.inf
    d[1, 10:20] = 0.25          # ties
    d[2] = 1.0 + 2.3e-16 * RNG.integers(0, 40, 300)   # float64: one high 32-bit word
    d[3] = 0.0
    d[4, :150] = np.inf         # the k-th may be +inf
    d = d.astype(dtype)
    for k in (1, 17, 80, 290):
        got = np.asarray(jax.jit(kth_smallest, static_argnums=1)(jnp.asarray(d), k))
        assert got.dtype == dtype
        np.testing.assert_array_equal(got, np.sort(d, axis=-1)[:, k - 1])
    # every row's bucket of one entry: the float64 path that skips the low word's passes
    e = RNG.random((5, 200)).astype(dtype)
    np.testing.assert_array_equal(np.asarray(kth_smallest(jnp.asarray(e), 80)),
                                  np.sort(e, axis=-1)[:, 79])


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_kth_threshold_selects_the_kth_smallest_set(dtype):
    """The early-stopping bisection's threshold selects the same entries as the exact k-th
    smallest (ties at the k-th included), and is the k-th itself where ties force it."""
    d = RNG.random((8, 300))
    d[0, :5] = np.inf
    d[1, 10:20] = 0.25          # ties
    d[2] = 1.0 + 2.3e-16 * RNG.integers(0, 40, 300)
    d[3] = 0.0                  # every entry tied
    d[4, :150] = np.inf         # the k-th may be +inf
    d[5] = RNG.permutation(np.repeat(np.arange(10) / 10, 30))   # 10 values, 30 each
    d = d.astype(dtype)
    f = jax.jit(kth_threshold, static_argnums=1)
    for k in (1, 17, 80, 290, 300):
        t = np.asarray(f(jnp.asarray(d), k))
        tau = np.sort(d, axis=-1)[:, k - 1]
        assert t.dtype == dtype
        np.testing.assert_array_equal(d <= t[:, None], d <= tau[:, None])
        assert np.all(np.sum(d <= t[:, None], axis=-1) >= k)
        tied = np.sum(d <= tau[:, None], axis=-1) > k    # ties across the k-th: no gap
        assert k == 300 or (tied[3] and tied[5])
        np.testing.assert_array_equal(t[tied], tau[tied])
    with pytest.raises(TypeError, match="kth_threshold: argument 'd'"):
        kth_threshold(jnp.zeros((2, 3), jnp.int32), 1)


def test_safe_set_against_brute_force():
    """(9.5): the K nearest in the D-norm of each iteration (brute force: full sort)."""
    I, T, n, K = 3, 60, 6, 7
    states = RNG.normal(size=(I, T, n))
    states[..., 4] = np.sort(RNG.uniform(0, 20, size=(I, T)), axis=1)
    ctg = np.tile(50.0 - np.arange(T), (I, 1))
    length = np.array([60, 45, 30])
    w = np.array([0, 0, 0, 0, 1.0, 0])
    x = RNG.normal(size=n)
    x[4] = 9.0
    ss = local_convex_safe_set(jnp.asarray(x), jnp.asarray(states), jnp.asarray(ctg),
                               jnp.asarray(length), K, w)
    pts = np.asarray(ss.points).reshape(I, K, n)
    succ = np.asarray(ss.successors).reshape(I, K, n)
    vals = np.asarray(ss.values).reshape(I, K)
    for i in range(I):
        cand = np.arange(length[i] - 1)           # states with a stored successor
        dist = ((states[i, cand] - x) * w) ** 2
        best = np.sort(cand[np.argsort(dist.sum(-1), kind="stable")[:K]])
        np.testing.assert_array_equal(np.asarray(ss.time).reshape(I, K)[i], best)
        np.testing.assert_allclose(pts[i], states[i, best])
        np.testing.assert_allclose(succ[i], states[i, best + 1])
        np.testing.assert_allclose(vals[i], ctg[i, best])
    assert np.asarray(ss.mask).all()


def test_safe_set_masks_short_iterations():
    states = np.zeros((2, 20, 6))
    states[..., 4] = np.arange(20) * 0.1
    ss = local_convex_safe_set(jnp.zeros(6), jnp.asarray(states), jnp.zeros((2, 20)),
                               jnp.asarray([20, 4]), 5, (0, 0, 0, 0, 1, 0))
    mask = np.asarray(ss.mask).reshape(2, 5)
    assert mask[0].all() and mask[1].sum() == 3   # only t = 0, 1, 2 have successors
    with pytest.raises(ValueError, match="'K'"):
        local_convex_safe_set(jnp.zeros(6), jnp.asarray(states), jnp.zeros((2, 20)),
                              jnp.asarray([20, 4]), 21, (0, 0, 0, 0, 1, 0))


def test_regression_recovers_linear_system_exactly():
    """(9.13)-(9.14): data from a known affine velocity model is recovered to round-off."""
    W = 300
    xs = RNG.normal(size=(W, 6))
    us = RNG.normal(size=(W, 2))
    G_true = RNG.normal(size=(3, 5))

    def nxt(x, u):
        return np.stack([G_true[0] @ np.r_[x[:3], u[1], 1.0],
                         G_true[1] @ np.r_[x[:3], u[0], 1.0],
                         G_true[2] @ np.r_[x[:3], u[0], 1.0]])

    xn = np.zeros((W, 6))
    xn[:, :3] = np.array([nxt(x, u) for x, u in zip(xs, us)])
    x_bar = RNG.normal(size=(4, 6)) * 0.3
    vm = velocity_models(jnp.asarray(x_bar), jnp.asarray(xs), jnp.asarray(us), jnp.asarray(xn),
                         jnp.ones(W, bool), 80, 10.0, (0.1, 1, 1, 0, 0, 0), ridge=0.0)
    for b in range(4):
        np.testing.assert_allclose(np.asarray(vm.gamma[b]), G_true, atol=1e-10)
    assert (np.asarray(vm.neighbours) == 80).all()
    # the weights vanish outside the 80 nearest
    assert (np.count_nonzero(np.asarray(vm.weights), axis=1) <= 80).all()


def test_weighted_least_squares_matches_lstsq():
    phi = RNG.normal(size=(50, 5))
    y = RNG.normal(size=(50, 2))
    w = RNG.uniform(0.1, 1, size=50)
    G = np.asarray(local_linear_regression(jnp.asarray(phi), jnp.asarray(y), jnp.asarray(w)))
    ref = np.linalg.lstsq(phi * np.sqrt(w)[:, None], y * np.sqrt(w)[:, None], rcond=None)[0].T
    np.testing.assert_allclose(G, ref, atol=1e-10)


def test_kinematics_match_bicycle_rates():
    """(9.12) is the Euler step of the curvilinear rates used by the bicycle plant."""
    x = jnp.array([2.0, 0.3, 1.1, 0.2, 3.0, -0.1])
    k = 0.7
    rates = bic.curvilinear_rates(k, x)
    np.testing.assert_allclose(kinematics(x, k, 0.1), x[3:6] + 0.1 * rates, atol=1e-14)


def test_atv_first_order_taylor_remainder():
    """(9.15)-(9.17): the kinematic rows match (9.12) to first order: the Taylor remainder of
    the affine model shrinks quadratically with the perturbation (ratio 1/4 per halving)."""
    x_bar = jnp.array([[2.0, 0.3, 1.1, 0.2, 3.0, -0.1], [3.0, -0.5, -0.4, -0.3, 7.0, 0.2]])
    kappa = jnp.array([0.7, -0.35])
    g = jnp.asarray(RNG.normal(size=(2, 3, 5)))
    from jlmpc.racing.sysid import VelocityModels
    vm = VelocityModels(g, jnp.zeros((2, 1)), jnp.zeros(2))
    A, B, C = atv_model(x_bar, kappa, vm, 0.1)
    dx = jnp.asarray(RNG.normal(size=6))
    du = jnp.asarray(RNG.normal(size=2))
    for b in range(2):
        rem = []
        for eps in (1e-1, 5e-2, 2.5e-2, 1.25e-2):
            x = x_bar[b] + eps * dx
            u = eps * du
            lin = A[b] @ x + B[b] @ u + C[b]
            rem.append(float(jnp.max(jnp.abs(lin[3:] - kinematics(x, kappa[b], 0.1)))))
            # velocity rows are (9.14) exactly
            vel = np.array([g[b, 0] @ np.r_[x[:3], u[1], 1], g[b, 1] @ np.r_[x[:3], u[0], 1],
                            g[b, 2] @ np.r_[x[:3], u[0], 1]])
            np.testing.assert_allclose(lin[:3], vel, atol=1e-12)
        ratios = np.array(rem[1:]) / np.array(rem[:-1])
        assert np.all(np.abs(ratios - 0.25) < 0.05), ratios
    # the Jacobian is exact: against central finite differences
    f, J = kinematics_jacobian(x_bar[0], kappa[0], 0.1)
    h = 1e-6
    fd = np.stack([(kinematics(x_bar[0] + h * e, kappa[0], 0.1)
                    - kinematics(x_bar[0] - h * e, kappa[0], 0.1)) / (2 * h)
                   for e in np.eye(6)], axis=1)
    np.testing.assert_allclose(J, fd, atol=1e-8)


def _step_data(cfg, seed):
    """A synthetic but consistent StepData (random linearisation points, stored laps and
    regression window) for the QP builder."""
    rng = np.random.default_rng(seed)
    N, W = cfg.horizon, 200
    x_lin = np.c_[rng.uniform(1, 3, (N, 1)), rng.normal(0, .1, (N, 1)),
                  rng.uniform(-2, 2, (N, 1)), rng.normal(0, .1, (N, 1)),
                  np.linspace(1, 4, N)[:, None], rng.normal(0, .1, (N, 1))]
    sx = np.c_[rng.uniform(1, 3, (W, 3)), np.zeros((W, 1)), rng.uniform(0, 13, (W, 1)),
               np.zeros((W, 1))]
    ss = rng.normal(0, 0.1, (2, 64, 6))
    ss[:, :, 4] = np.linspace(0, 8, 64)
    from jlmpc.racing.lmpc import StepData
    return StepData(x=jnp.asarray(x_lin[0]), x_lin=jnp.asarray(x_lin),
                    z=jnp.asarray(x_lin[-1] + 0.1), u_prev=jnp.asarray(rng.normal(size=2)),
                    ss_states=jnp.asarray(ss), ss_ctg=jnp.asarray(rng.uniform(1, 9, (2, 64))),
                    ss_len=jnp.asarray([64, 50], jnp.int32), sid_x=jnp.asarray(sx),
                    sid_u=jnp.asarray(rng.normal(size=(W, 2))),
                    sid_xn=jnp.asarray(sx + rng.normal(0, 0.01, sx.shape)),
                    sid_mask=jnp.ones(W, bool))


def test_fixed_pattern_carries_each_steps_model():
    """The QP of every step lives on ONE CSC pattern (built once; the solver session only
    receives new values): for two different steps, the matrix assembled from the pattern and
    that step's values reproduces the step's own model row by row (the dynamics
    x_{k+1} - A_k x_k - B_k u_k = C_k (9.15), the softened terminal constraint
    x_N - D lambda - sigma = 0 (9.8c), sum lambda = 1), at random decision vectors; and the
    values differ between the steps while the pattern is the same."""
    import scipy.sparse as sp

    from jlmpc.racing.lmpc import build_step
    cfg = RacingConfig()
    lay = qp_layout(cfg)
    assert lay.A_indptr[-1] == lay.A_indices.size == lay.perm.size
    build = jax.jit(functools.partial(build_step, cfg, lay))
    track = trk.oval()
    N, n = cfg.horizon, 6
    values = []
    for seed in (1, 2):
        nums, model = build(track, _step_data(cfg, seed))
        values.append(np.asarray(nums.Ax))
        A = sp.csc_matrix((np.asarray(nums.Ax), lay.A_indices, lay.A_indptr),
                          shape=(lay.nc, lay.nz))
        Ak, Bk, Ck = (np.asarray(a) for a in model.atv)
        D = np.asarray(model.safe_set.points)                 # [M, n]
        z = np.random.default_rng(seed).normal(size=lay.nz)
        X, U, lam, _, sig = lay.split(z)
        r = A @ z
        dyn = np.stack([X[k + 1] - Ak[k] @ X[k] - Bk[k] @ U[k] for k in range(N)])
        np.testing.assert_allclose(r[n:n + N * n].reshape(N, n), dyn, atol=1e-12)
        np.testing.assert_allclose(np.asarray(nums.l)[n:n + N * n], Ck.reshape(-1),
                                   atol=1e-12)
        term = r[n + N * n:n + N * n + n]
        np.testing.assert_allclose(term, X[N] - D.T @ lam - sig, atol=1e-12)
        np.testing.assert_allclose(r[n + N * n + n], lam.sum(), atol=1e-12)
    assert not np.allclose(values[0], values[1])
    with pytest.raises(ValueError, match="horizon"):
        RacingConfig(horizon=0)


@functools.cache
def _bicycle_plant(track_name):
    track = trk.get_track(track_name)
    p = bic.BicycleParams()
    f = jax.jit(lambda x, u: bic.step(p, track, x, u))
    return track, (lambda x, u: f(jnp.asarray(x), jnp.asarray(u)))


def test_one_short_lmpc_lap_on_bicycle_stays_on_track():
    """Two path-following laps, then one LMPC lap on the dynamic bicycle plant (oval): the
    LMPC lap completes, stays on the track, and is faster than path following."""
    track, plant = _bicycle_plant("oval")
    res = race(plant, track, RacingConfig(), n_path_laps=2, n_lmpc_laps=1)
    assert res.completed, res.messages
    assert res.lap_kind == ["path", "path", "lmpc"]
    assert res.lap_violations == [0, 0, 0]
    assert np.all(np.abs(res.states[:, 5]) <= float(track.half_width))
    assert res.lap_times[2] < 0.8 * res.lap_times[1]
    ok = [s for s in res.steps if not s["fallback"]]
    assert len(ok) >= 0.95 * len(res.steps)


def test_race_validates_arguments():
    track, plant = _bicycle_plant("oval")
    with pytest.raises(ValueError, match="n_path_laps"):
        race(plant, track, RacingConfig(), n_path_laps=1)
    with pytest.raises(ValueError, match="backend"):
        RacingLMPC(RacingConfig(), track, backend="cvx")


def test_substepped_kinematics_across_curvature_jump_match_plant():
    """(9.12) sub-stepped with kappa(s) per sub-step equals the bicycle plant's curvilinear
    integration (same Euler sub-steps, velocities held) across a segment joint, where the
    single 0.1 s Euler step with kappa(s_k) is centimetres off."""
    from jlmpc.racing.sysid import kinematics_substepped, kinematics_substepped_jacobian
    track = trk.l_shape()
    s0 = float(track.seg_s0[2]) - 0.15          # 0.15 m before the left -> right arc joint
    x = jnp.asarray([3.5, -0.3, 2.0, 0.1, s0, 0.2])
    h = 0.1 / 100
    ref = x
    for _ in range(100):                         # the plant's kinematic update, velocities held
        ref = ref.at[3:6].add(h * bic.curvilinear_rates(trk.curvature(track, ref[4]), ref))
    sub = kinematics_substepped(x, track, 0.1, 100)
    np.testing.assert_allclose(sub, ref[3:6], atol=1e-12)
    err10 = float(jnp.max(jnp.abs(kinematics_substepped(x, track, 0.1, 10) - ref[3:6])))
    err1 = float(jnp.max(jnp.abs(kinematics(x, trk.curvature(track, x[4]), 0.1) - ref[3:6])))
    assert err1 > 0.05 and err10 < 0.1 * err1
    # the Jacobian is exact (kappa piecewise constant): central differences away from a joint
    f, J = kinematics_substepped_jacobian(x, track, 0.1, 10)
    e = 1e-6
    fd = np.stack([(kinematics_substepped(x + e * v, track, 0.1, 10)
                    - kinematics_substepped(x - e * v, track, 0.1, 10)) / (2 * e)
                   for v in np.eye(6)], axis=1)
    np.testing.assert_allclose(J, fd, atol=1e-6)


def test_lateral_accel_rows_are_first_order_in_vx_wz():
    """The soft limit |v_x w_z| <= a_max + sigma (off by default: then the layout is the
    thesis' QP): its rows are the first-order Taylor expansion of v_x w_z around the
    linearisation points (x_bar_1..x_bar_{N-1}, z_t), the remainder is dv_x dw_z exactly."""
    import scipy.sparse as sp

    from jlmpc.racing.lmpc import StepData, build_step
    track = trk.oval()
    cfg = RacingConfig(lateral_accel_max=5.0, kinematic_substeps=1)
    lay = qp_layout(cfg)
    off = qp_layout(RacingConfig(kinematic_substeps=1))
    N, W = cfg.horizon, 200
    assert lay.nz == off.nz + N and lay.nc == off.nc + 3 * N and lay.n_eq == off.n_eq
    x_lin = np.c_[RNG.uniform(1, 3, (N, 1)), RNG.normal(0, .1, (N, 1)),
                  RNG.uniform(-2, 2, (N, 1)), RNG.normal(0, .1, (N, 1)),
                  np.linspace(1, 4, N)[:, None], RNG.normal(0, .1, (N, 1))]
    z = x_lin[-1] + 0.1
    sx = np.c_[RNG.uniform(1, 3, (W, 3)), np.zeros((W, 1)), RNG.uniform(0, 13, (W, 1)),
               np.zeros((W, 1))]
    ss = np.zeros((2, 64, 6))
    ss[:, :, 4] = np.linspace(0, 8, 64)
    d = StepData(x=jnp.asarray(x_lin[0]), x_lin=jnp.asarray(x_lin), z=jnp.asarray(z),
                 u_prev=jnp.zeros(2), ss_states=jnp.asarray(ss), ss_ctg=jnp.ones((2, 64)),
                 ss_len=jnp.asarray([64, 64], jnp.int32), sid_x=jnp.asarray(sx),
                 sid_u=jnp.asarray(RNG.normal(size=(W, 2))), sid_xn=jnp.asarray(sx),
                 sid_mask=jnp.ones(W, bool))
    nums, _ = jax.jit(functools.partial(build_step, cfg, lay))(track, d)
    A = sp.csc_matrix((np.asarray(nums.Ax), lay.A_indices, lay.A_indptr),
                      shape=(lay.nc, lay.nz))
    xb = np.r_[x_lin[1:], z[None]]
    dx = RNG.normal(size=(N, 6))
    zz = np.zeros(lay.nz)
    X = np.r_[x_lin[:1], xb + dx]
    zz[lay.x_slice] = X.ravel()
    r = A @ zz
    hi = r[lay.ay_rows:lay.ay_rows + N] - np.asarray(nums.u)[lay.ay_rows:lay.ay_rows + N]
    lo = r[lay.ay_rows + N:lay.ay_rows + 2 * N] - np.asarray(nums.l)[lay.ay_rows + N:
                                                                     lay.ay_rows + 2 * N]
    lin = X[1:, 0] * X[1:, 2] - dx[:, 0] * dx[:, 2]      # first-order part of v_x w_z
    np.testing.assert_allclose(hi, lin - 5.0, atol=1e-12)
    np.testing.assert_allclose(lo, lin + 5.0, atol=1e-12)
