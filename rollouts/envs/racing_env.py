"""A Brax environment on the MJX pipeline: the car on a track (Sections 9.1, 10.4.2).

Action [delta, a] in physical units (rad, m/s^2), clipped to |delta| <= 0.25,
-0.7 <= a <= 2 and mapped to the actuators by `car.controls` (Ackermann steering targets, rear
torques). Observation: the thesis state [v_x, v_y, w_z, e_psi, s, e_y] with s in [0, L) of the
current lap. One env step is dt = 0.1 s = `n_substeps` MJX steps. Reset: at rest on the start
line (s = 0, e_y = 0, e_psi = 0). Done: the car left the track (|e_y| > half-width).
Reward: progress along the centreline in metres (the minimum-time task (9.2) as a dense
signal). `state.info` carries `s_total` (unwrapped progress, laps = s_total // L) and `lap`.

Batch with Brax's wrappers, e.g. `brax.envs.wrappers.training.wrap(env, episode_length)` or
`VmapWrapper(env)`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from rollouts.envs import car as carm  # first: imports mujoco.mjx without the warp notice
from rollouts.envs import track as trk
from rollouts.envs._quiet import warp_notice_filtered

with warp_notice_filtered():
    from brax.envs.base import PipelineEnv, State
    from brax.io import mjcf


class RacingEnv(PipelineEnv):
    """The MJX car on `track` (a `Track` or a built-in name)."""

    def __init__(self, track: trk.Track | str = "oval", n_substeps: int = 20, mu: float = 0.8,
                 **kwargs):
        if isinstance(track, str):
            track = trk.get_track(track)
        if not isinstance(track, trk.Track):
            raise ValueError(f"track: expected a Track or one of {sorted(trk.TRACKS)}, "
                             f"got {type(track).__name__}")
        self.car = carm.load_car(n_substeps=n_substeps, mu=mu)
        self.track = track
        sys = mjcf.load_model(self.car.mj_model)
        super().__init__(sys=sys, backend="mjx", n_frames=n_substeps, **kwargs)

    def reset(self, rng: jax.Array) -> State:
        del rng  # deterministic start on the line
        f = jnp.zeros(()).dtype
        x0 = jnp.zeros(6, f)
        q, qd = carm.qpos_qvel(self.car, self.track, x0, jnp.zeros((), f))
        with carm.mjx_promotion():       # Brax's MJX pipeline promotes implicitly
            ps = self.pipeline_init(q, qd)
        obs = carm.thesis_state(self.track, ps.qpos, ps.qvel, jnp.zeros((), f))
        info = {"s_total": jnp.zeros((), f), "lap": jnp.zeros((), jnp.int32)}
        return State(ps, obs, jnp.zeros((), f), jnp.zeros((), f), {}, info)

    def step(self, state: State, action: jax.Array) -> State:
        u = carm.clip_input(action.astype(state.obs.dtype))
        with carm.mjx_promotion():
            ps = self.pipeline_step(state.pipeline_state, carm.controls(self.car, u))
        x = carm.thesis_state(self.track, ps.qpos, ps.qvel, state.info["s_total"])
        s_total = x[4]
        obs = x.at[4].set(jnp.mod(s_total, self.track.length))
        done = jnp.where(trk.on_track(self.track, x[5]), 0.0, 1.0).astype(obs.dtype)
        reward = (s_total - state.info["s_total"]).astype(obs.dtype)
        info = {**state.info, "s_total": s_total,
                "lap": trk.lap_count(self.track, s_total)}
        return state.replace(pipeline_state=ps, obs=obs, reward=reward, done=done, info=info)

    @property
    def observation_size(self) -> int:
        return 6

    @property
    def action_size(self) -> int:
        return 2
