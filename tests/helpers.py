"""Helpers shared by the tests (no test functions here)."""

from __future__ import annotations

import logging

import jax


class _Counter(logging.Handler):
    def __init__(self):
        super().__init__()
        self.count = 0

    def emit(self, record):
        if "Finished XLA compilation" in record.getMessage():
            self.count += 1


def compilations(fn, *args, **kwargs) -> int:
    """How many XLA compilations one call of fn(*args, **kwargs) triggers (jax.log_compiles)."""
    handler = _Counter()
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    try:
        with jax.log_compiles():
            jax.block_until_ready(fn(*args, **kwargs))
    finally:
        logger.removeHandler(handler)
    return handler.count


def random_memory(seed=0, iterations=3, steps=12):
    """A Memory of `iterations` random double-integrator-sized trajectories (n = 2, m = 1,
    cost |x|^2 + |u|^2) and the trajectories [(x [L, 2], u [L-1, 1])]."""
    import numpy as np

    from jlmpc.costs import quadratic_cost
    from jlmpc.memory import add_iteration, empty_memory

    cost = quadratic_cost(np.eye(2), np.eye(1))
    rng = np.random.default_rng(seed)
    mem = empty_memory(iterations + 1, steps, 2, 1)
    trajs = []
    for _ in range(iterations):
        L = int(rng.integers(4, steps + 1))
        x = rng.normal(size=(L, 2)) * 3
        u = rng.normal(size=(L - 1, 1))
        mem = add_iteration(mem, cost, x, u)
        trajs.append((x, u))
    return mem, trajs
