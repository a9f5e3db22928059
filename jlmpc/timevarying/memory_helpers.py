"""Building a `Memory` of minimum-time iterations (indicator cost-to-go (5.8))."""

from __future__ import annotations

from jlmpc.memory import Memory, add_iteration, empty_memory
from jlmpc.timevarying.problem import MinTimeProblem


def memory_from(problem: MinTimeProblem, trajectories, capacity: int | None = None) -> Memory:
    """A Memory holding the (x [L, n], u [L-1, m]) trajectories, cost-to-go by (5.8)."""
    steps = max(len(x) for x, _ in trajectories)
    mem = empty_memory(capacity or len(trajectories), steps, problem.n, problem.m)
    for x, u in trajectories:
        mem = add_iteration(mem, problem.stage_cost, x, u)
    return mem
