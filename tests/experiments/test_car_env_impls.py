"""experiments/bench/car_env_impls.py: the MJX car's batched roll-out on MJX's JAX and Warp
implementations (issue 19's MJX-Warp evaluation)."""

import importlib.util
import json

import jax
import numpy as np
import pytest

from experiments.bench import car_env_impls as cei
from rollouts.envs import car as carm
from rollouts.envs import track as trk

HAS_WARP = importlib.util.find_spec("warp") is not None


@pytest.fixture(scope="module")
def car():
    return carm.load_car(n_substeps=5)


def test_start_states_are_on_the_centreline_with_inputs_in_their_box(car):
    track = trk.get_track("oval")
    qpos, qvel, ctrl = cei.start_states(car, track, 7)
    assert qpos.shape == (7, car.mj_model.nq) and qvel.shape == (7, car.mj_model.nv)
    assert ctrl.shape == (7, 4)
    x = jax.vmap(lambda q, v: carm.thesis_state(track, q, v, q[0] * 0))(qpos, qvel)
    np.testing.assert_allclose(np.asarray(x[:, 5]), 0.0, atol=1e-5)      # e_y = 0
    np.testing.assert_allclose(np.asarray(x[:, 0]), 0.5 + 2.0 * np.arange(7) / 7, atol=1e-5)
    assert np.all(np.abs(np.asarray(ctrl[:, :2])) <= carm.STEER_MAX + 0.05)


@pytest.mark.slow
def test_the_batched_jax_rollout_equals_one_world_at_a_time(car):
    track = trk.get_track("oval")
    qpos, qvel, ctrl = cei.start_states(car, track, 3)
    roll = cei.make_rollout(car, "jax", periods=1, naconmax=48, njmax=96)
    q_b, v_b = roll(qpos, qvel, ctrl)
    for i in range(3):
        q_i, v_i = roll(qpos[i:i + 1], qvel[i:i + 1], ctrl[i:i + 1])
        np.testing.assert_allclose(np.asarray(q_b[i]), np.asarray(q_i[0]), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.asarray(v_b[i]), np.asarray(v_i[0]), rtol=1e-5, atol=1e-5)
    # the car moved: one period at 0.5-1.8 m/s is 5-18 cm along the track
    moved = np.hypot(*(np.asarray(q_b[:, :2]) - np.asarray(qpos[:, :2])).T)
    assert np.all(moved > 0.03) and np.all(np.isfinite(np.asarray(v_b)))


@pytest.mark.slow
def test_bench_writes_its_rows_and_reports_an_absent_implementation(tmp_path):
    out = tmp_path / "impls.json"
    try:   # main() runs in float32 (MJX-Warp's precision); the suite's x64 is restored after
        cei.main(["--batch-sizes", "2", "--periods", "1", "--substeps", "5", "--repeats", "1",
                  "--impls", "jax", "warp", "--out", str(out)])
    finally:
        jax.config.update("jax_enable_x64", True)
    payload = json.loads(out.read_text())
    assert {r["impl"] for r in payload["rows"]} == ({"jax", "warp"} if HAS_WARP else {"jax"})
    assert all(r["finite"] and r["env_steps_per_s"] > 0 for r in payload["rows"])
    if HAS_WARP:   # equal physics: the two implementations agree after one 0.1 s period
        diff = payload["equal_physics"][0]["max_abs_diff"]
        assert max(diff["X"], diff["Y"]) < 5e-3 and diff["v_x"] < 5e-3
    else:
        assert "warp@2" in payload["errors"]
