"""Environments: the tracks, the dynamic bicycle and the path follower (JAX only), and the
MJX race car and its Brax env (`rollouts.envs.car`, `rollouts.envs.racing_env`: they need the
`mjx` extra, `pip install -e ".[mjx]"`, so they are imported explicitly, not here).
"""

from rollouts.envs import bicycle as bicycle
from rollouts.envs import path_follower as path_follower
from rollouts.envs import track as track

__all__ = [
    "bicycle", "path_follower", "track",
]
