"""Vectorised JAX closed loops, disturbance samplers and environments.

Knows nothing of LMPC: dynamics and policies come in as functions. Depends on jax (and, for
`rollouts.envs`, on mujoco-mjx and brax), never on `jlmpc`.
"""
