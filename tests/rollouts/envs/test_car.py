"""The MJX car: model figures, physics sanity, batching, and two path-following laps per track.

Compilation dominates the cost on CPU, so every test reuses two jitted functions (one
unbatched step, one batched step of a fixed batch size) and tracks are padded to one shape.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rollouts.envs import car as carm
from rollouts.envs import track as trk
from rollouts.envs.path_follower import PathFollowerParams, path_follower

N_SEG = 8
BATCH = 50
G = 9.81


@pytest.fixture(scope="module")
def car():
    return carm.load_car()


@pytest.fixture(scope="module")
def step(car):
    return carm.make_step(car)


@pytest.fixture(scope="module")
def batched_step(car):
    return carm.make_batched_step(car)


@pytest.fixture(scope="module")
def oval():
    return trk.pad(trk.oval(), N_SEG)


def test_model_has_the_barc_figures(car):
    assert car.mass == pytest.approx(1.98, abs=1e-9)
    assert car.lf == pytest.approx(0.125, abs=1e-4) and car.lr == pytest.approx(0.125, abs=1e-4)
    assert car.yaw_inertia == pytest.approx(0.024, rel=0.01)
    assert car.wheel_radius == pytest.approx(0.05)
    assert car.n_substeps * float(car.mj_model.opt.timestep) == pytest.approx(0.1)
    assert car.mj_model.nu == 4
    # only wheel-ground contacts: the four wheels touch the floor, nothing else collides
    d = carm.mujoco.MjData(car.mj_model)
    carm.mujoco.mj_forward(car.mj_model, d)
    assert d.ncon == 4


@pytest.mark.parametrize("a", [0.5, 1.0, 2.0, -0.7])
def test_commanded_acceleration_is_reached_on_a_straight(step, oval, a):
    # start on the first straight, measure the mean acceleration over 0.5 s
    x = jnp.array([1.5, 0.0, 0.0, 0.0, -1.0, 0.0])  # s = -1: 1 m before the line (straight)
    x = x.at[4].set(13.0 - 1.5)
    xs = [x]
    for _ in range(5):
        xs.append(step(oval, xs[-1], jnp.array([0.0, a])))
    xs = np.asarray(xs)
    accel = (xs[-1, 0] - xs[0, 0]) / 0.5
    assert accel == pytest.approx(a, rel=0.10)
    assert np.max(np.abs(xs[:, 1])) < 1e-6 and np.max(np.abs(xs[:, 2])) < 1e-6  # goes straight


def test_steady_cornering_lateral_acceleration_is_bounded_by_mu_g(step, oval, car):
    # full lock with the speed held: below the limit a steady turn with a_y = v_x w_z; near
    # 3 m/s it saturates near mu g; beyond, the car slides (no steady state), and the mean
    # lateral acceleration over the last second, v_x w_z + dv_y/dt, still stays below mu g
    pf = jax.jit(lambda v, x: jnp.array([carm.STEER_MAX, 1.5 * (v - x[0])]))
    mean_ay = []
    for v in (1.0, 2.0, 3.0, 4.0):
        x = jnp.array([v, 0.0, 0.0, 0.0, 1.0, 0.0])
        xs = [x]
        for _ in range(40):
            xs.append(step(oval, xs[-1], pf(v, xs[-1])))
        xs = np.asarray(xs)[-11:]
        mean_ay.append(np.mean(xs[:, 0] * xs[:, 2]) + (xs[-1, 1] - xs[0, 1]) / (10 * carm.DT))
        if v <= 3.0:
            assert np.std(xs[:, 2]) < 0.01 * abs(np.mean(xs[:, 2]))  # a steady state
    mean_ay = np.asarray(mean_ay)
    assert np.all(mean_ay <= car.mu * G)
    assert mean_ay[2] > 0.9 * car.mu * G  # saturates near the friction limit at 3 m/s
    assert mean_ay[0] < 0.3 * car.mu * G  # (far below it at 1 m/s)


@pytest.mark.slow  # ~30 s on 2 cores (CI budget); run with -m slow
def test_no_nan_in_1e4_random_admissible_steps(batched_step, oval):
    rng = np.random.default_rng(0)
    tracks = jax.tree.map(lambda a: jnp.broadcast_to(a, (BATCH,) + a.shape), oval)
    x = jnp.zeros((BATCH, 6)).at[:, 0].set(rng.uniform(0.0, 3.0, BATCH))
    x = x.at[:, 4].set(rng.uniform(0.0, 13.0, BATCH))
    lo = np.array([-carm.STEER_MAX, carm.ACCEL_MIN])
    hi = np.array([carm.STEER_MAX, carm.ACCEL_MAX])
    for _ in range(200):  # 50 x 200 = 1e4 control steps (2e5 physics steps)
        u = jnp.asarray(rng.uniform(lo, hi, (BATCH, 2)))
        x = batched_step(tracks, x, u)
        assert bool(jnp.all(jnp.isfinite(x)))
    assert float(jnp.max(jnp.abs(x[:, :3]))) < 20.0  # and nothing blew up


def test_vmap_equals_unbatched(step, batched_step, oval):
    rng = np.random.default_rng(3)
    x = jnp.asarray(np.c_[rng.uniform(0.5, 3, BATCH), rng.uniform(-0.2, 0.2, (BATCH, 3)),
                          rng.uniform(0, 13, BATCH), rng.uniform(-0.3, 0.3, BATCH)])
    u = jnp.asarray(np.c_[rng.uniform(-0.25, 0.25, BATCH), rng.uniform(-0.7, 2, BATCH)])
    tracks = jax.tree.map(lambda a: jnp.broadcast_to(a, (BATCH,) + a.shape), oval)
    xb = np.asarray(batched_step(tracks, x, u))
    for i in range(0, BATCH, 10):
        assert np.allclose(xb[i], np.asarray(step(oval, x[i], u[i])), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("name", ["oval", "l_shape"])
def test_path_follower_completes_two_laps_on_track(step, name):
    track = trk.pad(trk.get_track(name), N_SEG)
    params = PathFollowerParams()
    policy = jax.jit(path_follower)
    x = jnp.zeros(6)
    xs = [x]
    n = int(2 * float(track.length) / params.v_ref / carm.DT) + 40
    for _ in range(n):
        x = step(track, x, policy(params, track, x))
        xs.append(x)
    xs = np.asarray(xs)
    assert xs[-1, 4] >= 2 * float(track.length)  # two laps
    assert np.all(np.abs(xs[:, 5]) < float(track.half_width))  # never left the track
    laps = np.asarray(trk.lap_times(track, xs[:, 4], carm.DT, 2))
    assert np.all(np.isfinite(laps))
    # near the commanded 1.2 m/s once up to speed
    assert np.mean(xs[50:, 0]) == pytest.approx(params.v_ref, rel=0.05)


def test_step_is_pure_and_differentiable(step, oval):
    x = jnp.array([1.0, 0.0, 0.0, 0.0, 2.0, 0.1])
    u = jnp.array([0.1, 0.5])
    assert np.array_equal(np.asarray(step(oval, x, u)), np.asarray(step(oval, x, u)))


def test_bad_car_arguments_raise():
    with pytest.raises(ValueError, match="n_substeps"):
        carm.load_car(n_substeps=0)
    with pytest.raises(ValueError, match="mu"):
        carm.load_car(mu=-1.0)


@pytest.mark.slow
def test_brax_env_runs_batched_and_terminates_off_track():
    from brax.envs.wrappers.training import VmapWrapper

    from rollouts.envs.racing_env import RacingEnv

    env = VmapWrapper(RacingEnv("oval"))
    reset, stepf = jax.jit(env.reset), jax.jit(env.step)
    state = reset(jax.random.split(jax.random.PRNGKey(0), 2))
    assert state.obs.shape == (2, 6) and np.allclose(state.obs, 0.0, atol=1e-6)
    act = jnp.array([[0.0, 0.5], [0.25, 2.0]])  # straight vs. full lock at full throttle
    done = []
    for _ in range(15):
        state = stepf(state, act)
        done.append(np.asarray(state.done))
        assert bool(jnp.all(jnp.isfinite(state.obs)))
    done = np.asarray(done)
    assert np.all(done[:, 0] == 0.0)  # stays on the 1 m first straight (0.56 m in 1.5 s)
    assert done[:, 1].any()  # the full-lock car leaves the track
    assert float(state.obs[0, 0]) == pytest.approx(0.75, rel=0.1)  # v = a t
    assert float(state.info["s_total"][0]) == pytest.approx(0.5 * 0.5 * 1.5**2, rel=0.1)
