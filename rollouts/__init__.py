"""Vectorised JAX closed loops, their host twin, disturbance samplers and Monte Carlo
statistics; environments in `rollouts.envs`.

Knows nothing of LMPC: dynamics and policies come in as functions. Depends on jax (and, for
`rollouts.envs`, on mujoco-mjx and brax), never on `jlmpc`.
"""

from rollouts.deterministic import Rollout as Rollout
from rollouts.deterministic import rollout as rollout
from rollouts.deterministic import rollout_batch as rollout_batch
from rollouts.deterministic import trajectory_cost as trajectory_cost
from rollouts.disturbances import box_uniform as box_uniform
from rollouts.disturbances import box_vertices as box_vertices
from rollouts.disturbances import polytope_uniform as polytope_uniform
from rollouts.disturbances import truncated_gaussian as truncated_gaussian
from rollouts.disturbances import vertex_sampler as vertex_sampler
from rollouts.host import HostRollout as HostRollout
from rollouts.host import host_rollout as host_rollout
from rollouts.monte_carlo import Proportion as Proportion
from rollouts.monte_carlo import Summary as Summary
from rollouts.monte_carlo import proportion as proportion
from rollouts.monte_carlo import summary as summary
from rollouts.stochastic import StochasticRollout as StochasticRollout
from rollouts.stochastic import batch_rollouts as batch_rollouts
from rollouts.stochastic import rollout_disturbed as rollout_disturbed
from rollouts.stochastic import shard_batch as shard_batch

__all__ = [
    "HostRollout", "Proportion", "Rollout", "StochasticRollout", "Summary", "batch_rollouts",
    "box_uniform", "box_vertices", "host_rollout", "polytope_uniform", "proportion", "rollout",
    "rollout_batch", "rollout_disturbed", "shard_batch", "summary", "trajectory_cost",
    "truncated_gaussian", "vertex_sampler",
]
