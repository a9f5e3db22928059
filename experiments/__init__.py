"""Thesis reproductions and benchmarks. Nothing in `jlmpc/`, `rollouts/` or `tests/` imports this."""
